"""Shared post-processing (mask outlier removal, convex-hull IoU) and keep-best tracking."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.types import Reconstruction
from perception.config import VisualHullConfig
from perception.geometry_utils import T_cam_frame, project_points
from perception.reconstruction import (
    ReconstructionResult,
    ReconstructionTracker,
    gather_views,
    mask_quality,
    remove_mask_outliers,
    with_wrist_pose,
)
from perception.reconstruction.postprocess import hull_iou
from tests.perception.synthetic import Scene, camera, surface_points_wrist


def test_outlier_removal_follows_the_reference_rule(cup_scene: Scene) -> None:
    views, _ = gather_views(cup_scene.frame, cup_scene.obs)
    # Just inside the cup: true surface points on the silhouette rim fall either side of the
    # rasterised mask edge.
    centre = cup_scene.object.T_wrist_shape[:3, 3]
    obj = centre + 0.9 * (surface_points_wrist(cup_scene.object, 500) - centre)
    hand_inside = np.array([[0.05, 0.0, 0.0]])  # centre of the palm box: in every hand mask
    far = np.array([[0.0, 0.0, 0.20], [np.nan, 0.0, 0.0]])  # outside every mask; not finite
    hand, kept_obj = remove_mask_outliers(views, cup_scene.T_base_wrist, np.vstack([hand_inside, far]),
                                          np.vstack([obj, far, hand_inside]))
    assert np.allclose(hand, hand_inside)
    # Every true object point is inside hand-or-object in every view (the hand may occlude it);
    # the palm centre projects into the hand masks, so it passes the object rule too.
    assert len(kept_obj) == len(obj) + 1


def test_hull_iou_is_one_for_a_convex_silhouette() -> None:
    mask = np.zeros((480, 640), bool)
    square = np.array([[100, 100], [300, 100], [300, 250], [100, 250]], np.int32)
    cv2.fillConvexPoly(mask.view(np.uint8), square, 1)
    pts = np.vstack([square, [[200, 180], [150, 120]]]).astype(np.float32)
    assert hull_iou(pts, mask) == pytest.approx(1.0)
    assert hull_iou(pts[:2], mask) == 0.0
    half = pts.copy()
    half[:, 0] = np.minimum(half[:, 0], 200)
    assert hull_iou(half, mask) == pytest.approx(0.5, abs=0.01)


def test_quality_is_high_for_the_true_surface_and_low_for_a_shifted_one(cup_scene: Scene) -> None:
    views, _ = gather_views(cup_scene.frame, cup_scene.obs)
    obj = surface_points_wrist(cup_scene.object, 2000)
    hand = surface_points_wrist(cup_scene.hand, 2000)
    good = mask_quality(views, cup_scene.T_base_wrist, hand, obj)
    shifted = mask_quality(views, cup_scene.T_base_wrist, hand + [0.0, 0.0, 0.05], obj + [0.0, 0.0, 0.05])
    assert all(good[k] > shifted[k] for k in good)
    # The true object's hull covers its (partly occluded) silhouette: IoU high but not 1.
    assert min(good[k] for k in good if k.endswith("object")) > 0.7


def _rec(quality_per_term: float, n_views: int = 2, t_s: float = 0.0) -> Reconstruction:
    ious = {f"cam{i}/{p}": quality_per_term for i in range(n_views) for p in ("hand", "object")}
    return Reconstruction(t_s=t_s, T_base_wrist=np.eye(4), hand_points_wrist=np.zeros((10, 3)),
                          object_points_wrist=np.zeros((10, 3)), quality=sum(ious.values()), ious=ious)


def test_tracker_keeps_the_best_and_resets() -> None:
    tracker = ReconstructionTracker.from_config(VisualHullConfig(keep_quality=2.1, reset_after_failures=3))
    first = _rec(0.3)
    assert tracker.update(ReconstructionResult(first)) is first  # nothing kept yet: take it
    better = _rec(0.4)
    assert tracker.update(better) is better  # beats the kept one
    assert tracker.update(_rec(0.35)) is better  # worse and below 2.1 / 4
    assert tracker.update(ReconstructionResult.empty("no hand")) is better
    good_enough = _rec(0.55)  # sum 2.2 >= 2.1
    assert tracker.update(good_enough) is good_enough
    above_threshold = _rec(0.53)  # worse than the kept one, but passes the threshold: fresher wins
    assert tracker.update(above_threshold) is above_threshold
    for _ in range(2):
        assert tracker.update(None) is above_threshold
    assert tracker.update(None) is None  # the third failure in a row drops it
    assert tracker.update(_rec(0.1)) is not None
    tracker.reset()
    assert tracker.kept is None and tracker.failures == 0


def test_tracker_compares_mean_iou_across_view_counts() -> None:
    tracker = ReconstructionTracker(keep_quality=2.1, reset_after_failures=5)
    two = _rec(0.5, n_views=2)  # sum 2.0
    tracker.update(two)
    one = _rec(0.45, n_views=1)  # sum 0.9 but mean 0.45 < 0.5
    assert tracker.update(one) is two
    one_good = _rec(0.6, n_views=1)  # mean 0.6 >= 2.1 / 4
    assert tracker.update(one_good) is one_good


def test_with_wrist_pose_moves_the_base_frame_clouds() -> None:
    rec = _rec(0.5)
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    moved = with_wrist_pose(rec, T)
    assert np.allclose(moved.object_points_base, rec.object_points_wrist + [0.1, 0.2, 0.3])
    assert np.allclose(moved.object_points_wrist, rec.object_points_wrist)


def test_projection_matches_opencv_with_distortion() -> None:
    dist = np.array([-0.12, 0.05, 0.001, -0.0015, -0.01])
    cam = camera("d", np.array([0.0, -0.6, 0.5]), np.array([0.6, 0.0, 0.3]), dist=dist)
    T_base_wrist = np.eye(4)
    T_base_wrist[:3, 3] = [0.6, 0.0, 0.3]
    pts = np.random.default_rng(0).uniform(-0.2, 0.2, (500, 3))
    T = T_cam_frame(cam, T_base_wrist)
    uv, front = project_points(cam, T, pts)
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], cam.K, dist)
    assert front.all()
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 0.01


def test_hand_points_hidden_behind_the_object_in_one_view_are_kept(cup_scene: Scene) -> None:
    """A finger one camera sees only behind the object is still hand (the clearance check needs it);
    a point no view sees as hand is not."""
    import dataclasses

    views, _ = gather_views(cup_scene.frame, cup_scene.obs)
    behind = np.array([[0.05, 0.0, 0.03]])  # a hand point: behind the cup in view 0, hand in view 1
    object_only = np.array([[0.05, 0.0, 0.06]])  # object in both views, hand in neither
    edited = []
    for i, v in enumerate(views):
        hand_mask, object_mask = v.hand_mask.copy(), v.object_mask.copy()
        for p, hand_here in ((behind, i == 1), (object_only, False)):
            uv, _ = project_points(v.calib, T_cam_frame(v.calib, cup_scene.T_base_wrist), p)
            c, r = np.rint(uv[0]).astype(int)
            hand_mask[r - 2:r + 3, c - 2:c + 3] = hand_here
            object_mask[r - 2:r + 3, c - 2:c + 3] = not hand_here
        edited.append(dataclasses.replace(v, hand_mask=hand_mask, object_mask=object_mask))
    hand, _ = remove_mask_outliers(edited, cup_scene.T_base_wrist, np.vstack([behind, object_only]), np.zeros((0, 3)))
    assert np.allclose(hand, behind)
