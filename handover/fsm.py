"""The handover state machine (``transitions.AsyncMachine``, queued), one trial at a time.

How it avoids the library's traps: callbacks of one stage run concurrently and a new transition
cancels callbacks still running, so no callback here waits on anything. State-entry callbacks only
issue non-blocking commands (a setpoint, a gripper move started on the gripper's own thread). The
decisions are made by ``step()``, called by the trial loop at ``task.tick_hz``: it reads the newest
perception result and arm state, and fires at most one trigger per tick. Long operations (a gripper
move) are futures that ``step()`` polls, so nothing is ever cancelled half-way by a transition.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from transitions.extensions.asyncio import AsyncMachine

from core.errors import HardwareError
from control.interface import MIN_HELD_WIDTH_M, Arm, ArmState, GripResult, Gripper, SafetyStatus
from handover.config import TaskConfig
from core.geometry import pose_distance, pose_from_vector, translate_along_z
from core.latest import Latest
from handover.records import RunRecords
from core.types import HandoverTarget, Mat4

log = logging.getLogger(__name__)

STATES = [
    "idle",
    "waiting_for_object",
    "approaching",
    "standoff",
    "grasping",
    "retracting",
    "delivering",
    "homing",
    "done",
    "aborted",
    "stopped",
]
# States from which a trial can still be aborted.
# The states that follow the hand with _tracked_target, and so watch for a withdrawn object.
TRACKING_STATES = ("approaching", "standoff", "grasping")
ACTIVE_STATES = ["waiting_for_object", "approaching", "standoff", "grasping", "retracting", "delivering"]

TRANSITIONS: list[dict[str, Any]] = [
    {"trigger": "begin", "source": "idle", "dest": "waiting_for_object"},
    {"trigger": "object_seen", "source": "waiting_for_object", "dest": "approaching"},
    {"trigger": "reached_standoff", "source": "approaching", "dest": "standoff"},
    {"trigger": "stable", "source": "standoff", "dest": "grasping"},
    {"trigger": "grasp_missed", "source": "grasping", "dest": "standoff"},
    {"trigger": "grasped", "source": "grasping", "dest": "retracting"},
    {"trigger": "retracted", "source": "retracting", "dest": "delivering"},
    {"trigger": "delivered", "source": "delivering", "dest": "homing"},
    {"trigger": "homed", "source": "homing", "dest": "done"},
    {"trigger": "abort", "source": ACTIVE_STATES, "dest": "aborted"},
    {"trigger": "go_home", "source": "aborted", "dest": "homing"},
    {"trigger": "safety_stop", "source": [s for s in STATES if s not in ("done", "stopped")], "dest": "stopped"},
]

# A backout shorter than this (m) is not worth a waypoint.
MIN_BACKOUT_M = 0.005
# Object points this close to a hand point are ambiguous for the set-down height (one voxel).
HAND_OVERLAP_M = 0.011
# Smoothing of the target speed estimate used for the "stable" rule (0 = no smoothing).
SPEED_SMOOTHING = 0.6
# Within this (m, horizontally) of the set-down spot, the table pushing back ends the carry.
PLACE_OVER_SPOT_M = 0.02
# Within this (m, horizontally) of it the control loop's force guard is armed for the carry's end.
PLACE_GUARD_RADIUS_M = 0.05
# After the control loop's force guard stopped the arm, the fingers open once it is this slow (m/s).
GUARD_STILL_MPS = 0.005
GUARD_SETTLE_S = 0.5
# Stopped with the table pushing back by more than this fraction of task.place_contact_force_n,
# the arm eases off upwards, at this fraction of the set-down speed and at most this far (m),
# until the push falls to it; then the fingers open.
UNLOAD_FRACTION = 0.5
UNLOAD_SPEED_FRACTION = 0.25
UNLOAD_MAX_M = 0.01
# The arm's state goes into the events at this period (the timeline plot of the records).
ARM_SAMPLE_PERIOD_S = 0.1


def lowest_object_z(object_points_base: Any, hand_points_base: Any, gap_m: float = HAND_OVERLAP_M) -> float | None:
    """The height (base z, m) of the object's lowest point, for the set-down; None without points.

    Object points within ``gap_m`` of a hand point do not count: no camera sees under an object
    held on the palm, so the reconstruction fills the space down to the palm with voxels that are
    both hand and object, and the foot would come out 2-3 cm low (measured in the sim), which
    turns the set-down into a drop. When every object point is near the hand, all of them count.
    """
    if object_points_base is None or len(object_points_base) == 0:
        return None
    obj = np.asarray(object_points_base, dtype=np.float64).reshape(-1, 3)
    if hand_points_base is not None and len(hand_points_base):
        hand = np.asarray(hand_points_base, dtype=np.float64).reshape(-1, 3)
        d2 = np.min(((obj[:, None, :] - hand[None, :, :]) ** 2).sum(axis=2), axis=1)
        clear = obj[d2 > gap_m * gap_m]
        if len(clear):
            obj = clear
    return float(np.min(obj[:, 2]))


def mermaid_diagram() -> str:
    """The machine as a Mermaid state diagram (``handover fsm --diagram``)."""
    lines = ["stateDiagram-v2", "    [*] --> idle"]
    for t in TRANSITIONS:
        sources = t["source"] if isinstance(t["source"], list) else [t["source"]]
        for src in sources:
            lines.append(f"    {src} --> {t['dest']}: {t['trigger']}")
    lines += ["    done --> [*]", "    stopped --> [*]"]
    return "\n".join(lines)


@dataclass
class TrialOutcome:
    """What one trial ended as, for the run records."""

    outcome: str = "failed"  # delivered | dropped | aborted | failed
    failure: str = ""
    t_s: float | None = None
    grasped: bool = False
    delivered: bool = False
    grasp_attempts: int = 0
    phases_s: dict[str, float] = field(default_factory=dict)
    release_pose: Mat4 | None = None
    final_state: str = ""


class HandoverTask:
    """The model of the machine: one handover trial, driven by ``step()``.

    ``clock`` gives seconds on the same clock as the perception timestamps. The gripper is only
    ever called on ``gripper_executor`` (one thread), so its blocking calls never touch the loop.
    ``perception_problem`` says why no perception result comes, when the runtime knows (e.g.
    "cameras out of sync by 45 ms ..."); the aborts for missing or stale results then name it.
    The hand zone's hand points reach the arm from the perception worker in every state, not
    from here.
    """

    def __init__(
        self,
        *,
        cfg: TaskConfig,
        arm: Arm,
        gripper: Gripper,
        targets: Latest[HandoverTarget],
        records: RunRecords,
        clock: Callable[[], float],
        gripper_executor: concurrent.futures.Executor,
        perception_problem: Callable[[], str | None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.arm = arm
        self.gripper = gripper
        self.targets = targets
        self.records = records
        self.clock = clock
        self._executor = gripper_executor
        self._perception_problem = perception_problem
        self.machine = AsyncMachine(
            model=self,
            states=STATES,
            transitions=TRANSITIONS,
            initial="idle",
            queued=True,
            auto_transitions=False,
            send_event=True,
            after_state_change="_after_state_change",
        )
        self.home_T = pose_from_vector(cfg.home_pose)
        self.delivery_T = pose_from_vector(cfg.delivery_pose)
        self._reset()

    # ----------------------------------------------------------------------------- bookkeeping
    def _reset(self) -> None:
        now = self.clock()
        self.outcome = TrialOutcome()
        self._trial_start_s = now
        self._state_since_s = now
        self._last_valid_s = now  # the 10 s rule counts from the trial start
        self._last_seq = -1
        self._hold_since_s: float | None = None
        self._stable_since_s: float | None = None
        self._speed_mps: float = float("inf")
        self._last_grasp_pos: tuple[float, Any] | None = None
        self._min_object_range_m = float("inf")
        self._max_object_z_m = -float("inf")
        self._object_gone = ""  # why the object counts as withdrawn or dropped, once it does
        self._grip_future: asyncio.Future[GripResult] | None = None
        self._grip_kind = ""
        self._approach_start_s: float | None = None
        self._grasp_T: Mat4 | None = None
        self._move_T: Mat4 | None = None
        self._abort_reason = ""
        self._abort_outcome = "aborted"
        self._last_target: HandoverTarget | None = None
        self._object_below_tcp_m: float | None = None
        self._last_arm_sample_s = -float("inf")
        # Where the fingers last were at the object (a grasp started, a release); None: never.
        self._fingers_at_T: Mat4 | None = None
        self._home_waypoints: list[Mat4] = []
        # The set-down: "above" (moving to the pose above the table), "lowering" (the guarded
        # descent), "releasing" (the fingers open); the force reading the descent started from.
        self._place_phase = "above"
        self._place_tare_n = 0.0
        self._place_above_z_m = float("nan")
        self._arm_guard = False  # the control loop watches the set-down force (Arm.set_force_guard)
        self._guard_seen_s: float | None = None  # when the state machine first saw it tripped
        self._guard_where = ""
        self._tracking_retries = 0  # per state, see _after_tracking_error

    async def _after_state_change(self, event: Any) -> None:
        now = self.clock()
        src = event.transition.source
        self.outcome.phases_s[src] = self.outcome.phases_s.get(src, 0.0) + (now - self._state_since_s)
        self._state_since_s = now
        self._tracking_retries = 0
        reason = event.kwargs.get("reason", "")
        self.records.event("transition", src=src, dst=self.state, trigger=event.event.name, reason=reason)
        log.info("%s -> %s (%s)%s", src, self.state, event.event.name, f": {reason}" if reason else "")

    def _time_in_state(self, now: float) -> float:
        return now - self._state_since_s

    # ----------------------------------------------------------------------------- state entry
    def on_enter_approaching(self, event: Any) -> None:
        self._approach_start_s = self.clock()

    def on_enter_standoff(self, event: Any) -> None:
        if event.transition.source != "approaching":
            self._stable_since_s = None  # a missed grasp: the target must prove still again
        # From the approach the stability timer carries over: a person who has held still while
        # the arm came is not made to hold still for stable_time_s more at the standoff.

    def on_enter_retracting(self, event: Any) -> None:
        # Back to the standoff distance along the approach axis (the paper), then a little up.
        T = translate_along_z(self._grasp_T if self._grasp_T is not None else self.arm.state().T_base_tcp,
                              -self.cfg.standoff_m)
        T[2, 3] += self.cfg.retract_lift_m
        self._command_move(T)

    def on_enter_delivering(self, event: Any) -> None:
        T = self.delivery_T.copy()
        if self.cfg.keep_grasp_orientation:
            T[:3, :3] = self.arm.state().T_base_tcp[:3, :3]
        if self._object_below_tcp_m is not None:
            # Set the object down instead of dropping it: its lowest point just above the table.
            T[2, 3] = self.cfg.table_z_m + self._object_below_tcp_m + self.cfg.place_clearance_m
        self._place_phase = "above"
        force = self.arm.state().tcp_force_base_n
        self._place_tare_n = float(force[2]) if force is not None else 0.0
        # The carry runs at the free-space speed: away from the person, and the hand zone's
        # braking curve still slows it near any hand it sees.
        self._command_move(T, free_space=True)

    def on_enter_homing(self, event: Any) -> None:
        self.arm.set_speed_factor(1.0)  # the set-down's slow descent ends here on every path
        self._disarm_guard()
        # The hand points stay: the perception worker keeps them fresh while the hand is seen, and
        # after an abort the hand may still be at the fingers.
        self._home_waypoints = [self.home_T]
        T_now = self.arm.state().T_base_tcp
        backed_m = self._backed_out_m(T_now)
        if backed_m is not None and backed_m < self.cfg.standoff_m - MIN_BACKOUT_M:
            # The fingers are around an object (just released on the table, or in the person's
            # hand after an abort): back out along the approach axis first, then go home. A straight
            # line home swept the open fingers sideways through the object and tipped it over.
            # No lift while backing out: the 2F-85 opens only a few mm wider than a large cup, and
            # lifting with the pads still beside the rim dragged it over (seen in the sim, 1 in 4
            # red-cup set-downs). Only never below where the fingers are, for an approach from below.
            # The first backout_slow_m (the pads' length) goes at the set-down's slow speed: a pad
            # that touches the rim on the way out nudges the object instead of knocking it over.
            # Only as far as the standoff from where the fingers were: backing out a whole standoff
            # more from the standoff itself (an abort there) carried the wrist of an arm reaching
            # away from its base onto the base axis, where no joint solution exists.
            for back_m in (self.cfg.backout_slow_m, self.cfg.standoff_m):
                if back_m - backed_m < MIN_BACKOUT_M:
                    continue
                T = translate_along_z(T_now, -(back_m - backed_m))
                T[2, 3] = max(float(T[2, 3]), float(T_now[2, 3]))
                self._home_waypoints.insert(-1, T)
            if backed_m < self.cfg.backout_slow_m:
                self.arm.set_speed_factor(self.cfg.place_speed_factor)
        self._command_next_home_waypoint()

    def _command_next_home_waypoint(self) -> None:
        """Send the next pose on the way home; the last leg (home itself) runs in free space."""
        T = self._home_waypoints.pop(0)
        self._command_move(T, free_space=not self._home_waypoints)

    def _backed_out_m(self, T_now: Mat4) -> float | None:
        """How far (m) the TCP has backed out along the approach axis from where the fingers were
        last at the object; None when they never were this trial."""
        if self._fingers_at_T is None:
            return None
        axis = self._fingers_at_T[:3, 2]
        return max(0.0, float(np.dot(self._fingers_at_T[:3, 3] - T_now[:3, 3], axis)))

    def on_enter_aborted(self, event: Any) -> None:
        self._abort_reason = event.kwargs.get("reason", "aborted")
        self._abort_outcome = event.kwargs.get("outcome", "aborted")
        self.arm.hold()
        if not self.outcome.grasped:
            # Nothing is held: open, so the fingers never clamp a hand on the way out.
            self._start_grip("open")

    def on_enter_stopped(self, event: Any) -> None:
        # A protective or emergency stop: never move by itself; the operator must clear it.
        self.arm.hold()

    def _command_move(self, T: Mat4, *, free_space: bool = False) -> None:
        self._move_T = self.arm.set_target(T, stamp_s=self.clock(), tracking=False, free_space=free_space)

    # ----------------------------------------------------------------------------- gripper
    def _start_grip(self, kind: str) -> None:
        fn = self.gripper.grasp if kind == "grasp" else self.gripper.open
        loop = asyncio.get_running_loop()
        self._grip_future = loop.run_in_executor(self._executor, fn)
        self._grip_kind = kind
        self.records.event("gripper", command=kind)

    def _grip_done(self) -> GripResult | None:
        """The finished gripper move, or None while it runs. Re-raises a gripper fault."""
        fut = self._grip_future
        if fut is None or not fut.done():
            return None
        self._grip_future = None
        result = fut.result()  # HardwareError propagates to the run loop (exit 3)
        self.records.event("gripper_result", command=self._grip_kind, object=result.object_detected,
                           width_m=result.width_m)
        return result

    @property
    def gripper_busy(self) -> bool:
        return self._grip_future is not None and not self._grip_future.done()

    # ----------------------------------------------------------------------------- perception
    def _read_target(self, now: float) -> tuple[HandoverTarget | None, bool]:
        """(newest target if fresh else None, whether a fresh result exists at all)."""
        item = self.targets.get()
        if item is None:
            return None, False
        tgt = item.value
        if item.seq != self._last_seq:
            self._last_seq = item.seq
            self.records.event("perception", frame=tgt.frame_index, valid=tgt.valid, reason=tgt.reason,
                               age_s=now - item.t_s, quality=tgt.quality, object_m=tgt.object_centroid_base,
                               grasp_m=None if tgt.T_base_grasp is None else tgt.T_base_grasp[:3, 3])
            if tgt.valid:
                self._last_valid_s = item.t_s
            if tgt.T_base_grasp is not None:
                self._update_speed(tgt)
            if self.state in TRACKING_STATES:
                self._note_object(tgt)
        if now - item.t_s > self.cfg.target_max_age_s:
            return None, False
        # A fresh grasp is acted on even when this frame failed the pair/triangulation check (it
        # is the kept grasp on the latest wrist pose); the check drives the 10 s rule and the start.
        return (tgt if tgt.T_base_grasp is not None and tgt.T_base_standoff is not None else None), True

    def _update_speed(self, tgt: HandoverTarget) -> None:
        if tgt.T_base_grasp is None:
            return
        p = tgt.T_base_grasp[:3, 3].copy()
        if tgt.v_base_mps is not None:
            speed = float(np.linalg.norm(tgt.v_base_mps))
        elif self._last_grasp_pos is not None and tgt.t_s > self._last_grasp_pos[0]:
            t0, p0 = self._last_grasp_pos
            speed = float(np.linalg.norm(p - p0) / (tgt.t_s - t0))
        else:
            speed = float("inf")
        self._last_grasp_pos = (tgt.t_s, p)
        if np.isfinite(self._speed_mps) and np.isfinite(speed):
            self._speed_mps = SPEED_SMOOTHING * self._speed_mps + (1 - SPEED_SMOOTHING) * speed
        else:
            self._speed_mps = speed

    async def _tracked_target(self, now: float) -> HandoverTarget | None:
        """The target to act on in a tracking state, or None after holding/aborting as the rules say."""
        tgt, fresh = self._read_target(now)
        if now - self._last_valid_s > self.cfg.no_object_timeout_s:
            await self.abort(reason=self._no_pair_reason())
            return None
        if self._object_gone:
            await self.abort(reason=self._object_gone)
            return None
        if tgt is None:
            problem = self._problem()
            if self._hold_since_s is None:
                self._hold_since_s = now
                self.arm.hold()
                why = "no valid hand-object pair" if fresh else "perception result stale"
                self.records.event("hold", state=self.state, reason=f"{problem}: {why}" if problem else why)
            elif not fresh and now - self._hold_since_s > self.cfg.stale_timeout_s:
                why = f"perception stale for {now - self._hold_since_s:.1f} s"
                await self.abort(reason=f"{problem}: {why}" if problem else why)
            return None
        self._hold_since_s = None
        self._last_target = tgt
        return tgt

    def _note_object(self, tgt: HandoverTarget) -> None:
        """Watch the object for a withdrawal or a fall, on every new result of a tracking state.

        Only triangulated centroids that passed the check count (a kept grasp re-anchored on the
        wrist says nothing new about where the object is), but they count whether or not a grasp
        came of them: an object pulled back out of the workspace box leaves no grasp, and a
        loaded machine may deliver no result from the short stretch in between.
        """
        if not tgt.centroid_checked or tgt.object_centroid_base is None or self._object_gone:
            return
        p = np.asarray(tgt.object_centroid_base)
        rng = float(np.linalg.norm(p[:2]))
        self._min_object_range_m = min(self._min_object_range_m, rng)
        self._max_object_z_m = max(self._max_object_z_m, float(p[2]))
        fell_m = self._max_object_z_m - float(p[2])
        if fell_m > self.cfg.withdraw_m:
            self._object_gone = f"object fell {fell_m:.2f} m from the hand"
        elif rng > self._min_object_range_m + self.cfg.withdraw_m:
            self._object_gone = f"object withdrawn by {rng - self._min_object_range_m:.2f} m"

    def _problem(self) -> str | None:
        return self._perception_problem() if self._perception_problem is not None else None

    def _no_pair_reason(self) -> str:
        """The 10 s rule's reason: the cameras' own failure when the runtime knows of one."""
        problem = self._problem()
        if problem:
            return problem
        return (f"no hand-object pair in every view with a valid triangulation for "
                f"{self.cfg.no_object_timeout_s:.0f} s")

    def _after_tracking_error(self) -> None:
        """The control thread dropped the setpoint because the arm fell behind it (a joint at its
        speed limit near the edge of the reach, seen in the sim on the carry to the table): give
        a free-space move one fresh start from where the arm stopped, once per state; after that
        the arm stays held and the move's time-out ends the trial."""
        if self.state not in ("retracting", "delivering", "homing") or self._move_T is None:
            return
        if self._tracking_retries >= 1:
            return
        self._tracking_retries += 1
        log.warning("%s: the arm fell behind its trajectory; restarting the move from where it stopped", self.state)
        self._command_move(self._move_T)

    def _near(self, T_a: Mat4, T_b: Mat4, pos_tol_m: float, rot_tol_rad: float) -> bool:
        d, a = pose_distance(T_a, T_b)
        return d <= pos_tol_m and a <= rot_tol_rad

    # ----------------------------------------------------------------------------- the tick
    async def step(self) -> None:
        """One decision tick. Raises ``HardwareError`` when the control thread has faulted."""
        now = self.clock()
        arm = self.arm.state()
        for ev in self.arm.drain_events():
            self.records.event("safety", safety=ev.kind, detail=ev.detail, data=ev.data, event_t_s=ev.t_s)
            if ev.kind == "tracking_error":
                self._after_tracking_error()
        if now - self._last_arm_sample_s >= ARM_SAMPLE_PERIOD_S:
            self._last_arm_sample_s = now
            self.records.event("arm", state=self.state, speed_mps=arm.tcp_speed_mps, p_m=arm.T_base_tcp[:3, 3],
                               factor=arm.speed_factor)
        if arm.safety is SafetyStatus.FAULT:
            raise HardwareError(arm.fault or "the robot connection was lost")
        if arm.safety is not SafetyStatus.NORMAL and self.state not in ("stopped", "done"):
            await self.safety_stop(reason=f"robot reports {arm.safety.value}")
            return
        if self.state in ACTIVE_STATES and now - self._trial_start_s > self.cfg.trial_timeout_s:
            await self.abort(reason=f"the trial took longer than {self.cfg.trial_timeout_s:.0f} s",
                             outcome="dropped" if self.outcome.grasped else "aborted")
            return
        handler = getattr(self, f"_step_{self.state}", None)
        if handler is not None:
            await handler(now, arm)

    async def _step_waiting_for_object(self, now: float, arm: ArmState) -> None:
        tgt, _ = self._read_target(now)
        if tgt is not None and tgt.valid:
            await self.object_seen(reason=f"hand-object pair in frame {tgt.frame_index}")
        elif now - self._last_valid_s > self.cfg.no_object_timeout_s:
            await self.abort(reason=self._no_pair_reason())

    async def _step_approaching(self, now: float, arm: ArmState) -> None:
        if self._time_in_state(now) > self.cfg.approach_timeout_s:
            await self.abort(reason=f"approach took longer than {self.cfg.approach_timeout_s:.0f} s")
            return
        tgt = await self._tracked_target(now)
        if tgt is None or tgt.T_base_standoff is None:
            return
        sent = self.arm.set_target(tgt.T_base_standoff, stamp_s=tgt.t_s, v_base_mps=tgt.v_base_mps, tracking=True)
        if self._speed_mps > self.cfg.stable_speed_mps:
            self._stable_since_s = None
        elif self._stable_since_s is None:
            self._stable_since_s = now
        if self._near(arm.T_base_tcp, sent, self.cfg.reach_pos_tol_m, self.cfg.reach_rot_tol_rad) and \
                self._near(sent, tgt.T_base_standoff, 1e-3, 1e-2):
            await self.reached_standoff(reason="at the standoff pose")

    async def _step_standoff(self, now: float, arm: ArmState) -> None:
        if self._time_in_state(now) > self.cfg.approach_timeout_s:
            await self.abort(reason=f"target not stable within {self.cfg.approach_timeout_s:.0f} s")
            return
        self._grip_done()  # a re-try's opening move may still be finishing
        tgt = await self._tracked_target(now)
        if tgt is None or tgt.T_base_standoff is None:
            self._stable_since_s = None
            return
        self.arm.set_target(tgt.T_base_standoff, stamp_s=tgt.t_s, v_base_mps=tgt.v_base_mps, tracking=True)
        aligned = self._near(arm.T_base_tcp, tgt.T_base_standoff, 2 * self.cfg.reach_pos_tol_m,
                             2 * self.cfg.reach_rot_tol_rad)
        if not aligned or self._speed_mps > self.cfg.stable_speed_mps or self.gripper_busy:
            self._stable_since_s = None
            return
        if self._stable_since_s is None:
            self._stable_since_s = now
        if now - self._stable_since_s >= self.cfg.stable_time_s:
            await self.stable(reason=f"target speed {self._speed_mps:.3f} m/s for {self.cfg.stable_time_s:.1f} s")

    async def _step_grasping(self, now: float, arm: ArmState) -> None:
        result = self._grip_done()
        if result is not None and self._grip_kind == "grasp":
            # A gripper that says "object" with its fingers closed all the way holds nothing.
            if result.object_detected and result.width_m >= MIN_HELD_WIDTH_M:
                self._grasp_T = arm.T_base_tcp.copy()
                tgt = self._last_target
                low_z = lowest_object_z(tgt.object_points_base, tgt.hand_points_base) if tgt is not None else None
                if low_z is not None:
                    self._object_below_tcp_m = max(0.0, float(arm.T_base_tcp[2, 3] - low_z))
                self.outcome.grasped = True
                await self.grasped(reason=f"object held, width {result.width_m * 1000:.0f} mm")
                return
            if self.outcome.grasp_attempts > self.cfg.max_grasp_retries:
                await self.abort(reason=f"gripper closed on nothing {self.outcome.grasp_attempts} times")
                return
            self._start_grip("open")
            await self.grasp_missed(reason=f"gripper closed on nothing (attempt {self.outcome.grasp_attempts})")
            return
        if self._time_in_state(now) > self.cfg.grasp_timeout_s and not self.gripper_busy:
            await self.abort(reason=f"grasp not reached within {self.cfg.grasp_timeout_s:.0f} s")
            return
        if self.gripper_busy and self._grip_kind == "grasp":
            # The fingers are closing: the arm stays where it was when they started. Tracking the
            # wrist now would carry the object after the person's hand once they let go (seen in
            # the sim: the arm followed the withdrawing hand and pulled the object out of the
            # fingers); the person has stopped moving by then and the fingers centre the object.
            return
        tgt = await self._tracked_target(now)
        if tgt is None or tgt.T_base_grasp is None:
            return
        # Closed loop: the grasp follows the hand with every perception result until the fingers close.
        self.arm.set_target(tgt.T_base_grasp, stamp_s=tgt.t_s, v_base_mps=tgt.v_base_mps, tracking=True,
                            near_hand_ok=True)
        if not self.gripper_busy and self._near(arm.T_base_tcp, tgt.T_base_grasp, self.cfg.grasp_pos_tol_m,
                                                 self.cfg.grasp_rot_tol_rad):
            self.outcome.grasp_attempts += 1
            # The last grasp pose, not tracked: the arm finishes the last few mm and stays there.
            self._fingers_at_T = self.arm.set_target(tgt.T_base_grasp, stamp_s=tgt.t_s, tracking=False,
                                                     near_hand_ok=True)
            self._start_grip("grasp")

    async def _arrived(self, now: float, arm: ArmState, *, settle: bool = True, pos_tol_m: float | None = None) -> bool:
        if self._move_T is None:
            return False
        if self._time_in_state(now) > self.cfg.move_timeout_s:
            if self.state == "homing":
                raise HardwareError(f"the arm did not reach the home pose within {self.cfg.move_timeout_s:.0f} s; "
                                    "check the robot and the home pose in task.home_pose")
            # Not "dropped": the arm did not get there, whatever it holds (it goes home with it).
            await self.abort(reason=f"{self.state} took longer than {self.cfg.move_timeout_s:.0f} s")
            return False
        tol_m = self.cfg.reach_pos_tol_m if pos_tol_m is None else max(pos_tol_m, self.cfg.reach_pos_tol_m)
        return (arm.settled or not settle) and self._near(arm.T_base_tcp, self._move_T, tol_m, self.cfg.reach_rot_tol_rad)

    async def _step_retracting(self, now: float, arm: ArmState) -> None:
        # The retract is a waypoint: within retract_blend_m of its end the carry takes over, and
        # the arm turns toward the table without braking to the standoff first.
        if not await self._arrived(now, arm, settle=False, pos_tol_m=self.cfg.retract_blend_m):
            return
        width = await asyncio.get_running_loop().run_in_executor(self._executor, self.gripper.width_m)
        if width < MIN_HELD_WIDTH_M:
            self.outcome.grasped = False
            await self.abort(reason="object dropped during the retract", outcome="dropped")
            return
        await self.retracted(reason="retracted with the object")

    async def _step_delivering(self, now: float, arm: ArmState) -> None:
        result = self._grip_done()
        if result is not None and self._grip_kind == "open":
            if self._approach_start_s is not None:
                self.outcome.t_s = now - self._approach_start_s
            self.outcome.delivered = True
            await self.delivered(reason="object released at the delivery pose")
            return
        if self.gripper_busy or self._place_phase == "releasing":
            return
        if arm.force_guard_n is not None:
            await self._step_guard_tripped(arm)
            return
        if self._place_phase == "lowering":
            await self._step_lowering(now, arm)
            return
        if self._place_phase == "unloading":
            await self._step_unloading(now, arm)
            return
        push_n = self._table_push_n(arm)
        guarded = push_n is not None and self.cfg.place_contact_force_n > 0 and self._object_below_tcp_m is not None
        T_above = self._move_T
        if guarded and push_n is not None and T_above is not None:
            # The foot can meet the table before the pose above (the reconstruction put it too
            # high): over the set-down spot, the table pushing back ends the move there.
            from_spot_m = float(np.linalg.norm(arm.T_base_tcp[:2, 3] - T_above[:2, 3]))
            over_spot = from_spot_m <= PLACE_OVER_SPOT_M
            if from_spot_m <= PLACE_GUARD_RADIUS_M and not self._arm_guard:
                # Armed before the arm is over the spot: a carry that arrives fast with the foot
                # already low (an object that slipped in the fingers) met the table at 0.4-0.9 m/s
                # on a busy machine before the tick-rate check below saw it.
                self._arm_guard = self.arm.set_force_guard(self.cfg.place_contact_force_n, self._place_tare_n)
            if over_spot and push_n >= self.cfg.place_contact_force_n:
                self.arm.hold()
                self._place_above_z_m = float(T_above[2, 3])
                self._release(arm, f"on the table before the pose above ({push_n:.1f} N)")
                return
        # With the guarded descent the pose above is a waypoint (the arm slows to the descent
        # speed there instead of stopping); without it the fingers open there, at rest.
        if not await self._arrived(now, arm, settle=not guarded):
            return
        if not guarded or arm.tcp_force_base_n is None or T_above is None:
            self._release(arm, "above the table")  # no force reading: open at the pose above
            return
        # The guarded descent: slowly down until the table pushes back, at most place_search_m
        # below where the foot should touch (the workspace box's floor still bounds it).
        self._place_phase = "lowering"
        self.records.event("set_down", phase="lowering", z_m=float(arm.T_base_tcp[2, 3]), speed_mps=arm.tcp_speed_mps)
        self._place_tare_n = float(arm.tcp_force_base_n[2])
        self._place_above_z_m = float(T_above[2, 3])
        T = T_above.copy()
        T[2, 3] -= self.cfg.place_clearance_m + self.cfg.place_search_m
        self.arm.set_speed_factor(self.cfg.place_speed_factor)
        # The control loop stops the arm within its cycle when the table pushes back; the check
        # here at the tick rate (and later still on a busy machine) is the fallback for an arm
        # without that guard.
        self._arm_guard = self.arm.set_force_guard(self.cfg.place_contact_force_n, self._place_tare_n)
        self._command_move(T)

    async def _step_guard_tripped(self, arm: ArmState) -> None:
        """The control loop stopped the arm on the table's push: open once it stands still (or
        after GUARD_SETTLE_S, should the speed reading never quite reach zero)."""
        now = self.clock()
        if self._guard_seen_s is None:
            self._guard_seen_s = now
        if arm.tcp_speed_mps > GUARD_STILL_MPS and now - self._guard_seen_s < GUARD_SETTLE_S:
            return
        if self._place_phase == "unloading":  # eased off: the control loop stopped the way up
            push_n = self._table_push_n(arm)
            self._release(arm, f"{self._guard_where}, eased off to {push_n or 0.0:.1f} N")
            return
        if self._place_phase == "above":
            self._place_above_z_m = float(self._move_T[2, 3]) if self._move_T is not None else float("nan")
        where = "on the table" if self._place_phase == "lowering" else "on the table before the pose above"
        self._guard_where = f"{where} ({arm.force_guard_n:.1f} N, stopped by the control loop)"
        push_n = self._table_push_n(arm)
        self._disarm_guard()
        if push_n is None or push_n <= UNLOAD_FRACTION * self.cfg.place_contact_force_n:
            self._release(arm, self._guard_where)
            return
        # Still pressed onto the table (on a busy machine a control cycle ran late and the push
        # reached tens to hundreds of newtons): ease off before opening, or the released contact
        # kicks a tall object over (a bottle pressed with 74 N fell). The control loop stops the
        # way up as the push falls (lifting the object off the table and dropping it is no better).
        self._place_phase = "unloading"
        self.records.event("set_down", phase="unloading", z_m=float(arm.T_base_tcp[2, 3]), push_n=push_n)
        T = arm.T_base_tcp.copy()
        T[2, 3] += UNLOAD_MAX_M
        self.arm.set_speed_factor(self.cfg.place_speed_factor * UNLOAD_SPEED_FRACTION)
        self._arm_guard = self.arm.set_force_guard(UNLOAD_FRACTION * self.cfg.place_contact_force_n,
                                                   self._place_tare_n, below=True)
        self._guard_seen_s = None
        self._command_move(T)

    async def _step_unloading(self, now: float, arm: ArmState) -> None:
        push_n = self._table_push_n(arm)
        # The move's own tolerance (reach_pos_tol_m) is wider than the way up: judge the height.
        top = self._move_T is None or float(arm.T_base_tcp[2, 3]) >= float(self._move_T[2, 3]) - 1e-3
        if push_n is None or push_n <= UNLOAD_FRACTION * self.cfg.place_contact_force_n or top or \
                self._time_in_state(now) > self.cfg.move_timeout_s:
            self.arm.hold()
            self._release(arm, f"{self._guard_where}, eased off to {push_n or 0.0:.1f} N")

    def _disarm_guard(self) -> None:
        if self._arm_guard:
            self.arm.set_force_guard(None)
            self._arm_guard = False

    def _table_push_n(self, arm: ArmState) -> float | None:
        """How far (N) the vertical TCP force has moved from the set-down's reference reading;
        None when the robot measures no force. The size of the change, not its sign: controllers
        differ on whether they report the force on the tool or the force the tool exerts."""
        force = arm.tcp_force_base_n
        return abs(float(force[2]) - self._place_tare_n) if force is not None else None

    async def _step_lowering(self, now: float, arm: ArmState) -> None:
        push_n = self._table_push_n(arm)
        if push_n is not None and push_n >= self.cfg.place_contact_force_n:
            self.arm.hold()  # at this speed the stop is within a millimetre
            self._release(arm, f"on the table ({push_n:.1f} N)")
        elif push_n is None or await self._arrived(now, arm):
            self._release(arm, "at the bottom of the set-down search, no contact felt")

    def _release(self, arm: ArmState, where: str) -> None:
        self._disarm_guard()
        self._place_phase = "releasing"
        self.outcome.release_pose = arm.T_base_tcp.copy()
        self._fingers_at_T = self.outcome.release_pose
        z = float(arm.T_base_tcp[2, 3])
        self.records.event("release", where=where, z_m=z, below_above_m=self._place_above_z_m - z,
                           speed_mps=arm.tcp_speed_mps)
        self._start_grip("open")

    async def _step_homing(self, now: float, arm: ArmState) -> None:
        self._grip_done()
        if self._home_waypoints:
            # A waypoint: passing it is enough (the arm need not stop), as for the retract.
            if await self._arrived(now, arm, settle=False):
                self.arm.set_speed_factor(1.0)  # clear of the object: full speed from here
                self._command_next_home_waypoint()
            return
        if await self._arrived(now, arm) and not self.gripper_busy:
            await self.homed(reason="at home")

    async def _step_aborted(self, now: float, arm: ArmState) -> None:
        await self.go_home(reason=self._abort_reason)

    # ----------------------------------------------------------------------------- the trial
    async def _go_home_first(self, period_s: float) -> None:
        """In ``idle``: bring the arm to the home pose before the trial starts (a no-op when there).

        Raises ``HardwareError`` when it cannot get there, or when the arm reports a stop.
        """
        self._command_move(self.home_T)
        self._start_grip("open")  # every trial starts with open fingers
        t0 = self.clock()
        while True:
            arm = self.arm.state()
            if arm.safety is not SafetyStatus.NORMAL:
                raise HardwareError(arm.fault or f"the robot reports {arm.safety.value} before the trial; "
                                    "clear it on the teach pendant")
            self._grip_done()
            if arm.settled and self._move_T is not None and not self.gripper_busy and self._near(
                    arm.T_base_tcp, self._move_T, self.cfg.reach_pos_tol_m, self.cfg.reach_rot_tol_rad):
                break
            if self.clock() - t0 > self.cfg.move_timeout_s:
                raise HardwareError(f"the arm did not reach the home pose within {self.cfg.move_timeout_s:.0f} s; "
                                    "check the robot and task.home_pose")
            await asyncio.sleep(period_s)
        self._reset()  # the trial's clocks start now, at home

    async def run_trial(self) -> TrialOutcome:
        """Run one trial to ``done`` or ``stopped``. Blocks (awaits) for the whole trial.

        Raises ``HardwareError`` on a control-thread fault or a gripper fault; the caller stops the
        arm. Cancelling the task leaves the arm holding where it is.
        """
        if self.state != "idle":
            raise RuntimeError("a HandoverTask runs one trial; make a new one for the next")
        self._reset()
        self.arm.set_speed_factor(1.0)  # whatever a previous trial's last state left
        period_s = 1.0 / self.cfg.tick_hz
        await self._go_home_first(period_s)
        await self.begin(reason="trial started")
        try:
            while self.state not in ("done", "stopped"):
                t0 = self.clock()
                await self.step()
                await asyncio.sleep(max(0.0, period_s - (self.clock() - t0)))
        except BaseException:
            self.arm.hold()
            raise
        out = self.outcome
        out.final_state = self.state
        now = self.clock()
        out.phases_s[self.state] = out.phases_s.get(self.state, 0.0) + (now - self._state_since_s)
        if self.state == "stopped":
            out.outcome, out.failure = "failed", "safety stop: " + self.arm.state().safety.value
        elif out.delivered:
            out.outcome, out.failure = "delivered", ""
        else:
            out.outcome, out.failure = self._abort_outcome, self._abort_reason
        return out
