"""Triangulation of pixels seen by calibrated views: the object-centroid check and landmark points.

Pixels are undistorted with ``cv2.undistortPoints`` (into ideal pixel coordinates, ``P = K``) and
triangulated with the views' projection matrices ``K [R | t]`` (base frame to pixels): with
``cv2.triangulatePoints`` for two views, a linear DLT (SVD) for three or more. The reprojection
error is measured in the original (distorted) image, where the pixels were observed.

The paper's check (``perception.triangulation.max_reprojection_px``, 5 px): the object-mask
centroid of every view is triangulated and reprojected; the point is valid when it lies in front of
every camera and reprojects within the threshold in each view.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, Union

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration

MIN_DEPTH_M = 0.05  # a triangulated point closer than this to a camera (or behind it) is invalid

PixelOrMask = Union[NDArray[np.bool_], tuple[float, float], Sequence[float], None]


class CentroidResult(NamedTuple):
    """The triangulated centroid (base frame, metres), the reprojection error per view (px) and the check.

    Unpacks as ``point_base, reprojection_px, valid``. ``point_base`` is None when fewer than two
    views had a centroid; ``reprojection_px`` holds ``inf`` for a view without one (or behind it).
    """

    point_base: NDArray[np.float64] | None
    reprojection_px: tuple[float, ...]
    valid: bool


def mask_centroid(mask: NDArray[np.bool_] | None) -> tuple[float, float] | None:
    """Centroid (u, v) of a boolean mask in pixels (OpenCV's convention: pixel centres at integers)."""
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"a mask must be 2-D, got shape {m.shape}")
    mom = cv2.moments(m.astype(np.uint8), binaryImage=True)
    if mom["m00"] <= 0:
        return None
    return float(mom["m10"] / mom["m00"]), float(mom["m01"] / mom["m00"])


def undistort_pixels(calib: CameraCalibration, uv: NDArray[np.floating]) -> NDArray[np.float64]:
    """Ideal (distortion-free) pixel coordinates of observed pixels, shape (N, 2)."""
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    dist = np.asarray(calib.dist, dtype=np.float64).ravel()
    if not np.any(dist):
        return pts.reshape(-1, 2).copy()
    out = cv2.undistortPoints(pts, calib.K, dist, P=calib.K)
    return out.reshape(-1, 2).astype(np.float64)


def project_base_points(calib: CameraCalibration, points_base: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pixels (N, 2) of base-frame points in a view, with distortion, and whether each is in front."""
    pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
    T = calib.T_cam_base
    cam = pts @ T[:3, :3].T + T[:3, 3]
    in_front = cam[:, 2] > MIN_DEPTH_M
    if pts.shape[0] == 0:
        return np.zeros((0, 2)), in_front
    uv, _ = cv2.projectPoints(cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), calib.K,
                              np.asarray(calib.dist, dtype=np.float64).ravel())
    return uv.reshape(-1, 2).astype(np.float64), in_front


def triangulate_points(
    calibrations: Sequence[CameraCalibration],
    pixels: NDArray[np.floating],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Triangulate N points seen in V views.

    ``pixels`` has shape (V, N, 2), observed (distorted) pixels; NaN marks a point a view does not
    see. Returns ``points_base`` (N, 3), NaN where fewer than two views see the point, and
    ``reprojection_px`` (V, N): the distance between the observed pixel and the reprojected point,
    NaN where the view does not see the point and ``inf`` where the point lies behind that camera.
    """
    px = np.asarray(pixels, dtype=np.float64)
    V = len(calibrations)
    if px.ndim != 3 or px.shape[0] != V or px.shape[2] != 2:
        raise ValueError(f"pixels must have shape (V={V}, N, 2), got {px.shape}")
    N = px.shape[1]
    seen = np.all(np.isfinite(px), axis=2)  # (V, N)
    ideal = np.full_like(px, np.nan)
    for v, calib in enumerate(calibrations):
        if np.any(seen[v]):
            ideal[v, seen[v]] = undistort_pixels(calib, px[v, seen[v]])
    P = np.stack([c.projection() for c in calibrations]) if V else np.zeros((0, 3, 4))
    points = np.full((N, 3), np.nan)
    n_seen = seen.sum(axis=0)
    ok = n_seen >= 2
    if V == 2 and np.any(ok):
        X = cv2.triangulatePoints(P[0], P[1], ideal[0, ok].T.copy(), ideal[1, ok].T.copy())
        with np.errstate(divide="ignore", invalid="ignore"):
            points[ok] = (X[:3] / X[3]).T
    elif np.any(ok):
        # DLT: for each view, u * P3 - P1 = 0 and v * P3 - P2 = 0; rows of unseen views are zero.
        u = np.nan_to_num(ideal[..., 0])[:, ok]  # (V, M)
        w = np.nan_to_num(ideal[..., 1])[:, ok]
        s = seen[:, ok].astype(np.float64)
        rows_u = (u[..., None] * P[:, None, 2, :] - P[:, None, 0, :]) * s[..., None]  # (V, M, 4)
        rows_v = (w[..., None] * P[:, None, 2, :] - P[:, None, 1, :]) * s[..., None]
        A = np.concatenate([rows_u, rows_v], axis=0).transpose(1, 0, 2)  # (M, 2V, 4)
        # Normalise rows for conditioning (pixel-sized entries next to unit ones).
        norms = np.linalg.norm(A, axis=2, keepdims=True)
        A = np.divide(A, norms, out=np.zeros_like(A), where=norms > 0)
        _, _, vt = np.linalg.svd(A)
        X = vt[:, -1, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            points[ok] = X[:, :3] / X[:, 3:4]
    points[~np.all(np.isfinite(points), axis=1)] = np.nan
    reproj = np.full((V, N), np.nan)
    good = np.all(np.isfinite(points), axis=1)
    for v, calib in enumerate(calibrations):
        mask = seen[v] & good
        if not np.any(mask):
            continue
        uv, in_front = project_base_points(calib, points[mask])
        err = np.linalg.norm(uv - px[v, mask], axis=1)
        reproj[v, mask] = np.where(in_front, err, np.inf)
    return points, reproj


def triangulate_centroid(
    views: Sequence[tuple[CameraCalibration, PixelOrMask]],
    max_reprojection_px: float = 5.0,
) -> CentroidResult:
    """Triangulate the object centroid from (calibration, mask or (u, v) pixel or None) per view.

    A mask is reduced to its centroid first. Valid when every view has a centroid (at least two
    views), the point lies in front of every camera and its reprojection error is at most
    ``max_reprojection_px`` in each view.
    """
    calibs: list[CameraCalibration] = []
    pixels = np.full((len(views), 1, 2), np.nan)
    for i, (calib, item) in enumerate(views):
        calibs.append(calib)
        uv = _as_pixel(calib, item)
        if uv is not None:
            pixels[i, 0] = uv
    have = np.all(np.isfinite(pixels[:, 0]), axis=1)
    if int(have.sum()) < 2:
        return CentroidResult(None, tuple(float("inf") for _ in views), False)
    points, reproj = triangulate_points(calibs, pixels)
    point = points[0]
    errs = tuple(float(e) if np.isfinite(e) or np.isinf(e) else float("inf") for e in reproj[:, 0])
    if not np.all(np.isfinite(point)):
        return CentroidResult(None, tuple(float("inf") for _ in views), False)
    valid = bool(np.all(have) and all(e <= max_reprojection_px for e in errs))
    return CentroidResult(point.astype(np.float64), errs, valid)


def _as_pixel(calib: CameraCalibration, item: PixelOrMask) -> tuple[float, float] | None:
    if item is None:
        return None
    arr = np.asarray(item)
    if arr.ndim == 2:
        if arr.shape != (calib.height, calib.width):
            raise ValueError(f"camera {calib.name}: mask shape {arr.shape} does not match the calibration "
                             f"({calib.height}, {calib.width})")
        return mask_centroid(arr.astype(bool))
    if arr.shape != (2,):
        raise ValueError(f"camera {calib.name}: expected a mask or a (u, v) pixel, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        return None
    return float(arr[0]), float(arr[1])


__all__ = ["CentroidResult", "mask_centroid", "project_base_points", "triangulate_centroid",
           "triangulate_points", "undistort_pixels"]
