"""Antipodal grasp planner: analytic clouds, the hand filter, the approach hint, bad clouds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.types import invert, transform_points
from perception.config import GraspConfig, VisualHullConfig
from perception.grasps import AntipodalPlanner, box_distance_m, points_in_box
from perception.reconstruction import make_reconstructor
from tests.perception.synthetic import Box, Cylinder, Scene, pose, surface_points_wrist

CFG = GraspConfig()
CONE_RAD = math.atan(CFG.friction_coeff)
FAR_HAND = np.array([[1.0, 1.0, 1.0]])  # a hand point nowhere near the object
CUP = Cylinder(0.03, 0.10, pose((0.4, -0.3, 0.2), (0.02, -0.01, 0.05)))
BOX = Box((0.05, 0.07, 0.12), pose((0.2, 0.5, -0.1), (0.0, 0.03, 0.06)))


def _in_shape_frame(shape, gs):
    T = np.einsum("ij,njk->nik", invert(shape.T_wrist_shape), gs.T_wrist_grasp)
    return T[:, :3, 0], T[:, :3, 3] - CFG.grasp_depth_m * T[:, :3, 2], T  # closing axis, grasp centre


def _check_frames(gs) -> None:
    R = gs.T_wrist_grasp[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.all(np.diff(gs.scores) <= 1e-12)  # best first
    assert np.all(gs.widths_m <= CFG.max_width_m)


def test_cylinder_grasps_cross_its_diameter() -> None:
    cloud = surface_points_wrist(CUP, 1500, seed=3)
    gs = AntipodalPlanner(CFG).plan(cloud, FAR_HAND)
    assert len(gs) >= 20, gs.reason
    _check_frames(gs)
    x, centre, _ = _in_shape_frame(CUP, gs)
    # The closing line passes the axis within r sin(cone) (antipodal on a circle) plus sampling
    # noise, and is tilted from the cross-section by at most the cone.
    xy = x[:, :2] / np.linalg.norm(x[:, :2], axis=1, keepdims=True)
    axis_dist = np.abs(centre[:, 0] * xy[:, 1] - centre[:, 1] * xy[:, 0])
    assert np.all(axis_dist <= CUP.radius_m * math.sin(CONE_RAD) + 0.005)
    assert np.all(np.abs(x[:, 2]) <= math.sin(CONE_RAD) + 0.1)
    # Width: a chord near the diameter, never more than the 2F-85 opening.
    assert np.all(gs.widths_m >= 2 * CUP.radius_m * math.cos(CONE_RAD) - 0.005)
    assert np.all(gs.widths_m <= min(0.085, CFG.max_width_m - CFG.width_margin_m))
    # Approach axes are perpendicular to the closing axis.
    assert np.allclose(np.einsum("ni,ni->n", gs.T_wrist_grasp[:, :3, 0], gs.T_wrist_grasp[:, :3, 2]), 0, atol=1e-9)


def test_box_grasps_close_across_a_face_pair() -> None:
    cloud = surface_points_wrist(BOX, 1500, seed=4)
    gs = AntipodalPlanner(CFG).plan(cloud, FAR_HAND)
    assert len(gs) >= 20, gs.reason
    _check_frames(gs)
    x, _, _ = _in_shape_frame(BOX, gs)
    face = np.argmax(np.abs(x), axis=1)
    assert np.all(np.abs(x).max(axis=1) >= math.cos(CONE_RAD) - 0.05)
    assert not np.any(face == 2)  # 12 cm: wider than the gripper
    # A closing axis tilted within the cone sees the face pair a little wider.
    expected = np.asarray(BOX.size_m)[face]
    assert np.all(gs.widths_m >= expected - 0.005)
    assert np.all(gs.widths_m <= expected / math.cos(CONE_RAD) + 0.01)


def test_no_object_point_reaches_the_palm() -> None:
    cloud = surface_points_wrist(CUP, 1500, seed=3)
    gs = AntipodalPlanner(CFG).plan(cloud, FAR_HAND)
    for T in gs.T_wrist_grasp[:30]:  # a plain loop: an independent check of the vectorised one
        local = transform_points(invert(T), cloud)
        behind = (local[:, 2] < -CFG.finger_depth_m) & (np.abs(local[:, 1]) <= CFG.palm_width_m / 2) \
            & (np.abs(local[:, 0]) <= CFG.max_width_m / 2)
        assert not behind.any()


def test_grasps_on_the_reconstructed_hull(cup_scene: Scene) -> None:
    rec = make_reconstructor(VisualHullConfig()).reconstruct(cup_scene.frame, cup_scene.obs).reconstruction
    gs = AntipodalPlanner(CFG).plan(rec.object_points_wrist, rec.hand_points_wrist)
    assert len(gs) >= 1, gs.reason
    _check_frames(gs)
    assert gs.rejected_by_hand > 0  # the cup is held against the palm
    counts = points_in_box(gs.T_wrist_grasp, rec.hand_points_wrist, CFG.clearance_half_x_m, CFG.clearance_half_y_m,
                           CFG.clearance_z_min_m, CFG.clearance_z_max_m)
    assert np.all(counts == 0)


def _naive_in_box(T_all, pts, c: GraspConfig) -> np.ndarray:
    out = []
    for T in T_all:
        local = transform_points(invert(T), pts)
        out.append(int(np.sum((np.abs(local[:, 0]) <= c.clearance_half_x_m) & (np.abs(local[:, 1]) <= c.clearance_half_y_m)
                              & (local[:, 2] >= c.clearance_z_min_m) & (local[:, 2] <= c.clearance_z_max_m))))
    return np.array(out)


def test_hand_points_in_a_grasp_box_remove_that_grasp() -> None:
    cloud = surface_points_wrist(CUP, 1500, seed=3)
    planner = AntipodalPlanner(CFG)
    free = planner.plan(cloud, FAR_HAND)
    top = free.T_wrist_grasp[0]
    # A finger of the person in the top grasp's approach corridor, and one right at its centre.
    hand = transform_points(top, np.array([[0.0, 0.0, 0.10], [0.0, 0.0, -0.02]]))
    blocked = planner.plan(cloud, hand)
    assert blocked.rejected_by_hand > 0
    dist = np.linalg.norm(blocked.T_wrist_grasp[:, :3, 3] - top[:3, 3], axis=1)
    same = (dist < 1e-9) & np.all(np.isclose(blocked.T_wrist_grasp[:, :3, :3], top[:3, :3]), axis=(1, 2))
    assert not same.any()
    assert np.all(_naive_in_box(blocked.T_wrist_grasp, hand, CFG) == 0)


def test_vectorised_box_count_matches_a_loop() -> None:
    rng = np.random.default_rng(5)
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (300, 1, 1))
    T[:, :3, :3] = Rotation.random(300, random_state=6).as_matrix()
    T[:, :3, 3] = rng.uniform(-0.1, 0.1, (300, 3))
    pts = rng.uniform(-0.2, 0.2, (4000, 3))  # 1.2M pairs: exercises the chunking
    counts = points_in_box(T, pts, CFG.clearance_half_x_m, CFG.clearance_half_y_m, CFG.clearance_z_min_m,
                           CFG.clearance_z_max_m)
    assert counts.sum() > 0
    assert np.array_equal(counts, _naive_in_box(T, pts, CFG))


def test_box_distance_is_zero_inside_and_the_gap_outside_the_box() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(8)
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3] = Rotation.random(50, random_state=9).as_matrix()
    T[:, :3, 3] = rng.uniform(-0.1, 0.1, (50, 3))
    pts = rng.uniform(-0.25, 0.25, (700, 3))
    box = (CFG.clearance_half_x_m, CFG.clearance_half_y_m, CFG.clearance_z_min_m, CFG.clearance_z_max_m)
    d = box_distance_m(T, pts, *box)
    # Against a loop: the distance from each box (clamp the local point into it) to the nearest point.
    lo = np.array([-box[0], -box[1], box[2]])
    hi = np.array([box[0], box[1], box[3]])
    for k in range(len(T)):
        local = transform_points(invert(T[k]), pts)
        assert d[k] == pytest.approx(np.min(np.linalg.norm(local - np.clip(local, lo, hi), axis=1)), abs=1e-6)
    assert np.array_equal(d == 0.0, points_in_box(T, pts, *box) > 0)
    # One point 3 cm beyond the box's side across the fingers (y); no points at all.
    side = np.array([[0.0, CFG.clearance_half_y_m + 0.03, -0.05]])
    assert box_distance_m(np.eye(4)[None], side, *box)[0] == pytest.approx(0.03, abs=1e-6)
    assert box_distance_m(np.eye(4)[None], np.zeros((0, 3)), *box)[0] == np.inf


def test_approach_hint_is_respected() -> None:
    cloud = surface_points_wrist(CUP, 1500, seed=3)
    planner = AntipodalPlanner(CFG)
    hint = np.array([0.3, -1.0, 0.2]) / np.linalg.norm([0.3, -1.0, 0.2])
    free = planner.plan(cloud, FAR_HAND)
    hinted = planner.plan(cloud, FAR_HAND, approach_hint_wrist=hint * 2.0)  # any length
    assert len(hinted) > 0, hinted.reason
    align = hinted.T_wrist_grasp[:, :3, 2] @ hint
    assert np.all(align >= math.cos(CFG.approach_max_angle_rad) - 1e-9)
    assert align.max() > 0.9
    assert align.mean() > (free.T_wrist_grasp[:, :3, 2] @ hint).mean()
    only_approach = GraspConfig(weight_antipodal=0.0, weight_width=0.0, weight_centre=0.0, weight_approach=1.0)
    top = AntipodalPlanner(only_approach).plan(cloud, FAR_HAND, approach_hint_wrist=hint)
    assert top.T_wrist_grasp[0, :3, 2] @ hint > 0.95
    with pytest.raises(ValueError, match="approach_hint_wrist"):
        planner.plan(cloud, FAR_HAND, approach_hint_wrist=np.array([0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="approach_hint_wrist"):
        planner.plan(cloud, FAR_HAND, approach_hint_wrist=np.array([np.nan, 0.0, 1.0]))


def test_plans_are_deterministic_and_capped() -> None:
    cloud = surface_points_wrist(BOX, 1500, seed=4)
    a = AntipodalPlanner(CFG).plan(cloud, FAR_HAND)
    b = AntipodalPlanner(CFG).plan(cloud, FAR_HAND)
    assert np.array_equal(a.T_wrist_grasp, b.T_wrist_grasp)
    few = AntipodalPlanner(GraspConfig(num_candidates=5)).plan(cloud, FAR_HAND)
    assert len(few) == 5


@pytest.mark.parametrize(
    "cloud, hand, reason",
    [
        (np.zeros((3, 3)), FAR_HAND, "3 finite object points"),
        (np.full((50, 3), np.nan), FAR_HAND, "0 finite object points"),
        (np.empty((0, 3)), FAR_HAND, "0 finite object points"),
        (surface_points_wrist(CUP, 500), np.empty((0, 3)), "no hand points"),
        (surface_points_wrist(CUP, 500), None, "no hand points"),
        (np.random.default_rng(0).uniform(-0.1, 0.1, (10, 3)) * [1, 1, 0], FAR_HAND, ""),  # flat: no pair
        (surface_points_wrist(Cylinder(0.06, 0.2), 800), FAR_HAND, ""),  # 12 cm: wider than 85 mm
    ],
)
def test_degenerate_clouds_give_an_empty_set_with_a_reason(cloud, hand, reason: str) -> None:
    gs = AntipodalPlanner(CFG).plan(cloud, hand)
    assert len(gs) == 0
    assert gs.reason and reason in gs.reason
    assert gs.T_wrist_grasp.shape == (0, 4, 4)


def test_nan_points_are_dropped_not_propagated() -> None:
    cloud = surface_points_wrist(CUP, 1500, seed=3)
    cloud[::10] = np.nan
    gs = AntipodalPlanner(CFG).plan(cloud, np.vstack([FAR_HAND, [[np.nan, 0, 0]]]))
    assert len(gs) > 0 and np.all(np.isfinite(gs.T_wrist_grasp)) and np.all(np.isfinite(gs.scores))
