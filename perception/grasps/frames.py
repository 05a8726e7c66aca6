"""Grasp-frame arithmetic, vectorised over many grasps and many points.

Grasp frame (see ``core.types.GraspSet``): z = approach axis (palm toward object), x = closing
direction between the fingers, y = z x x; the origin is the point between the fingertips.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from core.types import Mat4, Points

logger = logging.getLogger(__name__)

# Point-grasp pairs evaluated at once: (N points x M grasps) float32 arrays stay ~8 MB each.
CHUNK_ELEMENTS = 1 << 21

# 180 deg about the approach axis: a parallel gripper grasp and this flip hold the object alike.
FLIP_Z: Mat4 = np.diag([-1.0, -1.0, 1.0, 1.0])


def frames_from_axes(origin: NDArray, x_axis: NDArray, z_axis: NDArray) -> NDArray[np.float64]:
    """(M, 4, 4) right-handed frames from origins and orthonormal x (closing) and z (approach) axes."""
    m = origin.shape[0]
    T = np.zeros((m, 4, 4))
    T[:, :3, 0] = x_axis
    T[:, :3, 1] = np.cross(z_axis, x_axis)
    T[:, :3, 2] = z_axis
    T[:, :3, 3] = origin
    T[:, 3, 3] = 1.0
    return T


def chunks(num_points: int, num_grasps: int) -> Iterator[slice]:
    """Slices over grasps so that one chunk holds at most ``CHUNK_ELEMENTS`` point-grasp pairs."""
    step = max(1, CHUNK_ELEMENTS // max(num_points, 1))
    for start in range(0, num_grasps, step):
        yield slice(start, min(start + step, num_grasps))


def local_coordinates(T_wrist_grasp: NDArray[np.float64], points_wrist: Points) -> tuple[NDArray, NDArray, NDArray]:
    """Grasp-frame x, y, z (each (N, M) float32) of N wrist-frame points in M grasp frames.

    Three (N, 3) x (3, M) matrix products: p_local = R^T (p - t), one axis at a time.
    """
    pts = np.asarray(points_wrist, dtype=np.float32)
    R = T_wrist_grasp[:, :3, :3].astype(np.float32)  # (M, 3, 3), columns are the axes
    t = T_wrist_grasp[:, :3, 3].astype(np.float32)
    out = []
    for axis in range(3):
        a = R[:, :, axis]  # (M, 3)
        out.append(pts @ a.T - np.einsum("mi,mi->m", t, a)[None, :])
    return out[0], out[1], out[2]


def _local_chunks(T_wrist_grasp: NDArray[np.float64], points_wrist: Points) -> Iterator[tuple[slice, NDArray, NDArray, NDArray]]:
    """(grasp slice, grasp-frame x, y, z) over ``chunks`` of the grasps; nothing without points or grasps."""
    pts = np.asarray(points_wrist, dtype=np.float32).reshape(-1, 3)
    if pts.shape[0] == 0 or T_wrist_grasp.shape[0] == 0:
        return
    for sl in chunks(pts.shape[0], T_wrist_grasp.shape[0]):
        yield (sl, *local_coordinates(T_wrist_grasp[sl], pts))


def points_in_box(
    T_wrist_grasp: NDArray[np.float64],
    points_wrist: Points,
    half_x_m: float,
    half_y_m: float,
    z_min_m: float,
    z_max_m: float,
) -> NDArray[np.int64]:
    """Number of points inside the grasp-frame box |x|<=hx, |y|<=hy, z_min<=z<=z_max, per grasp (M,)."""
    counts = np.zeros(T_wrist_grasp.shape[0], dtype=np.int64)
    for sl, lx, ly, lz in _local_chunks(T_wrist_grasp, points_wrist):
        inside = (np.abs(lx) <= half_x_m) & (np.abs(ly) <= half_y_m) & (lz >= z_min_m) & (lz <= z_max_m)
        counts[sl] = np.count_nonzero(inside, axis=0)
    return counts


def box_distance_m(
    T_wrist_grasp: NDArray[np.float64],
    points_wrist: Points,
    half_x_m: float,
    half_y_m: float,
    z_min_m: float,
    z_max_m: float,
) -> NDArray[np.float64]:
    """Distance (m) from the grasp-frame box of ``points_in_box`` to the nearest point, per grasp
    (M,): 0 with a point inside, inf without points."""
    out = np.full(T_wrist_grasp.shape[0], np.inf)
    cz, hz = (z_min_m + z_max_m) / 2.0, (z_max_m - z_min_m) / 2.0
    for sl, lx, ly, lz in _local_chunks(T_wrist_grasp, points_wrist):
        ex = np.maximum(np.abs(lx) - half_x_m, 0.0)
        ey = np.maximum(np.abs(ly) - half_y_m, 0.0)
        ez = np.maximum(np.abs(lz - cz) - hz, 0.0)
        out[sl] = np.sqrt(np.min(ex * ex + ey * ey + ez * ez, axis=0))
    return out


def grasps_in_base(T_base_wrist: Mat4, T_wrist_grasp: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4, 4) grasps moved with the wrist: T_base_grasp = T_base_wrist @ T_wrist_grasp."""
    return np.einsum("ij,njk->nik", T_base_wrist, T_wrist_grasp)


def rotation_angles(R_ref: NDArray[np.float64], R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Geodesic angles (M,) between one rotation (3, 3) and M rotations (M, 3, 3), in rad."""
    c = (np.einsum("ij,mij->m", R_ref, R) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))
