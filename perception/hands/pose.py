"""The wrist pose: by PnP per view from MediaPipe's metric landmarks, refined by triangulation.

The wrist frame (the reconstruction's convention): origin at the wrist landmark, x towards the
middle-finger knuckle (along the hand), z the palm normal (out of the palm, where a held object
is), y = z x x. The palm normal comes from the index and pinky knuckles and the handedness (the
knuckle order flips between a left and a right hand).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, Mat4
from perception.hands.base import INDEX_MCP, MIDDLE_MCP, PINKY_MCP, WRIST
from perception.triangulation import triangulate_points

MIN_PNP_POINTS = 6


def wrist_frame_from_points(points: NDArray[np.floating], handedness: str) -> Mat4 | None:
    """The wrist frame from 21 3-D landmarks (any frame); None when the hand is degenerate."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape != (21, 3) or not np.all(np.isfinite(p[[WRIST, INDEX_MCP, MIDDLE_MCP, PINKY_MCP]])):
        return None
    x = p[MIDDLE_MCP] - p[WRIST]
    a, b = p[INDEX_MCP] - p[WRIST], p[PINKY_MCP] - p[WRIST]
    # Right hand: (pinky x index) points out of the palm; left hand: the other way round.
    z = np.cross(b, a) if handedness == "right" else np.cross(a, b)
    nx, nz = np.linalg.norm(x), np.linalg.norm(z)
    if nx < 1e-6 or nz < 1e-9:
        return None
    x /= nx
    z = z - np.dot(z, x) * x
    nz = np.linalg.norm(z)
    if nz < 1e-9:
        return None
    z /= nz
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p[WRIST]
    return T


def pnp_hand_points(calib: CameraCalibration, landmarks_px: NDArray[np.floating],
                    world_m: NDArray[np.floating]) -> tuple[NDArray[np.float64], float] | None:
    """The metric landmarks placed in the camera frame by PnP, and the RMS reprojection error (px).

    ``world_m`` (21, 3) are the hand's metric landmarks in any rigid frame; ``landmarks_px`` their
    observed (distorted) pixels. None when PnP fails or puts the hand behind the camera.
    """
    obj = np.ascontiguousarray(np.asarray(world_m, dtype=np.float64).reshape(-1, 3))
    img = np.ascontiguousarray(np.asarray(landmarks_px, dtype=np.float64).reshape(-1, 2))
    ok = np.all(np.isfinite(obj), axis=1) & np.all(np.isfinite(img), axis=1)
    if ok.sum() < MIN_PNP_POINTS:
        return None
    dist = np.asarray(calib.dist, dtype=np.float64).ravel()
    try:
        good, rvec, tvec = cv2.solvePnP(obj[ok], img[ok], calib.K, dist, flags=cv2.SOLVEPNP_SQPNP)
        if good:
            good, rvec, tvec = cv2.solvePnP(obj[ok], img[ok], calib.K, dist, rvec, tvec, useExtrinsicGuess=True,
                                            flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    if not good:
        return None
    R, _ = cv2.Rodrigues(rvec)
    cam = obj @ R.T + tvec.reshape(1, 3)
    if np.median(cam[:, 2]) <= 0.05:
        return None
    proj, _ = cv2.projectPoints(obj[ok], rvec, tvec, calib.K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img[ok]) ** 2, axis=1))))
    return cam, rms


def wrist_pose_pnp(calib: CameraCalibration, landmarks_px: NDArray[np.floating], world_m: NDArray[np.floating],
                   handedness: str) -> tuple[Mat4, NDArray[np.float64], float] | None:
    """``(T_base_wrist, hand points in the base frame (21, 3), RMS px)`` of one view, or None."""
    res = pnp_hand_points(calib, landmarks_px, world_m)
    if res is None:
        return None
    cam, rms = res
    base = cam @ calib.T_base_cam[:3, :3].T + calib.T_base_cam[:3, 3]
    T = wrist_frame_from_points(base, handedness)
    return (T, base, rms) if T is not None else None


def umeyama(src: NDArray[np.floating], dst: NDArray[np.floating], with_scale: bool = True) -> tuple[NDArray, NDArray, float]:
    """R, t, s minimising || s R src + t - dst || over point pairs (N, 3)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var = float(np.mean(np.sum(a * a, axis=1)))
    s = float(np.trace(np.diag(S) @ D) / var) if with_scale and var > 1e-12 else 1.0
    return R, md - s * R @ ms, s


def refine_wrist_by_triangulation(calibs: Sequence[CameraCalibration], landmarks_px: Sequence[NDArray[np.floating]],
                                  model_m: NDArray[np.floating] | None, handedness: str,
                                  max_reprojection_px: float) -> tuple[Mat4, NDArray[np.float64]] | None:
    """The wrist pose from the landmarks triangulated across views (2 or more), or None.

    Landmarks that reproject worse than ``max_reprojection_px`` in a view are dropped; the missing
    ones are filled from the metric model (``model_m``, any frame) fitted to the good ones by a
    similarity transform. Returns ``(T_base_wrist, landmarks in the base frame (21, 3))``.
    """
    if len(calibs) < 2:
        return None
    px = np.stack([np.asarray(lm, dtype=np.float64).reshape(21, 2) for lm in landmarks_px])
    points, reproj = triangulate_points(list(calibs), px)
    good = np.all(np.isfinite(points), axis=1) & np.all(np.nan_to_num(reproj, nan=np.inf) <= max_reprojection_px, axis=0)
    if good.sum() < 4:
        return None
    pts = np.where(good[:, None], points, np.nan)
    if not good.all() and model_m is not None:
        R, t, s = umeyama(np.asarray(model_m)[good], points[good])
        filled = s * np.asarray(model_m) @ R.T + t
        pts = np.where(good[:, None], points, filled)
    T = wrist_frame_from_points(pts, handedness)
    return (T, pts) if T is not None else None
