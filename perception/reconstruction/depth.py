"""Depth baseline ("DB" in the paper): back-project the aligned depth inside the masks.

For every view whose camera gives depth (``CameraFrame.depth_m``, metres, aligned to the colour
image), the pixels inside the hand mask become hand points and those inside the object mask object
points. Clouds are cropped to the wrist cube and thinned to one point per voxel, then filtered and
scored by the shared post-processing against the masks of every view.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import Mat4, Observation, Points, StereoFrame, invert, transform_points
from perception.config import ReconstructionConfig
from perception.reconstruction.base import ReconstructionResult, Reconstructor, ViewInput, views_and_wrist
from perception.reconstruction.postprocess import finish

logger = logging.getLogger(__name__)


def backproject(view: ViewInput, mask: NDArray[np.bool_], depth_min_m: float, depth_max_m: float) -> Points:
    """Camera-frame points (N, 3) of the mask pixels with a valid depth reading.

    Pixels are undistorted with the calibration (``cv2.undistortPoints``) before scaling by depth,
    which is the distance along the optical axis (RealSense's z-depth).
    """
    if view.depth_m is None:
        return np.empty((0, 3))
    depth = view.depth_m
    valid = mask & np.isfinite(depth) & (depth >= depth_min_m) & (depth <= depth_max_m)
    rows, cols = np.nonzero(valid)
    if rows.size == 0:
        return np.empty((0, 3))
    px = np.stack([cols, rows], axis=1).astype(np.float64).reshape(-1, 1, 2)
    norm = cv2.undistortPoints(px, view.calib.K, np.asarray(view.calib.dist, dtype=np.float64)).reshape(-1, 2)
    z = depth[rows, cols].astype(np.float64)
    return np.column_stack([norm[:, 0] * z, norm[:, 1] * z, z])


def voxel_thin(points: Points, voxel_m: float, half_cube_m: float) -> Points:
    """Points inside the cube ``[-half_cube_m, half_cube_m]^3``, one (the mean) per voxel."""
    inside = np.all(np.abs(points) <= half_cube_m, axis=1)
    pts = points[inside]
    if pts.shape[0] == 0:
        return pts
    keys = np.floor((pts + half_cube_m) / voxel_m).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((counts.size, 3))
    np.add.at(sums, inverse, pts)
    return sums / counts[:, None]


class DepthReconstructor(Reconstructor):
    """Clouds from the aligned depth of the views that have it (the paper's DB used one camera)."""

    name = "depth"

    def __init__(self, cfg: ReconstructionConfig) -> None:
        self.cfg = cfg

    def clouds(self, views: list[ViewInput], T_base_wrist: Mat4) -> tuple[Points, Points]:
        """Raw hand and object clouds in the wrist frame from every view with depth."""
        T_wrist_base = invert(T_base_wrist)
        hand: list[Points] = []
        obj: list[Points] = []
        for view in views:
            if view.depth_m is None:
                continue
            T_wrist_cam = T_wrist_base @ view.calib.T_base_cam
            for out, mask in ((hand, view.hand_mask), (obj, view.object_mask & ~view.hand_mask)):
                pts_cam = backproject(view, mask, self.cfg.depth_min_m, self.cfg.depth_max_m)
                out.append(transform_points(T_wrist_cam, pts_cam))
        half = self.cfg.cube_m / 2
        return (
            voxel_thin(np.concatenate(hand) if hand else np.empty((0, 3)), self.cfg.voxel_m, half),
            voxel_thin(np.concatenate(obj) if obj else np.empty((0, 3)), self.cfg.voxel_m, half),
        )

    def reconstruct(self, frame: StereoFrame, obs: Observation) -> ReconstructionResult:
        """Back-project, thin, filter and score (a few ms per view with depth).

        Empty result with a reason when no view gives depth, for missing or empty masks, no valid
        wrist pose, or too few valid depth readings. Raises ``ReconstructionInputError`` for a mask
        or depth image whose size differs from its calibration.
        """
        views, T_base_wrist, reason = views_and_wrist(frame, obs)
        if not views:
            return ReconstructionResult.empty(reason)
        if not any(v.depth_m is not None for v in views):
            return ReconstructionResult.empty(
                "depth backend: no view gives depth (set cameras.views[].depth: true)"
            )
        if T_base_wrist is None:
            return ReconstructionResult.empty(reason)
        hand, obj = self.clouds(views, T_base_wrist)
        return finish(views, T_base_wrist, hand, obj, t_s=frame.t_s, backend=self.name, min_points=self.cfg.min_points)
