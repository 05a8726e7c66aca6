"""Choose the camera backend by ``cameras.type``; hardware libraries are imported only when chosen.

The real backends (``realsense``, ``recording``) are built here. Camera types of the packages above
perception (the simulator's ``scripted``: ``sim.cameras``) register a builder with
``register_camera_type`` when the application imports them, so perception never imports them.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from core.errors import InputError, NotAvailableError
from perception.cameras.base import Camera
from perception.cameras.calibration_file import load_calibration
from perception.cameras.recording import make_recording_cameras
from perception.config import CameraConfig, CamerasConfig

# ``build(cameras_config, clock)`` -> one camera per configured view.
CameraBuilder = Callable[[CamerasConfig, Callable[[], float]], list[Camera]]
_REGISTERED: dict[str, CameraBuilder] = {}


def register_camera_type(type_name: str, build: CameraBuilder) -> None:
    """Make ``cameras.type: <type_name>`` build its cameras with ``build`` (a later registration replaces it)."""
    _REGISTERED[type_name] = build


# Colour modes of the D435i's RGB sensor (width, height).
D435I_COLOR_MODES = {(1920, 1080), (1280, 720), (960, 540), (848, 480), (640, 480), (640, 360), (424, 240),
                     (320, 240), (320, 180)}


def make_cameras(cfg: CamerasConfig, *, clock: Callable[[], float] = time.monotonic) -> list[Camera]:
    """One camera per configured view. Raises ``InputError`` for a bad calibration file or recording."""
    build = _REGISTERED.get(cfg.type)
    if build is not None:
        return build(cfg, clock)
    if cfg.type == "realsense":
        return [make_realsense_camera(v, cfg, clock=clock) for v in cfg.views]
    if cfg.type == "recording":
        if not cfg.recording:
            raise InputError("cameras.type recording needs cameras.recording (a recording folder), or --recording PATH")
        return make_recording_cameras(cfg.recording, [v.name for v in cfg.views], clock=clock,
                                      speed=cfg.playback_speed, strict=cfg.strict_recording,
                                      ordered=True)  # the camera threads read the views at once
    if cfg.type == "scripted":
        raise NotAvailableError("cameras.type scripted is the simulator's (sim.cameras) and is not loaded in this "
                                "program; run it through handover, which loads it")
    raise NotAvailableError(
        f"cameras.type {cfg.type!r} is not available yet in this release (the simulator camera backend "
        f"comes with its issue); use cameras.type: scripted, realsense or recording"
    )


def make_realsense_camera(view: CameraConfig, cfg: CamerasConfig, *,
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
