"""The state machine driven by scripted perception and fake robot parts through every path."""

from __future__ import annotations

import asyncio
import dataclasses
import concurrent.futures
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from core.errors import HardwareError
from control.interface import SafetyStatus
from control.motion import Motion, StopCondition, StopKind, StopReport
from handover.config import HandoverConfig, TaskConfig
from handover.fsm import STATES, HandoverTask, mermaid_diagram
from core.geometry import pose_from_vector
from core.latest import Latest
from handover.records import RunRecords
from core.types import HandoverTarget, Mat4
from tests.fakes import FakeArm, FakeGripper, side_grasp_target

OBJECT_P = np.array([0.60, 0.0, 0.35])

FAST = dict(no_object_timeout_s=0.6, target_max_age_s=0.2, stale_timeout_s=0.4, stable_time_s=0.05,
            approach_timeout_s=5.0, grasp_timeout_s=3.0, move_timeout_s=5.0, tick_hz=100.0)

Script = Callable[[float], "HandoverTarget | None"]


def still_person(t: float, i: int) -> HandoverTarget | None:
    return side_grasp_target(OBJECT_P, t_s=time.monotonic(), frame_index=i)


async def feed(targets: Latest[HandoverTarget], script, stop: asyncio.Event, hz: float = 50.0) -> None:
    t0 = time.monotonic()
    i = 0
    while not stop.is_set():
        tgt = script(time.monotonic() - t0, i)
        if tgt is not None:
            targets.put(tgt, tgt.t_s)
        i += 1
        await asyncio.sleep(1.0 / hz)


async def run(tmp_path: Path, script, *, gripper: FakeGripper | None = None, arm: FakeArm | None = None,
              during: Callable[[HandoverTask, FakeArm], None] | None = None, **task_kw):
    task_cfg = TaskConfig(**{**FAST, **task_kw})
    cfg = HandoverConfig(task=task_cfg)
    records = RunRecords(tmp_path, cfg, command="test")
    arm = arm or FakeArm(pose_from_vector(task_cfg.home_pose))
    gripper = gripper or FakeGripper()
    targets: Latest[HandoverTarget] = Latest("targets")
    pool = concurrent.futures.ThreadPoolExecutor(1)
    task = HandoverTask(cfg=task_cfg, arm=arm, gripper=gripper, targets=targets, records=records,
                        clock=time.monotonic, gripper_executor=pool)
    stop = asyncio.Event()
    feeder = asyncio.create_task(feed(targets, script, stop))
    watcher = None
    if during is not None:
        async def watch() -> None:
            while True:
                during(task, arm)
                await asyncio.sleep(0.01)
        watcher = asyncio.create_task(watch())
    try:
        out = await asyncio.wait_for(task.run_trial(), 20)
    finally:
        stop.set()
        await feeder
        if watcher:
            watcher.cancel()
        records.close()
        pool.shutdown()
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    path = [e["dst"] for e in events if e["kind"] == "transition"]
    return out, path, arm, gripper, events


async def test_success_path_visits_every_phase(tmp_path: Path) -> None:
    out, path, arm, gripper, events = await run(tmp_path, still_person)
    assert out.outcome == "delivered", out
    assert path == ["waiting_for_object", "approaching", "standoff", "grasping", "retracting", "delivering",
                    "releasing", "homing", "done"]
    assert out.grasped and out.delivered and out.t_s is not None and out.t_s > 0
    assert gripper.commands[-2:] == ["grasp", "open"]
    # The grasp setpoints (and only they) may enter the hand zone.
    assert any(near for _, near in arm.targets) and not arm.targets[0][1]
    assert any(e["kind"] == "perception" for e in events)
    assert set(out.phases_s) >= {"approaching", "grasping", "delivering"}


async def test_no_person_aborts_after_the_timeout_and_goes_home(tmp_path: Path) -> None:
    t0 = time.monotonic()
    out, path, arm, _, _ = await run(tmp_path, lambda t, i: None)
    assert out.outcome == "aborted" and "no hand-object pair" in out.failure
    assert path == ["waiting_for_object", "aborted", "homing", "done"]
    assert time.monotonic() - t0 >= FAST["no_object_timeout_s"]


async def test_failed_triangulation_counts_as_no_pair(tmp_path: Path) -> None:
    invalid = lambda t, i: side_grasp_target(OBJECT_P, t_s=time.monotonic(), frame_index=i, valid=False,  # noqa: E731
                                            reason="reprojection 9.1 px > 5 px")
    out, path, *_ = await run(tmp_path, invalid)
    assert out.outcome == "aborted" and "triangulation" in out.failure
    assert "approaching" not in path


async def test_pair_lost_mid_approach_holds_then_aborts(tmp_path: Path) -> None:
    def script(t: float, i: int):
        valid = t < 0.3
        return side_grasp_target(OBJECT_P, t_s=time.monotonic(), frame_index=i, valid=valid)
    arm = FakeArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.3)
    out, path, arm, _, events = await run(tmp_path, script, arm=arm)
    assert out.outcome == "aborted" and "no hand-object pair" in out.failure
    assert any(e["kind"] == "hold" for e in events)
    assert arm.holds >= 1


async def test_stale_perception_holds_the_arm_then_aborts(tmp_path: Path) -> None:
    def script(t: float, i: int):
        return still_person(t, i) if t < 0.3 else None  # perception stops producing
    arm = FakeArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.3)
    out, path, arm, _, events = await run(tmp_path, script, arm=arm, no_object_timeout_s=30.0)
    assert out.outcome == "aborted" and "stale" in out.failure
    holds = [e for e in events if e["kind"] == "hold"]
    assert holds and holds[0]["reason"] == "perception result stale"


async def test_stale_result_never_moves_the_arm(tmp_path: Path) -> None:
    # Results stamped 1 s in the past are always older than target_max_age_s: no setpoint from them.
    old = lambda t, i: side_grasp_target(OBJECT_P, t_s=time.monotonic() - 1.0, frame_index=i)  # noqa: E731
    out, path, arm, _, _ = await run(tmp_path, old, no_object_timeout_s=0.5)
    assert "approaching" not in path
    home = pose_from_vector(TaskConfig().home_pose)
    assert all(np.allclose(T, home) for T, _ in arm.targets)


async def test_missed_grasp_retries_then_succeeds(tmp_path: Path) -> None:
    tries = iter([False, True])
    out, path, _, gripper, _ = await run(tmp_path, still_person, gripper=FakeGripper(holds=lambda: next(tries)))
    assert out.outcome == "delivered" and out.grasp_attempts == 2
    assert path[:6] == ["waiting_for_object", "approaching", "standoff", "grasping", "standoff", "grasping"]
    assert gripper.commands[:4] == ["open", "grasp", "open", "grasp"]  # every trial starts open


async def test_missed_grasps_abort_after_the_retries(tmp_path: Path) -> None:
    out, path, _, gripper, _ = await run(tmp_path, still_person, gripper=FakeGripper(holds=lambda: False),
                                         max_grasp_retries=1)
    assert out.outcome == "aborted" and "closed on nothing 2 times" in out.failure
    assert gripper.commands.count("grasp") == 2
    assert path[-3:] == ["aborted", "homing", "done"]


async def test_object_reported_with_the_fingers_closed_is_a_miss(tmp_path: Path) -> None:
    """A gripper that says "object" at 0 mm holds nothing: retried, never carried."""
    class ClosedShut(FakeGripper):
        def grasp(self):  # type: ignore[override]
            res = super().grasp()
            return type(res)(True, 0.0) if self.commands.count("grasp") == 1 else res

    out, path, _, gripper, _ = await run(tmp_path, still_person, gripper=ClosedShut())
    assert out.outcome == "delivered" and out.grasp_attempts == 2
    assert path[3:6] == ["grasping", "standoff", "grasping"]


async def test_fingers_that_stopped_where_they_opened_are_a_miss(tmp_path: Path) -> None:
    """A gripper that says "object" at its open width never squeezed it (the 80 mm cup caught
    across a tilted line at 85-87 mm slipped out in the carry or was pulled over at the release):
    retried, never carried. 84 mm on the same gripper is a grasp."""
    class Wedged(FakeGripper):
        def grasp(self):  # type: ignore[override]
            res = super().grasp()
            return type(res)(True, 0.085) if self.commands.count("grasp") == 1 else res

    out, path, _, gripper, events = await run(tmp_path, still_person, gripper=Wedged(object_width_m=0.084))
    assert out.outcome == "delivered" and out.grasp_attempts == 2
    assert path[3:6] == ["grasping", "standoff", "grasping"]
    missed = next(e["reason"] for e in events if e.get("trigger") == "grasp_missed")
    assert "stopped at 85 mm, where they had opened" in missed


async def test_withdrawn_object_makes_the_arm_back_off(tmp_path: Path) -> None:
    def script(t: float, i: int):
        p = OBJECT_P + np.array([max(0.0, t - 0.15) * 1.5, 0.0, 0.0])  # pulled away at 1.5 m/s
        return side_grasp_target(p, t_s=time.monotonic(), frame_index=i)
    arm = FakeArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.2)
    out, path, arm, gripper, _ = await run(tmp_path, script, arm=arm)
    assert out.outcome == "aborted" and "withdrawn" in out.failure
    assert path[-3:] == ["aborted", "homing", "done"]
    assert "grasp" not in gripper.commands
    assert np.allclose(arm.T[:3, 3], pose_from_vector(TaskConfig().home_pose)[:3, 3], atol=0.03)


async def test_an_object_pulled_out_of_the_workspace_counts_as_withdrawn(tmp_path: Path) -> None:
    # As in the MuJoCo cell on a loaded machine: once the object is a few centimetres back no grasp
    # passes the workspace box, so every result after that carries the triangulated centroid and
    # no grasp. The withdrawal must still be seen (it was "perception stale" or the 10 s rule).
    def script(t: float, i: int):
        dx = max(0.0, t - 0.15) * 1.5
        p = OBJECT_P + np.array([dx, 0.0, 0.0])
        if dx < 0.05:
            return side_grasp_target(p, t_s=time.monotonic(), frame_index=i)
        return HandoverTarget(t_s=time.monotonic(), frame_index=i, valid=False, object_centroid_base=p,
                              centroid_checked=True, reason="all 10 grasps lie outside the workspace box")
    arm = FakeArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.2)
    out, path, arm, gripper, _ = await run(tmp_path, script, arm=arm)
    assert out.outcome == "aborted" and "withdrawn" in out.failure, out.failure
    assert path[-3:] == ["aborted", "homing", "done"]


async def test_the_10_s_rule_says_what_the_last_result_said(tmp_path: Path) -> None:
    # A pair in every view but no grasp (a reconstruction the planner finds nothing on): the rule's
    # abort names it instead of claiming there was no pair.
    def script(t: float, i: int):
        return HandoverTarget(t_s=time.monotonic(), frame_index=i, valid=False, object_centroid_base=OBJECT_P,
                              centroid_checked=True, reason="no grasp clear of the hand (all 40 rejected by the hand)")
    out, _, _, _, _ = await run(tmp_path, script)
    assert out.outcome == "aborted" and "no hand-object pair" in out.failure
    assert "the last result: no grasp clear of the hand" in out.failure, out.failure


async def test_a_centroid_that_failed_the_check_never_counts_as_withdrawn(tmp_path: Path) -> None:
    # A pair that failed the triangulation check says nothing about where the object is.
    def script(t: float, i: int):
        if t > 0.15 and i % 2:
            return HandoverTarget(t_s=time.monotonic(), frame_index=i, valid=False, reason="triangulation check failed",
                                  object_centroid_base=OBJECT_P + np.array([0.5, 0.0, 0.0]))
        return side_grasp_target(OBJECT_P, t_s=time.monotonic(), frame_index=i)
    out, _, _, _, _ = await run(tmp_path, script)
    assert out.outcome == "delivered", out.failure


async def test_protective_stop_enters_stopped_and_never_moves(tmp_path: Path) -> None:
    n_targets: list[int] = []

    def during(task: HandoverTask, arm: FakeArm) -> None:
        if task.state == "standoff" and arm.safety is SafetyStatus.NORMAL:
            arm.safety = SafetyStatus.PROTECTIVE_STOP
            n_targets.append(len(arm.targets))
    out, path, arm, _, _ = await run(tmp_path, still_person, during=during)
    assert path[-1] == "stopped" and out.outcome == "failed" and "protective_stop" in out.failure
    assert len(arm.targets) <= n_targets[0] + 1  # at most the setpoint of the tick in flight


async def test_lost_connection_raises_hardware_error(tmp_path: Path) -> None:
    def during(task: HandoverTask, arm: FakeArm) -> None:
        if task.state == "approaching":
            arm.safety, arm.fault = SafetyStatus.FAULT, "the robot connection was lost"
    with pytest.raises(HardwareError, match="connection was lost"):
        await run(tmp_path, still_person, during=during)


async def test_gripper_fault_raises_hardware_error(tmp_path: Path) -> None:
    g = FakeGripper()
    g.fault_on_grasp = True
    with pytest.raises(HardwareError, match="gripper fault"):
        await run(tmp_path, still_person, gripper=g)


async def test_object_dropped_during_retract(tmp_path: Path) -> None:
    g = FakeGripper()

    def during(task: HandoverTask, arm: FakeArm) -> None:
        if task.state == "retracting":
            g._width = 0.0  # the object slipped out: the fingers closed fully
    out, path, *_ = await run(tmp_path, still_person, gripper=g, during=during)
    assert out.outcome == "dropped" and not out.grasped


async def test_standoff_waits_for_a_stable_target(tmp_path: Path) -> None:
    def script(t: float, i: int):
        sway = 0.05 * np.sin(2 * np.pi * 2.0 * t) if t < 1.0 else 0.0  # sways fast for 1 s, then still
        return side_grasp_target(OBJECT_P + np.array([0, sway, 0]), t_s=time.monotonic(), frame_index=i)
    out, path, _, _, events = await run(tmp_path, script, stable_time_s=0.2)
    assert out.outcome == "delivered"
    t_grasp = next(e["t_s"] for e in events if e.get("dst") == "grasping")
    t_start = next(e["t_s"] for e in events if e.get("dst") == "waiting_for_object")
    assert t_grasp - t_start > 0.9


class PoseAtMoveArm(FakeArm):
    """Also records where the TCP was when each motion was sent, and at each state read (with the
    number of motions sent before it)."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.tcp_at_move: list[np.ndarray] = []
        self.reads: list[tuple[int, np.ndarray]] = []

    def move(self, motion: Motion):
        self.tcp_at_move.append(self.T[:3, 3].copy())
        return super().move(motion)

    def state(self):
        s = super().state()
        self.reads.append((len(self.tcp_at_move), s.T_base_tcp[:3, 3].copy()))
        return s


def _tcp_at_first_grasp_setpoint(arm: PoseAtMoveArm) -> np.ndarray:
    i = next(k for k, (_, near) in enumerate(arm.targets) if near)
    return arm.tcp_at_move[i]


@pytest.mark.parametrize("blend_m", [0.04, 0.0])
async def test_a_target_stable_on_the_way_makes_the_standoff_a_waypoint(tmp_path: Path, blend_m: float) -> None:
    # The arm comes down 5 cm from home to the standoff at 0.2 m/s; the person is still from the
    # start, so the stable rule holds after 0.05 s, long before the arm gets there.
    arm = PoseAtMoveArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.2)
    out, path, arm, _, events = await run(tmp_path, still_person, arm=arm, standoff_blend_m=blend_m)
    assert out.outcome == "delivered", out
    assert path[:4] == ["waiting_for_object", "approaching", "standoff", "grasping"]
    standoff_p = still_person(0.0, 0).T_base_standoff[:3, 3]
    from_standoff_m = float(np.linalg.norm(_tcp_at_first_grasp_setpoint(arm) - standoff_p))
    reach_m = TaskConfig().reach_pos_tol_m
    if blend_m > reach_m:
        # The grasp was commanded while the arm still moved toward the standoff, blend_m short of it.
        assert reach_m < from_standoff_m <= blend_m + 0.005, from_standoff_m
        reasons = [e["reason"] for e in events if e.get("dst") == "standoff"]
        assert reasons == ["passing the standoff pose, target stable"]
    else:
        assert from_standoff_m <= reach_m


async def test_an_unstable_target_still_stops_the_arm_at_the_standoff(tmp_path: Path) -> None:
    def script(t: float, i: int):
        sway = 0.05 * np.sin(2 * np.pi * 2.0 * t) if t < 1.0 else 0.0  # sways fast for 1 s, then still
        return side_grasp_target(OBJECT_P + np.array([0, sway, 0]), t_s=time.monotonic(), frame_index=i)
    arm = PoseAtMoveArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.5)
    out, path, arm, _, _ = await run(tmp_path, script, arm=arm, stable_time_s=0.2)
    assert out.outcome == "delivered", out
    standoff_p = side_grasp_target(OBJECT_P, t_s=0.0, frame_index=0).T_base_standoff[:3, 3]
    assert float(np.linalg.norm(_tcp_at_first_grasp_setpoint(arm) - standoff_p)) <= TaskConfig().reach_pos_tol_m


async def test_the_fingers_close_where_a_drifting_object_is_not_where_it_was_seen(tmp_path: Path) -> None:
    """A cup drifting sideways at 6 cm/s, each result 0.15 s old when it arrives: the close's pose
    is the seen grasp moved on by the target's velocity to the moment of the close (the seen one
    lags 9 mm behind, enough to close one pad on the cup first). Without a velocity: the seen one."""
    v_mps, latency_s = np.array([0.0, 0.06, 0.0]), 0.15
    t0 = time.monotonic()

    def where(t_abs: float) -> np.ndarray:
        return OBJECT_P + v_mps * (t_abs - t0)

    def drifting(with_velocity: bool):
        def script(t: float, i: int) -> HandoverTarget:
            seen = time.monotonic() - latency_s
            tgt = side_grasp_target(where(seen), t_s=seen, frame_index=i)
            return dataclasses.replace(tgt, v_base_mps=v_mps if with_velocity else None)
        return script

    for with_velocity in (True, False):
        out, _, arm, _, _ = await run(tmp_path / str(with_velocity), drifting(with_velocity), target_max_age_s=0.3)
        assert out.outcome == "delivered", out
        close = next(m for m in arm.motions if m.near_hand_ok and not m.tracking)
        off_m = float(np.linalg.norm(close.T_base_tcp[:3, 3] - where(close.stamp_s)))
        if with_velocity:
            assert off_m < 0.002, off_m
        else:
            assert off_m == pytest.approx(0.06 * latency_s, abs=0.003)


@pytest.mark.parametrize("width_m", [0.083, 0.04])
async def test_the_fingers_start_to_close_only_as_far_short_as_they_take_to_reach_the_object(
        tmp_path: Path, width_m: float) -> None:
    """An 83 mm cup in fingers open to 85 mm is touched 0.014 s after they start (0.14 m/s): an arm
    coming in at 0.3 m/s starts the close within 4.3 mm of the grasp, not grasp_pos_tol_m short
    (the pads clamp it short of its axis and push it out); a 40 mm one leaves the whole tolerance."""
    arm = PoseAtMoveArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.3)
    gripper = FakeGripper(closing_speed_mps=0.14)

    def script(t: float, i: int) -> HandoverTarget:
        return dataclasses.replace(still_person(t, i), width_m=width_m)

    out, _, arm, _, _ = await run(tmp_path, script, arm=arm, gripper=gripper, move_timeout_s=10.0)
    assert out.outcome == "delivered", out
    close = next(i for i, m in enumerate(arm.motions) if m.near_hand_ok and not m.tracking)
    tol_m = min(TaskConfig().grasp_pos_tol_m, 0.3 * (0.085 - width_m) / 0.14)
    # Judged on the state reads the state machine decided on, not on where a late tick found the
    # arm (a loaded machine ran the loop late and the TCP 4 mm farther in): the last read before
    # the close is within tol_m, every read before it outside.
    reads = [float(np.linalg.norm(p - OBJECT_P)) for k, p in arm.reads if close - 20 <= k <= close]
    *before, decided = reads
    assert decided <= tol_m + 1e-9, (tol_m, reads[-5:])
    assert min(before) > tol_m, (tol_m, reads[-5:])
    if width_m == 0.083:  # the arm went on within the whole tolerance without closing
        assert min(before) <= TaskConfig().grasp_pos_tol_m, reads[-5:]


def test_the_stable_rule_sees_a_stop_within_its_window_and_never_a_sway_as_still() -> None:
    """At the cameras' 10 Hz: a hand that stops reads still within SPEED_WINDOW_S (the average it
    replaced lagged 0.2-0.3 s, and the standoff's timer counted the lag again), a 2 Hz sway never
    does (a line fitted through it would), and a still hand's noise stays below the rule."""
    from handover.perception_rules import SPEED_WINDOW_S, PathSpeed

    stable_mps = TaskConfig().stable_speed_mps
    rng = np.random.default_rng(0)

    def speeds(pos) -> list[tuple[float, float]]:
        path = PathSpeed()
        return [(0.1 * k, path.update(0.1 * k, pos(0.1 * k))) for k in range(40)]

    stop_s = 2.0
    moving = speeds(lambda t: np.array([0.35 * min(t, stop_s), 0.0, 0.0]) + rng.normal(0, 0.002, 3))
    assert all(v > stable_mps for t, v in moving if 0.1 <= t <= stop_s)
    first_still = min(t for t, v in moving if t > stop_s and v <= stable_mps)
    assert first_still <= stop_s + SPEED_WINDOW_S + 1e-9
    assert all(v <= stable_mps for t, v in moving if t >= first_still)
    sway = speeds(lambda t: np.array([0.0, 0.05 * np.sin(2 * np.pi * 2.0 * t + 0.3), 0.0]))
    assert all(v > stable_mps for t, v in sway[1:])
    first = PathSpeed()
    assert first.update(0.0, np.zeros(3)) == float("inf")  # a first sighting is not still
    assert first.update(0.0, np.ones(3)) == float("inf")  # nor is the same frame again


def test_mermaid_diagram_lists_every_state() -> None:
    text = mermaid_diagram()
    assert text.startswith("stateDiagram-v2")
    for s in STATES:
        assert s in text


def test_the_set_down_phases_are_states_of_the_table_and_the_diagram() -> None:
    from handover.fsm import TRANSITIONS, State, Trigger

    edges = {(src, t["dest"], t["trigger"]) for t in TRANSITIONS
             for src in (t["source"] if isinstance(t["source"], list) else [t["source"]])}
    assert ("delivering", "lowering", "descend") in edges
    assert ("lowering", "unloading", "ease_off") in edges
    assert {("delivering", "releasing", "release"), ("lowering", "releasing", "release"),
            ("unloading", "releasing", "release")} <= edges
    assert ("releasing", "homing", "delivered") in edges
    for s in ("lowering", "unloading", "releasing"):  # a trial can still be aborted or stopped there
        assert (s, "aborted", "abort") in edges and (s, "stopped", "safety_stop") in edges
    text = mermaid_diagram()
    for line in ("delivering --> lowering: descend", "lowering --> unloading: ease_off",
                 "unloading --> releasing: release", "releasing --> homing: delivered"):
        assert line in text
    # The enums are the records' strings.
    assert State.LOWERING == "lowering" and Trigger.EASE_OFF == "ease_off" and f"{State.RELEASING}" == "releasing"


async def test_trial_time_limit_aborts(tmp_path: Path) -> None:
    def sway(t: float, i: int):  # never stable: the standoff waits for ever
        return side_grasp_target(OBJECT_P + np.array([0, 0.05 * np.sin(2 * np.pi * 2 * t), 0]), t_s=time.monotonic(),
                                 frame_index=i)
    out, path, *_ = await run(tmp_path, sway, trial_timeout_s=1.5)
    assert out.outcome == "aborted" and "longer than 2 s" in out.failure


def test_set_down_height_ignores_object_points_inside_the_hand() -> None:
    """The hull fills the unseen space under a cup down to the palm with points that are hand and
    object at once; the foot is the lowest object point clear of the hand."""
    from handover.fsm import lowest_object_z

    xs, ys = np.meshgrid(np.linspace(-0.03, 0.03, 7), np.linspace(-0.03, 0.03, 7))
    cup = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.30)])  # the true foot at 0.30
    under = cup - [0.0, 0.0, 0.03]  # hull points down to the palm, 3 cm lower
    palm = cup - [0.0, 0.0, 0.035]
    assert lowest_object_z(np.vstack([cup, under]), palm) == pytest.approx(0.30)
    assert lowest_object_z(np.vstack([cup, under]), None) == pytest.approx(0.27)
    assert lowest_object_z(under, palm) == pytest.approx(0.27)  # everything near the hand: all count
    assert lowest_object_z(np.zeros((0, 3)), palm) is None


def person_with_a_cup(foot_below_tcp_m: float):
    """A still person whose cup's reconstruction reaches ``foot_below_tcp_m`` below the grasp."""
    import dataclasses

    def script(t: float, i: int) -> HandoverTarget | None:
        tgt = still_person(t, i)
        cup = OBJECT_P + np.array([[0.0, 0.0, 0.04], [0.0, 0.0, -foot_below_tcp_m], [0.0, 0.03, -foot_below_tcp_m]])
        return dataclasses.replace(tgt, object_points_base=cup)
    return script


def _release(events: list[dict]) -> dict:
    (rel,) = [e for e in events if e["kind"] == "release"]
    return rel


async def test_guarded_set_down_opens_when_the_table_pushes_back(tmp_path: Path) -> None:
    """The reconstruction puts the foot 5 cm under the TCP; the real cup touches 1.5 cm higher: the
    descent stops where the table pushes back by place_contact_force_n, slowly, and the fingers open."""
    arm = FakeArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.5)
    arm.table_contact_z_m = 0.065  # table_z_m 0 + the real foot 6.5 cm under the TCP
    out, path, arm, gripper, events = await run(tmp_path, person_with_a_cup(0.05), arm=arm, place_clearance_m=0.02)
    assert out.outcome == "delivered", out
    rel = _release(events)
    assert rel["where"].startswith("on the table")
    # 5 N at 2000 N/m is 2.5 mm into the fake table; one tick of slack at the descent speed.
    assert 0.065 - 0.0025 - 0.003 <= rel["z_m"] <= 0.065
    assert TaskConfig().place_speed_factor in arm.speed_factors and arm.speed_factors[-1] == 1.0
    # Backing out: first straight back along the approach axis (+x here) with no lift.
    release_T = out.release_pose
    last_descent = max(i for i, (T, _) in enumerate(arm.targets) if T[2, 3] < release_T[2, 3])
    after = [T for T, _ in arm.targets[last_descent + 1:]]
    assert after[0][2, 3] == pytest.approx(release_T[2, 3], abs=1e-6)
    assert after[0][0, 3] == pytest.approx(release_T[0, 3] - TaskConfig().backout_slow_m, abs=1e-6)


async def test_guarded_set_down_that_feels_nothing_opens_at_the_bottom_of_the_search(tmp_path: Path) -> None:
    arm = FakeArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.5)
    arm.table_contact_z_m = -1.0  # a force reading, but no table within reach
    out, path, arm, gripper, events = await run(tmp_path, person_with_a_cup(0.05), arm=arm)
    assert out.outcome == "delivered", out
    rel = _release(events)
    cfg = TaskConfig()
    assert "no contact" in rel["where"]
    assert rel["z_m"] == pytest.approx(0.05 - cfg.place_search_m, abs=cfg.reach_pos_tol_m)


async def test_without_a_force_reading_the_fingers_open_above_the_table(tmp_path: Path) -> None:
    out, path, arm, gripper, events = await run(tmp_path, person_with_a_cup(0.05))
    assert out.outcome == "delivered", out
    rel = _release(events)
    assert rel["where"] == "above the table"
    assert rel["z_m"] == pytest.approx(0.05 + TaskConfig().place_clearance_m, abs=TaskConfig().reach_pos_tol_m)


class GuardedFakeArm(FakeArm):
    """A FakeArm whose control loop evaluates the motion's stop condition: it stops where the push
    crosses the limit and reports it, as ``ServoArm`` does."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.stop: StopCondition | None = None
        self.stopped_by: StopReport | None = None

    def move(self, motion: Motion):
        self.stop, self.stopped_by = motion.stop, None
        return super().move(motion)

    def hold(self) -> None:
        self.stop, self.stopped_by = None, None
        super().hold()

    def state(self):
        st = super().state()
        push = self.stop.check(st.tcp_force_base_n) if self.stop is not None else None
        if push is not None:
            with self._lock:
                self.target = self.T.copy()  # stopped within the control cycle
            self.stopped_by = StopReport(self.stop, push, st.t_s)
            self.stop = None
        return dataclasses.replace(st, stopped_by=self.stopped_by)


async def test_the_set_down_opens_only_after_the_control_loop_stopped_the_arm_on_the_table(tmp_path: Path) -> None:
    arm = GuardedFakeArm(pose_from_vector(TaskConfig().home_pose), speed_mps=0.5)
    arm.table_contact_z_m = 0.065
    out, path, arm, gripper, events = await run(tmp_path, person_with_a_cup(0.05), arm=arm, place_clearance_m=0.02)
    assert out.outcome == "delivered", out
    rel = _release(events)
    assert "stopped by the control loop" in rel["where"], rel
    # The fake's loop runs when its state is read, so the stop overshoots by up to a read; the arm
    # then eases off until the push is half the guard's limit (1.25 mm into the fake table) and
    # opens there, the foot just on the table.
    assert "eased off" in rel["where"], rel
    assert 0.065 - 0.00125 - 0.001 <= rel["z_m"] <= 0.065
    # The set-down's phases are states of the machine, in the records' transitions.
    assert path[path.index("delivering"):] == ["delivering", "lowering", "unloading", "releasing", "homing", "done"]
    # The stop conditions ride on the set-down's motions and on nothing after the release
    # (homing must not stop on a brush).
    stops = [m.stop for m in arm.motions]
    first = next(s for s in stops if s is not None)
    assert first.kind is StopKind.FORCE_ABOVE and first.limit_n == TaskConfig().place_contact_force_n
    last = max(i for i, stop in enumerate(stops) if stop is not None)
    assert stops[last].kind is StopKind.FORCE_BELOW  # the last one eased off; the way home has none
    assert arm.motions[last + 1:] and arm.motions[-1].speed_factor == 1.0


def _targets_by_state(log: list[tuple[str, Mat4]]) -> Callable[[HandoverTask, FakeArm], None]:
    """A ``during`` hook that has the arm note the task's state with every motion it takes from then
    on. (Polling the state, as this test once did, raced: the state changes before its entry
    callback commands the motion, and a poll in between counted the last standoff pose as homing's.)"""
    wrapped: list[bool] = []

    def during(task: HandoverTask, arm: FakeArm) -> None:
        if wrapped:
            return
        move = arm.move

        def noted(motion: Motion) -> Mat4:
            accepted = move(motion)
            log.append((task.state, arm.targets[-1][0]))
            return accepted

        arm.move = noted  # type: ignore[method-assign]
        wrapped.append(True)
    return during


async def test_an_abort_at_the_standoff_goes_straight_home(tmp_path: Path) -> None:
    # The fingers never reached the object: no backout. Backing out a whole standoff more from the
    # standoff carried the wrist of an arm that reaches away from its base onto the base axis,
    # where the simulated UR5 found no joint solution and homing timed out (cracker box, bench).
    def swaying(t: float, i: int):
        sway = 0.05 * np.sin(2 * np.pi * 2.0 * t)
        return side_grasp_target(OBJECT_P + np.array([0, sway, 0]), t_s=time.monotonic(), frame_index=i)
    moves: list[tuple[str, Mat4]] = []
    out, path, arm, _, _ = await run(tmp_path, swaying, during=_targets_by_state(moves),
                                     stable_time_s=10.0, approach_timeout_s=3.0)
    assert path[-3:] == ["aborted", "homing", "done"] and "standoff" in path
    home = pose_from_vector(TaskConfig().home_pose)
    homing_targets = [T for state, T in moves if state == "homing"]
    assert homing_targets and [state for state, _ in moves[-len(homing_targets):]] == ["homing"] * len(homing_targets)
    assert {tuple(np.round(T[:3, 3], 4)) for T in homing_targets} == {tuple(np.round(home[:3, 3], 4))}  # home, nothing before


async def test_after_a_drop_in_the_retract_the_backout_ends_at_the_standoff_distance(tmp_path: Path) -> None:
    g = FakeGripper()

    def during(task: HandoverTask, arm: FakeArm) -> None:
        if task.state == "retracting":
            g._width = 0.0  # the object slipped out: the fingers closed fully
        if task.state == "homing" and "homing" not in marks:
            marks["homing"] = len(arm.targets)
    marks: dict[str, int] = {}
    out, path, arm, *_ = await run(tmp_path, still_person, gripper=g, during=during)
    assert out.outcome == "dropped"
    grasp_T = next(T for T, near in arm.targets if near)  # the grasp setpoints are the near-hand ones
    axis = grasp_T[:3, 2]
    after = [T for T, _ in arm.targets[marks["homing"]:]]
    backed = [float(np.dot(grasp_T[:3, 3] - T[:3, 3], axis)) for T in after[:-1]]  # the waypoints
    # Backing out a whole standoff more from the retract (where the drop was seen) went to twice it.
    assert all(b <= TaskConfig().standoff_m + 1e-6 for b in backed)
    assert np.allclose(after[-1][:3, 3], pose_from_vector(TaskConfig().home_pose)[:3, 3])
