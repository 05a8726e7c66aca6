"""Projection of 3D points into calibrated views and look-ups in their masks, vectorised.

The reconstruction backends, the mask outlier filter and the quality measure all project many points
(up to ~10^5 voxel centres) into every view; this module does it with one matrix multiply per view
and OpenCV's distortion model written out in numpy (``cv2.projectPoints`` is several times slower
for large point sets and has no float32 path).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, Mat4

logger = logging.getLogger(__name__)

# Points closer than this to the camera plane are treated as not visible (division by ~0).
MIN_DEPTH_M = 1e-3
# The numpy distortion model covers k1 k2 p1 p2 k3 k4 k5 k6; longer models (thin prism, tilt) go
# through cv2.projectPoints.
_NUMPY_DIST_COEFFS = 8
# High-order radial polynomials fold far-off-axis points back into the image. Points whose
# normalised radius exceeds the image corners' by this factor are treated as outside the view.
_FOLD_GUARD = 1.5


def _radius2_limit(calib: CameraCalibration) -> float:
    """Squared normalised radius of the undistorted image corners, times the fold guard."""
    w, h = calib.width, calib.height
    corners = np.array([[[0.0, 0.0]], [[w - 1.0, 0.0]], [[0.0, h - 1.0]], [[w - 1.0, h - 1.0]]])
    und = cv2.undistortPoints(corners, calib.K, np.asarray(calib.dist, dtype=np.float64)).reshape(-1, 2)
    return float(np.max(np.sum(und**2, axis=1))) * _FOLD_GUARD**2


def project_points(
    calib: CameraCalibration,
    T_cam_frame: Mat4,
    points_frame: NDArray[np.floating],
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Pixel coordinates (N, 2) of points given in some frame, and whether each is in front.

    ``T_cam_frame`` maps the points' frame to the camera frame. Computation is float32 (pixels to
    ~1e-3 px at 1 m, far below mask accuracy). ``in_front`` is False for points behind the camera
    or so far off-axis that the distortion model is not valid there; their pixels are meaningless.
    """
    pts = np.asarray(points_frame, dtype=np.float32).reshape(-1, 3)
    R = T_cam_frame[:3, :3].astype(np.float32)
    t = T_cam_frame[:3, 3].astype(np.float32)
    cam = pts @ R.T
    cam += t
    z = cam[:, 2]
    in_front = z > MIN_DEPTH_M
    inv_z = np.where(in_front, 1.0 / np.maximum(z, MIN_DEPTH_M), 0.0).astype(np.float32)
    x = cam[:, 0] * inv_z
    y = cam[:, 1] * inv_z
    dist = np.asarray(calib.dist, dtype=np.float64).ravel()
    if np.any(dist != 0.0):
        if dist.size > _NUMPY_DIST_COEFFS and np.any(dist[_NUMPY_DIST_COEFFS:] != 0.0):
            uv, _ = cv2.projectPoints(cam.astype(np.float64).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), calib.K, dist)
            return uv.reshape(-1, 2).astype(np.float32), in_front
        k = np.zeros(_NUMPY_DIST_COEFFS)
        k[: min(dist.size, _NUMPY_DIST_COEFFS)] = dist[:_NUMPY_DIST_COEFFS]
        k1, k2, p1, p2, k3, k4, k5, k6 = (np.float32(c) for c in k)
        r2 = x * x + y * y
        in_front &= r2 < _radius2_limit(calib)
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xy = x * y
        xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy
        x, y = xd, yd
    K = calib.K.astype(np.float32)
    uv = np.empty((pts.shape[0], 2), dtype=np.float32)
    uv[:, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    uv[:, 1] = K[1, 1] * y + K[1, 2]
    return uv, in_front


def pixel_indices(
    uv: NDArray[np.float32], in_front: NDArray[np.bool_], width: int, height: int
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Flat pixel index (row-major) of each projected point and whether it lies in the image.

    Pixel centres are at integer coordinates (OpenCV's convention), so pixel (u, v) covers
    [u - 0.5, u + 0.5). Indices of points outside the image are clipped to 0 and must be masked
    with the returned ``inside``.
    """
    u = uv[:, 0] + 0.5
    v = uv[:, 1] + 0.5
    inside = in_front & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    col = np.where(inside, u, 0).astype(np.intp)
    row = np.where(inside, v, 0).astype(np.intp)
    return row * width + col, inside


def lookup_mask(
    mask_flat: NDArray[np.bool_] | NDArray[np.uint8], idx: NDArray[np.intp], inside: NDArray[np.bool_]
) -> NDArray:
    """Mask values at flat indices; points outside the image read as 0 (not in the mask)."""
    values = mask_flat[idx]
    return values & inside if values.dtype == np.bool_ else values * inside


def T_cam_frame(calib: CameraCalibration, T_base_frame: Mat4) -> Mat4:
    """Transform from a frame given in the base frame (e.g. the wrist) to the camera frame."""
    return calib.T_cam_base @ T_base_frame


def is_rigid(T: Mat4, tol: float = 1e-3) -> bool:
    """True for a finite 4x4 whose rotation part is orthonormal with determinant +1 (within tol)."""
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        return False
    R = arr[:3, :3]
    return bool(np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1.0) < tol)
