"""Choose the camera backend by ``cameras.type``; hardware libraries are imported only when chosen.

``scripted`` and ``sim`` are the cameras of a simulated world (the scripted person, the MuJoCo
cell): the application builds the world and passes it in; this module never imports ``sim``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from core.errors import InputError, NotAvailableError
from perception.cameras.base import Camera
from perception.cameras.calibration_file import load_calibration
from perception.cameras.recording import make_recording_cameras
from perception.config import CamerasConfig, RealSenseCamerasConfig, RealSenseViewConfig

# The camera types a simulated world provides.
WORLD_CAMERA_TYPES = ("scripted", "sim")


class SimulatedCameraWorld(Protocol):
    """A simulated world whose cameras ``cameras.type`` scripted or sim reads (``sim.build.SimWorld``,
    ``sim.scripted.ScriptedWorld``)."""

    def cameras(self, cfg: CamerasConfig, *, clock: Callable[[], float]) -> list[Camera]: ...


# Colour modes of the D435i's RGB sensor (width, height).
D435I_COLOR_MODES = {(1920, 1080), (1280, 720), (960, 540), (848, 480), (640, 480), (640, 360), (424, 240),
                     (320, 240), (320, 180)}


def make_cameras(cfg: CamerasConfig, *, clock: Callable[[], float] = time.monotonic,
                 world: SimulatedCameraWorld | None = None) -> list[Camera]:
    """One camera per configured view, not opened. Raises ``InputError`` for a bad calibration file
    or recording, ``NotAvailableError`` for a simulated camera type without its ``world``."""
    if cfg.type in WORLD_CAMERA_TYPES:
        if world is None:
            raise NotAvailableError(f"cameras.type {cfg.type} renders a simulated world, and none was built: run it "
                                    f"through handover run, sim, record or doctor (handover.cell builds it)")
        return world.cameras(cfg, clock=clock)
    if cfg.type == "realsense":
        return [make_realsense_camera(v, cfg, clock=clock) for v in cfg.views]
    if cfg.type == "recording":
        if not cfg.recording:
            raise InputError("cameras.type recording needs cameras.recording (a recording folder), or --recording PATH")
        return make_recording_cameras(cfg.recording, [v.name for v in cfg.views], clock=clock,
                                      speed=cfg.playback_speed, strict=cfg.strict_recording,
                                      ordered=True)  # the camera threads read the views at once
    raise NotAvailableError(f"cameras.type {cfg.type!r} is not one of: scripted, sim, realsense, recording")


def make_realsense_camera(view: RealSenseViewConfig, cfg: RealSenseCamerasConfig, *,
                          clock: Callable[[], float] = time.monotonic) -> Camera:
    """A live D435i by serial; its calibration file is required and must match the configured size."""
    from perception.cameras.realsense import RealSenseCamera

    if (view.width, view.height) not in D435I_COLOR_MODES:
        raise InputError(f"camera {view.name}: {view.width}x{view.height} is not a D435i colour mode "
                         f"(use 1280x720 or 640x480)")
    if not view.calibration:
        raise InputError(f"camera {view.name}: cameras.views[].calibration is required for cameras.type realsense "
                         f"(run calibrate-handeye first)")
    calib = load_calibration(view.calibration, view.name)
    if (calib.width, calib.height) != (view.width, view.height):
        raise InputError(f"camera {view.name}: calibration {view.calibration} is for {calib.width}x{calib.height} but "
                         f"the camera is configured for {view.width}x{view.height}")
    return RealSenseCamera(calib, view.serial, fps=view.fps, depth=view.depth, clock=clock,
                           reconnect_attempts=cfg.reconnect_attempts, reconnect_wait_s=cfg.reconnect_wait_s)
