"""Choose the camera backend by ``cameras.type``; hardware libraries are imported only when chosen."""

from __future__ import annotations

import time
from collections.abc import Callable

from handover.errors import NotAvailableError
from handover.types import CameraCalibration
from perception.cameras.base import Camera
from perception.cameras.calibration_file import load_calibration
from perception.config import CameraConfig, CamerasConfig


def calibration_for(view: CameraConfig) -> CameraCalibration:
    """The view's calibration file, or the simulated cell's built-in one when none is configured."""
    if view.calibration:
        return load_calibration(view.calibration, view.name)
    from sim.cell import default_calibration

    return default_calibration(view.name, view.width, view.height)


def make_cameras(cfg: CamerasConfig, *, clock: Callable[[], float] = time.monotonic) -> list[Camera]:
    """One camera per configured view. Raises ``InputError`` for a bad calibration file."""
    if cfg.type == "scripted":
        from sim.scripted import ScriptedCamera

        return [ScriptedCamera(calibration_for(v), v.fps, clock=clock) for v in cfg.views]
    raise NotAvailableError(
        f"cameras.type {cfg.type!r} is not available yet in this release (the RealSense, recording and "
        f"simulator camera backends come with their issues); use cameras.type: scripted"
    )
