"""Pose conversions used across the system: 4x4 transforms, UR pose vectors, rotation vectors."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from core.types import Mat4


def pose_from_vector(p: Sequence[float] | NDArray[np.float64]) -> Mat4:
    """UR pose vector ``[x, y, z, rx, ry, rz]`` (m, axis-angle rad) to a 4x4 transform."""
    v = np.asarray(p, dtype=np.float64).reshape(6)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(v[3:]).as_matrix()
    T[:3, 3] = v[:3]
    return T


def vector_from_pose(T: Mat4) -> NDArray[np.float64]:
    """4x4 transform to a UR pose vector ``[x, y, z, rx, ry, rz]``."""
    return np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_rotvec()])


def rotation_error(R_target: NDArray[np.float64], R_current: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector (base frame) that turns ``R_current`` into ``R_target``."""
    return Rotation.from_matrix(R_target @ R_current.T).as_rotvec()


def rotation_angle(R_a: NDArray[np.float64], R_b: NDArray[np.float64]) -> float:
    """Geodesic angle between two rotations, in radians."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def pose_distance(T_a: Mat4, T_b: Mat4) -> tuple[float, float]:
    """(position distance in m, rotation angle in rad) between two poses."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), rotation_angle(T_a[:3, :3], T_b[:3, :3])


def translate_along_z(T: Mat4, distance_m: float) -> Mat4:
    """The pose moved ``distance_m`` along its own z axis (negative: backwards)."""
    out = T.copy()
    out[:3, 3] = T[:3, 3] + distance_m * T[:3, 2]
    return out


def standoff_pose(T_base_grasp: NDArray[np.float64], standoff_m: float) -> NDArray[np.float64]:
    """The standoff of a grasp: the grasp pose moved back ``standoff_m`` along its approach axis
    (its own z axis), orientation unchanged. Takes one 4x4 pose or a stack of them (..., 4, 4).

    The one rule for it, used by grasp selection, the retract, the backout before going home and
    the scripted perception alike.
    """
    T = np.asarray(T_base_grasp, dtype=np.float64)
    out = T.copy()
    out[..., :3, 3] = T[..., :3, 3] - standoff_m * T[..., :3, 2]
    return out


def is_finite_pose(T: object) -> bool:
    arr = np.asarray(T)
    return arr.shape == (4, 4) and bool(np.all(np.isfinite(arr)))
