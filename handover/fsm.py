"""The handover state machine (``transitions.AsyncMachine``, queued), one trial at a time.

The machine itself is data (``handover.fsm_table``: states, triggers, outcomes, the transition
table); this module is its model, ``HandoverTask``, and the set-down's states live in
``handover.setdown``.

How it avoids the library's traps: callbacks of one stage run concurrently and a new transition
cancels callbacks still running, so no callback here waits on anything. State-entry callbacks only
issue non-blocking commands (a motion, a gripper move started on the gripper's own thread). The
decisions are made by ``step()``, called by the trial loop at ``task.tick_hz``: it reads the newest
perception result and arm state, and fires at most one trigger per tick. Long operations (a gripper
move) are futures that ``step()`` polls, so nothing is ever cancelled half-way by a transition.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from transitions.extensions.asyncio import AsyncMachine

from control.interface import MIN_HELD_WIDTH_M, Arm, ArmState, GripResult, Gripper, SafetyStatus
from control.motion import Motion, StopCondition
from control.trajectory import target_now
from core.errors import HardwareError
from core.geometry import pose_distance, pose_from_vector, standoff_pose
from core.latest import Latest
from core.types import HandoverTarget, Mat4
from handover.config import TaskConfig
from handover.fsm_table import (
    ACTIVE_STATES,
    RESTARTABLE_STATES,
    SET_DOWN_STATES,
    STATES,
    TRACKING_STATES,
    TRANSITIONS,
    Outcome,
    State,
    Trigger,
    mermaid_diagram,
)
from handover.perception_rules import PerceptionRules
from handover.records import RunRecords
from handover.setdown import SetDownSteps, lowest_object_z

log = logging.getLogger(__name__)

__all__ = ["ACTIVE_STATES", "SET_DOWN_STATES", "STATES", "TRACKING_STATES", "TRANSITIONS", "HandoverTask", "Outcome",
           "State", "TrialOutcome", "Trigger", "lowest_object_z", "mermaid_diagram"]

# A backout shorter than this (m) is not worth a waypoint.
MIN_BACKOUT_M = 0.005
# A grasp whose fingers stopped within this of where they had opened moved them by less than a
# 2F-85 position count (0.33 mm) past the open pads: they never closed on the object.
FULL_OPEN_MARGIN_M = 0.0005
# The fingers may always start to close this near the grasp pose (m): the arm tracks a still grasp
# to a fraction of it.
CLOSE_TOL_MIN_M = 0.002
# No box for ``target_now``: the arm clamps every setpoint into its own workspace box.
_NO_BOX_LO = np.full(3, -np.inf)
_NO_BOX_HI = np.full(3, np.inf)
# The arm's state goes into the events at this period (the timeline plot of the records).
ARM_SAMPLE_PERIOD_S = 0.1


@dataclass
class TrialOutcome:
    """What one trial ended as, for the run records."""

    outcome: Outcome = Outcome.FAILED
    failure: str = ""
    t_s: float | None = None
    grasped: bool = False
    delivered: bool = False
    grasp_attempts: int = 0
    phases_s: dict[str, float] = field(default_factory=dict)
    release_pose: Mat4 | None = None
    final_state: str = ""


class HandoverTask(PerceptionRules, SetDownSteps):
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
        self._closing_speed_mps = gripper.closing_speed_mps()
        self.targets = targets
        self.records = records
        self.clock = clock
        self._executor = gripper_executor
        self._perception_problem = perception_problem
        self.machine = AsyncMachine(
            model=self,
            states=[s.value for s in STATES],
            transitions=TRANSITIONS,
            initial=State.IDLE.value,
            queued=True,
            auto_transitions=False,
            send_event=True,
            after_state_change="_after_state_change",
        )
        self.home_T = pose_from_vector(cfg.home_pose)
        self._open_width_m: float | None = None  # where the fingers stopped when they last opened
        self.delivery_T = pose_from_vector(cfg.delivery_pose)
        self._reset()

    # ----------------------------------------------------------------------------- bookkeeping
    def _reset(self) -> None:
        now = self.clock()
        self.outcome = TrialOutcome()
        self._trial_start_s = now
        self._state_since_s = now
        self._reset_perception_rules(now)
        self._stable_since_s: float | None = None
        self._grip_future: asyncio.Future[GripResult] | None = None
        self._grip_kind = ""
        self._approach_start_s: float | None = None
        self._grasp_T: Mat4 | None = None
        self._move_T: Mat4 | None = None  # the pose the last of _command_move's motions was accepted at
        self._motion: Motion | None = None  # and that motion itself
        self._abort_reason = ""
        self._abort_outcome = Outcome.ABORTED
        self._last_target: HandoverTarget | None = None
        self._object_below_tcp_m: float | None = None
        self._last_arm_sample_s = -float("inf")
        # Where the fingers last were at the object (a grasp started, a release); None: never.
        self._fingers_at_T: Mat4 | None = None
        self._home_waypoints: list[tuple[Mat4, float]] = []  # (pose, speed factor) on the way home
        self._reset_set_down()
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
        if event.transition.source != State.APPROACHING:
            self._stable_since_s = None  # a missed grasp: the target must prove still again
        # From the approach the stability timer carries over: a person who has held still while
        # the arm came is not made to hold still for stable_time_s more at the standoff.

    def on_enter_retracting(self, event: Any) -> None:
        # Back to the standoff distance along the approach axis (the paper), then a little up.
        T = standoff_pose(self._grasp_T if self._grasp_T is not None else self.arm.state().T_base_tcp,
                          self.cfg.standoff_m)
        T[2, 3] += self.cfg.retract_lift_m
        self._command_move(T)

    def on_enter_homing(self, event: Any) -> None:
        # The hand points stay: the perception worker keeps them fresh while the hand is seen, and
        # after an abort the hand may still be at the fingers.
        self._home_waypoints = [(self.home_T, 1.0)]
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
                T = standoff_pose(T_now, back_m - backed_m)
                T[2, 3] = max(float(T[2, 3]), float(T_now[2, 3]))
                self._home_waypoints.insert(-1, (T, 1.0))
            if backed_m < self.cfg.backout_slow_m:
                self._home_waypoints[0] = (self._home_waypoints[0][0], self.cfg.place_speed_factor)
        self._command_next_home_waypoint()

    def _command_next_home_waypoint(self) -> None:
        """Send the next pose on the way home, at its speed factor (the first backout leg may be
        slow, the rest run at full speed); the last leg (home itself) runs in free space."""
        T, factor = self._home_waypoints.pop(0)
        self._command_move(T, free_space=not self._home_waypoints, speed_factor=factor)

    def _backed_out_m(self, T_now: Mat4) -> float | None:
        """How far (m) the TCP has backed out along the approach axis from where the fingers were
        last at the object; None when they never were this trial."""
        if self._fingers_at_T is None:
            return None
        axis = self._fingers_at_T[:3, 2]
        return max(0.0, float(np.dot(self._fingers_at_T[:3, 3] - T_now[:3, 3], axis)))

    def on_enter_aborted(self, event: Any) -> None:
        self._abort_reason = event.kwargs.get("reason", "aborted")
        self._abort_outcome = Outcome(event.kwargs.get("outcome", Outcome.ABORTED))
        self.arm.hold()
        if not self.outcome.grasped:
            # Nothing is held: open, so the fingers never clamp a hand on the way out.
            self._start_grip("open")

    def on_enter_stopped(self, event: Any) -> None:
        # A protective or emergency stop: never move by itself; the operator must clear it.
        self.arm.hold()

    def _command_move(self, T: Mat4, *, free_space: bool = False, speed_factor: float = 1.0,
                      stop: StopCondition | None = None) -> None:
        """A point-to-point motion to ``T``, stamped now; ``_move_T`` becomes the pose accepted."""
        self._move(Motion(T, stamp_s=self.clock(), free_space=free_space, speed_factor=speed_factor, stop=stop))

    def _move(self, motion: Motion) -> None:
        self._motion = motion
        self._move_T = self.arm.move(motion)

    def _track(self, T: Mat4, tgt: HandoverTarget, *, near_hand_ok: bool = False) -> Mat4:
        """Follow a pose of the newest perception result (refreshed every tick; the watchdog
        stops the arm when the refreshes stop); returns the pose accepted.

        Without the target's velocity: the arm heads for the pose it is given. Measured in the
        benchmark (seed 0), following the grasp point's velocity made the approach wait on a hand
        still reaching in (0.2-0.7 s more), and made a swaying cup's grasp slower (1.56 s against
        1.28 s on 24 trials; 2 of those cups still fell); the grasp approach moves its
        pose on by the velocity instead (``_moved_on``)."""
        return self.arm.move(Motion(T, stamp_s=tgt.t_s, tracking=True, near_hand_ok=near_hand_ok))

    def _close_tol_m(self, width_m: float | None, arm_speed_mps: float) -> float:
        """How far short of the grasp pose the fingers may start to close (m): the way the arm still
        goes, at its present speed, while the open fingers travel to an object ``width_m`` wide;
        at most ``task.grasp_pos_tol_m``, at least ``CLOSE_TOL_MIN_M``. Fingers that touch before
        the arm arrives squeeze the near side of a round object and push it out ahead: the 80 mm
        cup, touched at once from 85 mm, was clamped 8-34 mm short of its axis, pressed against
        the person's hand with 300-1600 N, and shot out of the fingers when they let go. Without
        the gripper's closing speed, the grasp's width or the fingers' opening:
        ``grasp_pos_tol_m``."""
        speed = self._closing_speed_mps
        if speed is None or speed <= 0 or width_m is None or self._open_width_m is None:
            return self.cfg.grasp_pos_tol_m
        touch_s = max(0.0, self._open_width_m - width_m) / speed
        return min(self.cfg.grasp_pos_tol_m, max(CLOSE_TOL_MIN_M, max(0.0, arm_speed_mps) * touch_s))

    def _moved_on(self, T: Mat4, tgt: HandoverTarget, now: float) -> Mat4:
        """``T`` of the result ``tgt`` moved on by the target's velocity to ``now`` (at most
        ``target_max_age_s`` of it; the control thread's rule, ``target_now``): where a swaying
        object is, not where it was a perception latency ago (about 0.1 s, 7 mm of the sim's sway,
        enough to close one pad onto the cup first). The arm clamps it into its workspace box."""
        if tgt.v_base_mps is None:
            return T
        out = T.copy()
        out[:3, 3], _ = target_now(T[:3, 3], tgt.v_base_mps, now - tgt.t_s, self.cfg.target_max_age_s, _NO_BOX_LO, _NO_BOX_HI)
        return out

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
        if self._grip_kind == "open":
            self._open_width_m = result.width_m
        self.records.event("gripper_result", command=self._grip_kind, object=result.object_detected,
                           width_m=result.width_m)
        return result

    @property
    def gripper_busy(self) -> bool:
        return self._grip_future is not None and not self._grip_future.done()

    def _after_tracking_error(self) -> None:
        """The control thread dropped the setpoint because the arm fell behind it (a joint at its
        speed limit near the edge of the reach, seen in the sim on the carry to the table): give
        a free-space move one fresh start from where the arm stopped, once per state; after that
        the arm stays held and the move's time-out ends the trial."""
        if self.state not in RESTARTABLE_STATES or self._motion is None:
            return
        if self._tracking_retries >= 1:
            return
        self._tracking_retries += 1
        log.warning("%s: the arm fell behind its trajectory; restarting the move from where it stopped", self.state)
        # The same motion (speed factor, stop condition), at the approach's top speed, not free space.
        self._move(dataclasses.replace(self._motion, stamp_s=self.clock(), free_space=False))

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
        if arm.safety is not SafetyStatus.NORMAL and self.state not in (State.STOPPED, State.DONE):
            await self._fire(Trigger.SAFETY_STOP, reason=f"robot reports {arm.safety.value}")
            return
        if self.state in ACTIVE_STATES and now - self._trial_start_s > self.cfg.trial_timeout_s:
            await self._fire(Trigger.ABORT, reason=f"the trial took longer than {self.cfg.trial_timeout_s:.0f} s",
                             outcome=Outcome.DROPPED if self.outcome.grasped else Outcome.ABORTED)
            return
        handler = getattr(self, f"_step_{self.state}", None)
        if handler is not None:
            await handler(now, arm)

    async def _step_waiting_for_object(self, now: float, arm: ArmState) -> None:
        tgt, _ = self._read_target(now)
        if tgt is not None and tgt.valid:
            await self._fire(Trigger.OBJECT_SEEN, reason=f"hand-object pair in frame {tgt.frame_index}")
        elif now - self._last_valid_s > self.cfg.no_object_timeout_s:
            await self._fire(Trigger.ABORT, reason=self._no_pair_reason())

    async def _step_approaching(self, now: float, arm: ArmState) -> None:
        if self._time_in_state(now) > self.cfg.approach_timeout_s:
            await self._fire(Trigger.ABORT, reason=f"approach took longer than {self.cfg.approach_timeout_s:.0f} s")
            return
        tgt = await self._tracked_target(now)
        if tgt is None or tgt.T_base_standoff is None:
            return
        sent = self._track(tgt.T_base_standoff, tgt)
        if self._speed_mps > self.cfg.stable_speed_mps:
            self._stable_since_s = None
        elif self._stable_since_s is None:
            self._stable_since_s = now
        # A target that has been still for stable_time_s on the way makes the standoff a waypoint:
        # the grasp approach takes over within standoff_blend_m of it in this same tick, and the
        # arm turns onto the approach axis at the speed it has instead of braking to a stop there
        # and starting again (the benchmark's median TCP speed fell to 0.08 m/s at the standoff).
        stable = self._stable_since_s is not None and now - self._stable_since_s >= self.cfg.stable_time_s
        tol_m = max(self.cfg.reach_pos_tol_m, self.cfg.standoff_blend_m) if stable else self.cfg.reach_pos_tol_m
        if self._near(arm.T_base_tcp, sent, tol_m, self.cfg.reach_rot_tol_rad) and \
                self._near(sent, tgt.T_base_standoff, 1e-3, 1e-2):
            await self._fire(Trigger.REACHED_STANDOFF,
                             reason="passing the standoff pose, target stable" if stable else "at the standoff pose")
            if stable and self.state == State.STANDOFF:
                await self._step_standoff(now, arm)
                if self.state == State.GRASPING:
                    await self._step_grasping(now, arm)

    async def _step_standoff(self, now: float, arm: ArmState) -> None:
        if self._time_in_state(now) > self.cfg.approach_timeout_s:
            await self._fire(Trigger.ABORT, reason=f"target not stable within {self.cfg.approach_timeout_s:.0f} s")
            return
        self._grip_done()  # a re-try's opening move may still be finishing
        tgt = await self._tracked_target(now)
        if tgt is None or tgt.T_base_standoff is None:
            self._stable_since_s = None
            return
        self._track(tgt.T_base_standoff, tgt)
        aligned = self._near(arm.T_base_tcp, tgt.T_base_standoff,
                             max(2 * self.cfg.reach_pos_tol_m, self.cfg.standoff_blend_m), 2 * self.cfg.reach_rot_tol_rad)
        if not aligned or self._speed_mps > self.cfg.stable_speed_mps or self.gripper_busy:
            self._stable_since_s = None
            return
        if self._stable_since_s is None:
            self._stable_since_s = now
        if now - self._stable_since_s >= self.cfg.stable_time_s:
            await self._fire(Trigger.STABLE, reason=f"target speed {self._speed_mps:.3f} m/s for {self.cfg.stable_time_s:.1f} s")

    async def _step_grasping(self, now: float, arm: ArmState) -> None:
        result = self._grip_done()
        if result is not None and self._grip_kind == "grasp":
            # A gripper that says "object" with its fingers closed all the way holds nothing; one
            # whose fingers stopped where they opened cannot squeeze what it touches (an object as
            # wide as the opening, or across a tilted line): it slipped out in the carry, or was
            # pulled over at the release by pads that could open no wider (the 80 mm cup at 85-87 mm).
            wedged = self._open_width_m is not None and result.width_m >= self._open_width_m - FULL_OPEN_MARGIN_M
            if result.object_detected and result.width_m >= MIN_HELD_WIDTH_M and not wedged:
                self._grasp_T = arm.T_base_tcp.copy()
                tgt = self._last_target
                low_z = lowest_object_z(tgt.object_points_base, tgt.hand_points_base) if tgt is not None else None
                if low_z is not None:
                    self._object_below_tcp_m = max(0.0, float(arm.T_base_tcp[2, 3] - low_z))
                self.outcome.grasped = True
                await self._fire(Trigger.GRASPED, reason=f"object held, width {result.width_m * 1000:.0f} mm")
                return
            if self.outcome.grasp_attempts > self.cfg.max_grasp_retries:
                await self._fire(Trigger.ABORT, reason=f"gripper closed on nothing {self.outcome.grasp_attempts} times")
                return
            self._start_grip("open")
            why = (f"the fingers stopped at {result.width_m * 1000:.0f} mm, where they had opened: nothing to squeeze"
                   if result.object_detected and wedged else "gripper closed on nothing")
            await self._fire(Trigger.GRASP_MISSED, reason=f"{why} (attempt {self.outcome.grasp_attempts})")
            return
        if self._time_in_state(now) > self.cfg.grasp_timeout_s and not self.gripper_busy:
            await self._fire(Trigger.ABORT, reason=f"grasp not reached within {self.cfg.grasp_timeout_s:.0f} s")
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
        T_grasp = self._moved_on(tgt.T_base_grasp, tgt, now)
        self._track(T_grasp, tgt, near_hand_ok=True)
        if not self.gripper_busy and self._near(arm.T_base_tcp, T_grasp, self._close_tol_m(tgt.width_m, arm.tcp_speed_mps),
                                                 self.cfg.grasp_rot_tol_rad):
            self.outcome.grasp_attempts += 1
            # The last grasp pose, where it is now, not tracked: the arm finishes the last few mm
            # and stays there.
            self._fingers_at_T = self.arm.move(Motion(T_grasp, stamp_s=now, near_hand_ok=True))
            self._start_grip("grasp")

    async def _arrived(self, now: float, arm: ArmState, *, settle: bool = True, pos_tol_m: float | None = None) -> bool:
        if self._move_T is None:
            return False
        if self._time_in_state(now) > self.cfg.move_timeout_s:
            if self.state == State.HOMING:
                raise HardwareError(f"the arm did not reach the home pose within {self.cfg.move_timeout_s:.0f} s; "
                                    "check the robot and the home pose in task.home_pose")
            # Not "dropped": the arm did not get there, whatever it holds (it goes home with it).
            await self._fire(Trigger.ABORT, reason=f"{self.state} took longer than {self.cfg.move_timeout_s:.0f} s")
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
            await self._fire(Trigger.ABORT, reason="object dropped during the retract", outcome=Outcome.DROPPED)
            return
        await self._fire(Trigger.RETRACTED, reason="retracted with the object")

    async def _step_homing(self, now: float, arm: ArmState) -> None:
        self._grip_done()
        if self._home_waypoints:
            # A waypoint: passing it is enough (the arm need not stop), as for the retract.
            if await self._arrived(now, arm, settle=False):
                self._command_next_home_waypoint()
            return
        if await self._arrived(now, arm) and not self.gripper_busy:
            await self._fire(Trigger.HOMED, reason="at home")

    async def _fire(self, trigger: Trigger, **kwargs: Any) -> None:
        """Fire ``trigger`` (``reason=`` goes into the transition's record)."""
        await self.trigger(trigger.value, **kwargs)

    async def _step_aborted(self, now: float, arm: ArmState) -> None:
        await self._fire(Trigger.GO_HOME, reason=self._abort_reason)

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
        if self.state != State.IDLE:
            raise RuntimeError("a HandoverTask runs one trial; make a new one for the next")
        self._reset()
        period_s = 1.0 / self.cfg.tick_hz
        await self._go_home_first(period_s)
        await self._fire(Trigger.BEGIN, reason="trial started")
        try:
            while self.state not in (State.DONE, State.STOPPED):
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
        if self.state == State.STOPPED:
            out.outcome, out.failure = Outcome.FAILED, "safety stop: " + self.arm.state().safety.value
        elif out.delivered:
            out.outcome, out.failure = Outcome.DELIVERED, ""
        else:
            out.outcome, out.failure = self._abort_outcome, self._abort_reason
        return out
