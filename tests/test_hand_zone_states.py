"""The hand zone in every state: a person who follows the arm slows it whatever the state machine does.

The real runtime (camera threads, stereo sync, perception worker, state machine, control thread
on the kinematic UR5) runs the scripted cell; after the fingers close, the person's hand follows
the retreating arm a few centimetres behind the TCP. The hand points must reach the control
thread from the perception worker in every state, so the TCP never goes faster than the hand
zone's speed while the hand is that close: retracting, delivering, and homing after a delivery
or after an abort with the hand at the fingers.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from handover.app import Runtime
from handover.cell import build_cell
from handover.config import load_config
from core.errors import ExitCode
from handover.records import RunRecords
from core.types import HandoverTarget, Mat4, StereoFrame
from perception.pipeline import Perceiver
from sim.scripted import ScriptedPerceiver

# The hand trails the TCP by this much (m), inside the zone (safety.hand_slow_zone_m, 0.12 m).
FOLLOW_M = 0.07
HAND_BLOB_M = 0.015
SPEED_TOL = 1.08  # the envelope's per-axis floor lets the norm exceed a cap by 1.5 %; plus sampling


class FollowingPerson(Perceiver):
    """The scripted person until the gripper holds the object (or has tried to), then a hand that
    follows the arm: FOLLOW_M behind the TCP, opposite to the way the arm last moved."""

    def __init__(self, inner: ScriptedPerceiver, follow_after: str) -> None:
        self.inner = inner
        self.follow_after = follow_after  # "grasped" or "grasp_tried"
        self.following = False
        self._prev: np.ndarray | None = None
        self._back = np.array([1.0, 0.0, 0.0])  # towards the person
        self._rng = np.random.default_rng(0)
        self._blob = self._rng.normal(size=(30, 3)) * HAND_BLOB_M / 3

    def reset(self) -> None:
        self.inner.reset()

    def process(self, frame: StereoFrame, T_base_tcp: Mat4) -> HandoverTarget:
        tgt = self.inner.process(frame, T_base_tcp)
        person = self.inner.person
        if not self.following:
            started = person.attached if self.follow_after == "grasped" else person._closed_on is not None
            if not started:
                return tgt
            self.following = True
        p = T_base_tcp[:3, 3].copy()
        if self._prev is not None and np.linalg.norm(p - self._prev) > 1e-3:
            self._back = (self._prev - p) / np.linalg.norm(p - self._prev)
        self._prev = p
        hand = p + self._back * FOLLOW_M + self._blob
        # Nothing to grasp any more (the object is held, or the person keeps it), only a hand.
        return HandoverTarget(t_s=frame.t_s, frame_index=frame.index, valid=False, reason="hand only",
                              hand_points_base=hand)


class NeverHolds:
    """A gripper stand-in that closes on nothing: every grasp misses, the trial aborts."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def grasp(self):
        from control.interface import GripResult

        self.inner.grasp()
        return GripResult(object_detected=False, width_m=0.0)


def _run(tmp_path: Path, follow_after: str) -> tuple[ExitCode, list[tuple[str, float, float, float, float]], dict]:
    """The trial, and (state, measured TCP speed, distance from the TCP of the last perception
    result, commanded speed, speed factor) about every 4 ms while the hand follows."""
    cfg = load_config(None, ["cameras.type=scripted", "perception.type=scripted", "robot.type=sim", "gripper.type=sim",
                             "scripted.delay_s=0.1", "task.max_grasp_retries=0"])
    cell = build_cell(cfg, clock=time.monotonic)
    inner = cell.perceiver
    assert isinstance(inner, ScriptedPerceiver)
    person = FollowingPerson(inner, follow_after)
    cell.perceiver = person
    if follow_after == "grasp_tried":
        cell.gripper = NeverHolds(cell.gripper)  # type: ignore[assignment]
    records = RunRecords(tmp_path, cfg, command="test")
    rt = Runtime(cfg, cell, records)
    samples: list[tuple[str, float, float, float, float]] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            task = rt._task
            if task is not None and person.following and person._prev is not None:
                st = cell.arm.state()
                # The commanded speed and the hand zone's factor too: they say whether an overspeed
                # came from the cap or from the (kinematic) arm catching up with its command.
                samples.append((task.state, st.tcp_speed_mps,
                                float(np.linalg.norm(st.T_base_tcp[:3, 3] - person._prev)),
                                float(np.linalg.norm(cell.arm._traj.v_cmd[:3])), st.speed_factor))
            time.sleep(0.004)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    try:
        code = asyncio.run(rt.run())
    finally:
        stop.set()
        th.join(1.0)
        records.close()
    return code, samples, cell.arm.stats()


@pytest.mark.parametrize("follow_after, states", [
    ("grasped", ("retracting", "delivering", "homing")),
    ("grasp_tried", ("homing",)),
])
def test_a_person_who_follows_the_retreating_arm_slows_it_in_every_state(tmp_path: Path, follow_after: str,
                                                                          states: tuple[str, ...]) -> None:
    cfg = load_config(None, [])
    zone_mps = cfg.safety.hand_slow_speed_mps
    assert zone_mps < 0.5 * cfg.safety.max_tcp_speed_mps  # else the test could not tell
    code, samples, _ = _run(tmp_path, follow_after)
    seen = {r[0] for r in samples}
    for state in states:
        assert state in seen, f"the trial never reached {state} with the hand following (states: {sorted(seen)})"
        rows = [r for r in samples if r[0] == state]
        speeds = [r[1] for r in rows]
        # The arm did move in that state (it is not merely stopped) ...
        assert max(speeds) > 0.02, f"{state}: the arm never moved"
        # ... and never faster than the hand zone's speed with the hand FOLLOW_M behind it.
        _, v, d, v_cmd, factor = max(rows, key=lambda r: r[1])
        assert max(speeds) <= zone_mps * SPEED_TOL, (
            f"{state}: TCP at {v:.3f} m/s with a hand {FOLLOW_M * 100:.0f} cm away "
            f"(the zone's speed is {zone_mps} m/s; commanded {v_cmd:.3f} m/s, speed factor {factor:.3f}, "
            f"{d * 100:.1f} cm on from the TCP of the last perception result)")
    if follow_after == "grasped":
        assert code == ExitCode.OK
    else:
        assert code == ExitCode.TASK_FAILED
