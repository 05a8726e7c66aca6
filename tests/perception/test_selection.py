"""Grasp selection: nearest (with the 180 deg flip), hysteresis, reachability, workspace, standoff."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import pose_distance
from core.types import GraspSet
from perception.config import GraspConfig, VisualHullConfig
from perception.grasps import FLIP_Z, AntipodalPlanner, GraspSelector, grasps_in_base
from tests.perception.synthetic import pose

CFG = GraspConfig()
T_BASE_WRIST = pose((0.1, 0.2, -0.3), (0.6, 0.1, 0.3))


def _grasps(*xyz: tuple[float, float, float], t_s: float = 0.0, jitter_m: float = 0.0) -> GraspSet:
    T = np.stack([pose((0.0, np.pi / 2, 0.0), p) for p in xyz])
    T[:, :3, 3] += jitter_m
    n = len(xyz)
    # Equal scores: these tests are about distances (the score term has its own test).
    return GraspSet(t_s=t_s, T_wrist_grasp=T, scores=np.full(n, 0.8), widths_m=np.full(n, 0.05))


def _gripper_at(gs: GraspSet, i: int, offset_wrist: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    T = gs.T_wrist_grasp[i].copy()
    T[:3, 3] += offset_wrist
    return T_BASE_WRIST @ T


def test_picks_the_nearest_and_builds_the_standoff() -> None:
    gs = _grasps((0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.1, 0.0))
    sel = GraspSelector(CFG)
    res = sel.select(gs, T_BASE_WRIST, _gripper_at(gs, 2, (0.01, 0.0, 0.0)))
    assert res.ok and res.choice.index == 2 and not res.choice.flipped
    c = res.choice
    assert np.allclose(c.T_base_grasp, T_BASE_WRIST @ gs.T_wrist_grasp[2])
    back = c.T_base_grasp[:3, 3] - c.T_base_standoff[:3, 3]
    assert np.allclose(back, 0.15 * c.T_base_grasp[:3, 2])
    assert np.allclose(c.T_base_standoff[:3, :3], c.T_base_grasp[:3, :3])
    assert c.width_m == 0.05 and c.cost_m == pytest.approx(0.01)


def test_grasps_follow_the_wrist() -> None:
    gs = _grasps((0.0, 0.0, 0.0))
    moved = pose((0.0, 0.0, 0.5), (0.7, 0.0, 0.4))
    res = GraspSelector(CFG).select(gs, moved, np.eye(4))
    assert np.allclose(res.choice.T_base_grasp, moved @ gs.T_wrist_grasp[0])
    assert np.allclose(grasps_in_base(moved, gs.T_wrist_grasp)[0], res.choice.T_base_grasp)


def test_hysteresis_keeps_the_choice_on_small_changes() -> None:
    gs = _grasps((0.0, 0.0, 0.0), (0.1, 0.0, 0.0))
    sel = GraspSelector(CFG)
    assert sel.select(gs, T_BASE_WRIST, _gripper_at(gs, 0, (0.04, 0.0, 0.0))).choice.index == 0
    # Grasp 1 is now nearer by 0.01 m < hysteresis (0.02 m): no flip, also after a re-plan that
    # moved every grasp by 1 mm.
    assert sel.select(gs, T_BASE_WRIST, _gripper_at(gs, 0, (0.055, 0.0, 0.0))).choice.index == 0
    replanned = _grasps((0.0, 0.0, 0.0), (0.1, 0.0, 0.0), t_s=1.0, jitter_m=0.001)
    assert sel.select(replanned, T_BASE_WRIST, _gripper_at(gs, 0, (0.055, 0.0, 0.0))).choice.index == 0
    # Nearer by 0.04 m: switch.
    assert sel.select(gs, T_BASE_WRIST, _gripper_at(gs, 0, (0.07, 0.0, 0.0))).choice.index == 1
    sel.reset()
    assert sel.select(gs, T_BASE_WRIST, _gripper_at(gs, 0, (0.055, 0.0, 0.0))).choice.index == 1


def _room(gs: GraspSet, hand: np.ndarray) -> np.ndarray:
    """What the chain hands the selector once per plan: each grasp's clearance box to the hand."""
    return AntipodalPlanner(CFG).hand_room_m(gs.T_wrist_grasp, hand)


def test_a_grasp_farther_from_the_hand_wins_over_a_slightly_nearer_one() -> None:
    # Two side grasps 3 cm apart across the fingers (grasp y); the hand lies beside grasp 0's
    # clearance box, 5 mm out. The gripper is 1 cm nearer grasp 0.
    gs = _grasps((0.0, 0.0, 0.0), (0.0, -0.03, 0.0))
    hand = gs.T_wrist_grasp[0][:3, :3] @ np.array([0.0, CFG.clearance_half_y_m + 0.005, -0.05]) + gs.T_wrist_grasp[0][:3, 3]
    gripper = _gripper_at(gs, 0, (0.0, 0.01, 0.0))
    assert GraspSelector(CFG.model_copy(update={"hand_distance_weight": 0.0})).select(
        gs, T_BASE_WRIST, gripper, _room(gs, hand[None])).choice.index == 0  # nearest only
    res = GraspSelector(CFG).select(gs, T_BASE_WRIST, gripper, _room(gs, hand[None]))
    assert res.choice.index == 1  # 3 cm more room from the hand outweighs 3 cm more travel at weight 2
    # Beyond hand_distance_cap_m of room both count the same: the nearer grasp again.
    far = hand + np.array([0.0, 0.3, 0.0])
    assert GraspSelector(CFG).select(gs, T_BASE_WRIST, gripper, _room(gs, far[None])).choice.index == 0


def test_room_from_the_hand_does_not_buy_a_much_worse_scored_grasp() -> None:
    # As in the make demo's red cup: a grasp scored 0.59 with 39 mm between its box and the hand,
    # and one scored 0.25 with 56 mm, equally near the gripper.
    gs = _grasps((0.0, 0.0, 0.0), (0.0, -0.017, 0.0))
    gs = GraspSet(t_s=0.0, T_wrist_grasp=gs.T_wrist_grasp, scores=np.array([0.59, 0.25]), widths_m=gs.widths_m)
    hand = gs.T_wrist_grasp[0][:3, :3] @ np.array([0.0, CFG.clearance_half_y_m + 0.039, -0.05]) + gs.T_wrist_grasp[0][:3, 3]
    gripper = _gripper_at(gs, 0, (0.0, -0.0085, 0.0))
    assert GraspSelector(CFG.model_copy(update={"score_weight_m": 0.0})).select(
        gs, T_BASE_WRIST, gripper, _room(gs, hand[None])).choice.index == 1  # room alone: the poorer grasp
    assert GraspSelector(CFG).select(gs, T_BASE_WRIST, gripper, _room(gs, hand[None])).choice.index == 0


def test_the_flip_nearer_the_gripper_orientation_is_chosen() -> None:
    gs = _grasps((0.0, 0.0, 0.0))
    gripper = T_BASE_WRIST @ gs.T_wrist_grasp[0] @ FLIP_Z @ pose((0.0, 0.0, 0.2))  # flipped, 0.2 rad off
    res = GraspSelector(CFG).select(gs, T_BASE_WRIST, gripper)
    assert res.choice.flipped
    assert np.allclose(res.choice.T_base_grasp, T_BASE_WRIST @ gs.T_wrist_grasp[0] @ FLIP_Z)
    _, angle = pose_distance(res.choice.T_base_grasp, gripper)
    assert angle == pytest.approx(0.2, abs=1e-6)
    # Same approach axis and grasp centre, closing axis reversed: the same grasp for the object.
    T, T_orig = res.choice.T_base_grasp, T_BASE_WRIST @ gs.T_wrist_grasp[0]
    assert np.allclose(T[:3, 2], T_orig[:3, 2]) and np.allclose(T[:3, 0], -T_orig[:3, 0])
    assert np.allclose(T[:3, 3], T_orig[:3, 3])


def test_unreachable_and_out_of_workspace_grasps_are_skipped() -> None:
    gs = _grasps((0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.1, 0.0))
    T_base = grasps_in_base(T_BASE_WRIST, gs.T_wrist_grasp)
    p0, p1 = T_base[0, :3, 3], T_base[1, :3, 3]
    calls: list[np.ndarray] = []

    def reachable(T: np.ndarray) -> bool:  # grasp 0 is out of the arm's reach
        calls.append(T)
        return bool(np.linalg.norm(T[:3, 3] - p0) > 0.03)

    res = GraspSelector(CFG, reachable=reachable).select(gs, T_BASE_WRIST, _gripper_at(gs, 0))
    assert res.ok and res.choice.index in (1, 2)
    assert len(calls) <= 6  # lazily, nearest first (grasp and standoff), not every grasp
    # A workspace box whose face passes between grasp 0 and grasp 1 excludes grasp 1.
    k = int(np.argmax(np.abs(p1 - p0)))
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    if p1[k] > p0[k]:
        hi[k] = (p0[k] + p1[k]) / 2
    else:
        lo[k] = (p0[k] + p1[k]) / 2
    res = GraspSelector(CFG, workspace_min_m=lo, workspace_max_m=hi).select(gs, T_BASE_WRIST, _gripper_at(gs, 1))
    assert res.ok and res.choice.index != 1


def test_no_choice_says_why() -> None:
    gs = _grasps((0.0, 0.0, 0.0))
    empty = GraspSet(t_s=0.0, T_wrist_grasp=np.zeros((0, 4, 4)), scores=np.zeros(0), widths_m=np.zeros(0),
                     reason="no hand points: the hand clearance cannot be checked")
    sel = GraspSelector(CFG, reachable=lambda T: False)
    assert "no hand points" in sel.select(empty, T_BASE_WRIST, np.eye(4)).reason
    assert "reachable" in sel.select(gs, T_BASE_WRIST, np.eye(4)).reason
    bad = T_BASE_WRIST.copy()
    bad[0, 3] = np.nan
    assert "wrist pose" in GraspSelector(CFG).select(gs, bad, np.eye(4)).reason
    assert "gripper pose" in GraspSelector(CFG).select(gs, T_BASE_WRIST, np.full((4, 4), np.nan)).reason
    far = GraspSelector(CFG, workspace_min_m=[5, 5, 5], workspace_max_m=[6, 6, 6])
    assert "workspace" in far.select(gs, T_BASE_WRIST, np.eye(4)).reason
    with pytest.raises(ValueError, match="workspace box"):
        GraspSelector(CFG, workspace_min_m=[0, 0, 0], workspace_max_m=[1, -1, 1])


def test_end_to_end_choice_follows_the_moving_hand(cup_scene) -> None:
    from perception.config import GraspConfig, VisualHullConfig
    from perception.grasps import AntipodalPlanner
    from perception.reconstruction import ReconstructionTracker, make_reconstructor

    tracker = ReconstructionTracker.from_config(VisualHullConfig())
    rec = tracker.update(make_reconstructor(VisualHullConfig()).reconstruct(cup_scene.frame, cup_scene.obs))
    gs = AntipodalPlanner(CFG).plan(rec.object_points_wrist, rec.hand_points_wrist, t_s=rec.t_s)
    assert len(gs) > 0, gs.reason
    sel = GraspSelector(CFG)
    gripper = pose(xyz=(0.3, 0.0, 0.5))
    first = sel.select(gs, rec.T_base_wrist, gripper).choice
    # The person moves the hand 1 cm: the same grasp, moved with the wrist.
    step = pose((0.0, 0.0, 0.02), (0.01, 0.0, 0.0))
    T_moved = step @ rec.T_base_wrist
    second = sel.select(gs, T_moved, gripper).choice
    assert second.index == first.index and second.flipped == first.flipped
    assert np.allclose(second.T_base_grasp, step @ first.T_base_grasp)
