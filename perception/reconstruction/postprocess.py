"""Post-processing shared by every backend: mask outlier removal and the convex-hull IoU quality.

Works on any hand and object clouds in the wrist frame, so a learned backend (StereoHO) is filtered
and scored exactly like the visual hull and the depth baseline.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import Mat4, Points, Reconstruction
from perception.geometry_utils import T_cam_frame, pixel_indices, project_points
from perception.reconstruction.base import ReconstructionResult, ViewInput

logger = logging.getLogger(__name__)

HAND = "hand"
OBJECT = "object"


def remove_mask_outliers(
    views: Sequence[ViewInput], T_base_wrist: Mat4, hand_points_wrist: Points, object_points_wrist: Points
) -> tuple[Points, Points]:
    """Keep the points that every view's masks support.

    An object point survives if it projects inside the union of the hand and object masks in every
    view (the hand may occlude the object in one view), as the reference does. A hand point
    survives if it projects inside that union in every view and inside the hand mask in at least
    one: the object may occlude the hand in one view. The reference asked for the hand mask in
    every view, which dropped the fingers that one camera sees only behind the object - exactly
    the hand parts nearest the gripper, so the clearance check could not see them. Points outside
    an image or behind a camera are removed, as are non-finite points. Non-blocking numpy work,
    ~1 ms for 10^4 points and two views.
    """
    hand = _finite(hand_points_wrist)
    obj = _finite(object_points_wrist)
    keep_hand = np.ones(hand.shape[0], dtype=bool)
    hand_seen = np.zeros(hand.shape[0], dtype=bool)
    keep_obj = np.ones(obj.shape[0], dtype=bool)
    for view in views:
        T = T_cam_frame(view.calib, T_base_wrist)
        w, h = view.calib.width, view.calib.height
        either = (view.hand_mask | view.object_mask).ravel()
        if hand.shape[0]:
            uv, in_front = project_points(view.calib, T, hand)
            idx, inside = pixel_indices(uv, in_front, w, h)
            keep_hand &= either[idx] & inside
            hand_seen |= view.hand_mask.ravel()[idx] & inside
        if obj.shape[0]:
            uv, in_front = project_points(view.calib, T, obj)
            idx, inside = pixel_indices(uv, in_front, w, h)
            keep_obj &= either[idx] & inside
    keep_hand &= hand_seen
    return hand[keep_hand], obj[keep_obj]


def _finite(points: Points) -> Points:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


def hull_iou(uv: NDArray[np.float32], mask: NDArray[np.bool_]) -> float:
    """IoU between the filled convex hull of pixel points and a mask (0 for fewer than 3 points).

    The hull is rasterised with ``cv2.fillConvexPoly`` inside the bounding box of hull and mask only,
    which keeps the cost independent of the image size.
    """
    h, w = mask.shape
    pts = np.rint(uv).astype(np.int32)
    pts[:, 0] = np.clip(pts[:, 0], 0, w - 1)
    pts[:, 1] = np.clip(pts[:, 1], 0, h - 1)
    if pts.shape[0] < 3:
        return 0.0
    hull = cv2.convexHull(pts.reshape(-1, 1, 2))
    mx, my, mw, mh = cv2.boundingRect(mask.view(np.uint8))
    hx, hy, hw, hh = cv2.boundingRect(hull)
    if mw == 0:
        return 0.0
    x0, y0 = min(mx, hx), min(my, hy)
    x1, y1 = max(mx + mw, hx + hw), max(my + mh, hy + hh)
    canvas = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    cv2.fillConvexPoly(canvas, hull.reshape(-1, 2) - np.array([x0, y0], dtype=np.int32), 1)
    filled = canvas.view(bool)
    sub = mask[y0:y1, x0:x1]
    union = np.count_nonzero(filled | sub)
    return float(np.count_nonzero(filled & sub)) / union if union else 0.0


def mask_quality(
    views: Sequence[ViewInput], T_base_wrist: Mat4, hand_points_wrist: Points, object_points_wrist: Points
) -> dict[str, float]:
    """Per-view, per-part IoU (``"<camera>/hand"``, ``"<camera>/object"``) of the projected clouds.

    Each part's points are projected into each view; the IoU of the filled convex hull of the
    in-image pixels with that part's mask measures how well the cloud explains the silhouette.
    """
    ious: dict[str, float] = {}
    for view in views:
        T = T_cam_frame(view.calib, T_base_wrist)
        for part, pts, mask in ((HAND, hand_points_wrist, view.hand_mask), (OBJECT, object_points_wrist, view.object_mask)):
            key = f"{view.camera}/{part}"
            if pts.shape[0] < 3:
                ious[key] = 0.0
                continue
            uv, in_front = project_points(view.calib, T, pts)
            ious[key] = hull_iou(uv[in_front], mask)
    return ious


def finish(
    views: Sequence[ViewInput],
    T_base_wrist: Mat4,
    hand_points_wrist: Points,
    object_points_wrist: Points,
    *,
    t_s: float,
    backend: str,
    min_points: int,
) -> ReconstructionResult:
    """Outlier removal, quality and the minimum-size check: raw clouds to a ``ReconstructionResult``.

    Empty (with a reason) when fewer than ``min_points`` hand or object points survive.
    """
    hand, obj = remove_mask_outliers(views, T_base_wrist, hand_points_wrist, object_points_wrist)
    for part, pts, raw in ((HAND, hand, hand_points_wrist), (OBJECT, obj, object_points_wrist)):
        if pts.shape[0] < min_points:
            return ReconstructionResult.empty(
                f"{backend}: {pts.shape[0]} {part} points after mask outlier removal "
                f"(of {len(raw)}), need at least {min_points}"
            )
    ious = mask_quality(views, T_base_wrist, hand, obj)
    rec = Reconstruction(
        t_s=t_s,
        T_base_wrist=np.array(T_base_wrist, dtype=np.float64),
        hand_points_wrist=hand,
        object_points_wrist=obj,
        quality=float(sum(ious.values())),
        ious=ious,
        backend=backend,
    )
    return ReconstructionResult(rec)
