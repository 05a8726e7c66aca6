"""Where to look for a hand in a view that misses it, given another view that sees it.

The seeing view's hand centre is a ray; its points at ``hand.epipolar_depth_m`` (near to far)
project into the other view along the epipolar line. Square crops (the hand tracker's size for a
hand as big as the seen one) are laid along that segment, overlapping by a third, nearest first.
"""

from __future__ import annotations

import numpy as np

from core.types import CameraCalibration
from perception.config import HandConfig
from perception.hands.base import HandDetection
from perception.hands.mediapipe_hands import Region, square_region
from perception.triangulation import project_base_points, undistort_pixels


def epipolar_regions(src: CameraCalibration, hand: HandDetection, dst: CameraCalibration,
                     cfg: HandConfig, samples: int = 64) -> list[Region]:
    """Crops of ``dst`` covering the epipolar segment of ``hand``'s box centre in ``src``."""
    x0, y0, x1, y1 = hand.box
    uv = undistort_pixels(src, np.array([[(x0 + x1) / 2, (y0 + y1) / 2]]))[0]
    ray_cam = np.linalg.solve(src.K, np.array([uv[0], uv[1], 1.0]))
    near, far = cfg.epipolar_depth_m
    depths = np.geomspace(max(near, 0.05), max(far, near + 0.01), samples)
    T = src.T_base_cam
    pts_base = (T[:3, :3] @ (ray_cam[:, None] * depths[None, :])).T + T[:3, 3]
    px, front = project_base_points(dst, pts_base)
    side = max(cfg.min_crop_px, cfg.crop_scale * hand.size_px)
    ok = front & (px[:, 0] >= 0) & (px[:, 0] < dst.width) & (px[:, 1] >= 0) & (px[:, 1] < dst.height)
    regions: list[Region] = []
    last: np.ndarray | None = None
    for p in px[ok]:
        if last is not None and np.linalg.norm(p - last) < 0.66 * side:
            continue
        r = square_region(float(p[0]), float(p[1]), side, dst.width, dst.height)
        if r not in regions:
            regions.append(r)
        last = p
    return regions
