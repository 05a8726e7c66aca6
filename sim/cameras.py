"""The simulator's camera types, registered into ``perception.cameras.factory`` when this module loads.

``cameras.type: scripted``: one ``sim.scripted.ScriptedCamera`` per view, at the view's calibration
file or, without one, the simulated cell's built-in calibration (``sim.cell.default_calibration``).
The application (``handover``) imports this module; perception never imports sim.
"""

from __future__ import annotations

from collections.abc import Callable

from core.types import CameraCalibration
from perception.cameras.base import Camera
from perception.cameras.calibration_file import load_calibration
from perception.cameras.factory import register_camera_type
from perception.config import CameraConfig, CamerasConfig
from sim.cell import default_calibration


def calibration_for(view: CameraConfig) -> CameraCalibration:
    """The view's calibration file, or the simulated cell's built-in one when none is configured.

    Raises ``InputError`` for an unreadable calibration file."""
    if view.calibration:
        return load_calibration(view.calibration, view.name)
    return default_calibration(view.name, view.width, view.height)


def make_scripted_cameras(cfg: CamerasConfig, clock: Callable[[], float]) -> list[Camera]:
    """The scripted person's cameras, one per configured view."""
    from sim.scripted import ScriptedCamera  # the scripted scene loads only when chosen

    return [ScriptedCamera(calibration_for(v), v.fps, clock=clock) for v in cfg.views]


register_camera_type("scripted", make_scripted_cameras)
