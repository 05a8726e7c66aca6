"""Shared fixtures: a calibrated stereo pair at 1280x720 looking at a point in front of the robot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.types import CameraCalibration

TARGET = np.array([0.6, 0.0, 0.35])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def make_calib(name: str, eye, width: int = 1280, height: int = 720, f: float = 910.0,
               dist=(0.1, -0.2, 0.001, -0.001, 0.05)) -> CameraCalibration:
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return CameraCalibration(name=name, K=K, dist=np.asarray(dist, float), width=width, height=height,
                             T_base_cam=look_at(np.asarray(eye, float), TARGET))


@pytest.fixture(scope="session")
def stereo() -> tuple[CameraCalibration, CameraCalibration]:
    return make_calib("left", [0.2, 0.9, 0.6]), make_calib("right", [0.2, -0.9, 0.6])


@pytest.fixture(scope="session")
def small_stereo(stereo) -> tuple[CameraCalibration, CameraCalibration]:
    """The same poses at 160x120 (fast recordings)."""
    out = []
    for c in stereo:
        K = c.K.copy()
        K[:2] *= 0.125
        K[0, 2], K[1, 2] = 79.5, 59.5
        out.append(dataclasses.replace(c, K=K, width=160, height=120))
    return tuple(out)
