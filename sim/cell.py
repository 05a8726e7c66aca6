"""The built-in geometry of the simulated cell: where the cameras stand and what they are.

Base frame: the UR base at the origin on the table top, x towards the person, z up. The two
cameras stand on tripods either side of the arm and look at the handover zone in front of it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, Mat4
from perception.cameras.calibration_file import load_calibration
from perception.config import CameraConfig

HANDOVER_ZONE_M = np.array([0.60, 0.0, 0.35])  # where the cameras point
# Tripod heads: 0.8 m either side of the arm, 0.35 m above the table, slightly behind the base.
CAMERA_EYES_M = {"left": np.array([0.05, 0.80, 0.70]), "right": np.array([0.05, -0.80, 0.70])}
# RealSense D435i colour at 640x480: about 69 deg horizontal field of view.
D435_FX_PX_AT_640 = 615.0


def look_at(eye_m: NDArray[np.float64], target_m: NDArray[np.float64],
            up: NDArray[np.float64] | None = None) -> Mat4:
    """``T_base_cam`` for an OpenCV camera (z forward, x right, y down) at ``eye_m`` facing ``target_m``."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    z = target_m - eye_m
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye_m
    return T


def default_calibration(name: str, width: int, height: int) -> CameraCalibration:
    """The simulated cell's calibration of camera ``name`` (``left``/``right``; others fan out)."""
    eye = CAMERA_EYES_M.get(name)
    if eye is None:
        # Extra views stand on a circle around the zone so any number of views is possible.
        k = sum(ord(c) for c in name) % 8
        ang = np.pi / 2 + k * np.pi / 8
        eye = HANDOVER_ZONE_M + np.array([-0.6 * np.cos(ang) - 0.55, 0.8 * np.sin(ang), 0.35])
    f = D435_FX_PX_AT_640 * width / 640.0
    K = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
    return CameraCalibration(name=name, K=K, dist=np.zeros(5), width=width, height=height,
                             T_base_cam=look_at(eye, HANDOVER_ZONE_M))


def view_calibration(view: CameraConfig) -> CameraCalibration:
    """A simulated view's calibration: its calibration file when it names one (a scripted cell may
    stand in for a calibrated real one), else the built-in pose of the simulated cell."""
    if view.calibration:
        return load_calibration(view.calibration, view.name)
    return default_calibration(view.name, view.width, view.height)
