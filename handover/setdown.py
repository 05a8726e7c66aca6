"""The set-down of the handover state machine: from the carry to the fingers opening on the table.

States (``handover.fsm_table``): ``delivering`` carries the object to the pose above the set-down
spot; with a force reading the arm then goes ``lowering`` until the table pushes back by
``task.place_contact_force_n``, ``unloading`` eases a press off, and ``releasing`` opens the
fingers. The table's push is a stop condition of the motion (``control.motion.StopCondition``),
evaluated by the control thread every cycle: the arm holds within that cycle and reports it in
``ArmState.stopped_by``, which the steps here read. The same check at the tick rate stays as the
fallback for an arm that evaluates no stop conditions.

``SetDownSteps`` is a part of ``handover.fsm.HandoverTask`` (a mixin): its methods are the
set-down states' entry callbacks and ``step()`` handlers, and use the task's own attributes.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from control.interface import ArmState
from control.motion import StopCondition, vertical_push_n
from handover.fsm_table import State, Trigger

# Object points this close to a hand point are ambiguous for the set-down height (one voxel).
HAND_OVERLAP_M = 0.011
# Within this (m, horizontally) of the set-down spot, the table pushing back ends the carry.
PLACE_OVER_SPOT_M = 0.02
# Within this (m, horizontally) of it the control loop's stop condition is armed for the carry's end.
PLACE_GUARD_RADIUS_M = 0.05
# After the control loop's stop condition stopped the arm, the fingers open once it is this slow (m/s).
GUARD_STILL_MPS = 0.005
GUARD_SETTLE_S = 0.5
# Stopped with the table pushing back by more than this fraction of task.place_contact_force_n,
# the arm eases off upwards, at this fraction of the set-down speed and at most this far (m),
# until the push falls to it; then the fingers open.
UNLOAD_FRACTION = 0.5
UNLOAD_SPEED_FRACTION = 0.25
UNLOAD_MAX_M = 0.01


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


class SetDownSteps:
    """The set-down states' entry callbacks and tick handlers (see the module docstring)."""

    def _reset_set_down(self) -> None:
        self._place_tare_n = 0.0  # the vertical force reading the set-down's pushes count from
        self._place_above_z_m = float("nan")
        self._guard_seen_s: float | None = None  # when the state machine first saw a stop condition fire
        self._guard_where = ""

    # ----------------------------------------------------------------------------- state entry
    def on_enter_delivering(self, event: Any) -> None:
        T = self.delivery_T.copy()
        if self.cfg.keep_grasp_orientation:
            T[:3, :3] = self.arm.state().T_base_tcp[:3, :3]
        if self._object_below_tcp_m is not None:
            # Set the object down instead of dropping it: its lowest point just above the table.
            T[2, 3] = self.cfg.table_z_m + self._object_below_tcp_m + self.cfg.place_clearance_m
        force = self.arm.state().tcp_force_base_n
        self._place_tare_n = float(force[2]) if force is not None else 0.0
        # The carry runs at the free-space speed: away from the person, and the hand zone's
        # braking curve still slows it near any hand it sees.
        self._command_move(T, free_space=True)

    def on_enter_lowering(self, event: Any) -> None:
        # The guarded descent: slowly down until the table pushes back, at most place_search_m
        # below where the foot should touch (the workspace box's floor still bounds it).
        arm: ArmState = event.kwargs["arm"]
        T_above = event.kwargs["T_above"]
        self.records.event("set_down", phase="lowering", z_m=float(arm.T_base_tcp[2, 3]), speed_mps=arm.tcp_speed_mps)
        self._place_tare_n = float(arm.tcp_force_base_n[2])
        self._place_above_z_m = float(T_above[2, 3])
        T = T_above.copy()
        T[2, 3] -= self.cfg.place_clearance_m + self.cfg.place_search_m
        # The control loop stops the arm within its cycle when the table pushes back; the check
        # in _step_lowering at the tick rate (and later still on a busy machine) is the fallback
        # for an arm without stop conditions.
        self._command_move(T, speed_factor=self.cfg.place_speed_factor,
                           stop=StopCondition.force_above(self.cfg.place_contact_force_n, self._place_tare_n))

    def on_enter_unloading(self, event: Any) -> None:
        # Still pressed onto the table (on a busy machine a control cycle ran late and the push
        # reached tens to hundreds of newtons): ease off before opening, or the released contact
        # kicks a tall object over (a bottle pressed with 74 N fell). The control loop stops the
        # way up as the push falls (lifting the object off the table and dropping it is no better).
        arm: ArmState = event.kwargs["arm"]
        self.records.event("set_down", phase="unloading", z_m=float(arm.T_base_tcp[2, 3]), push_n=event.kwargs["push_n"])
        T = arm.T_base_tcp.copy()
        T[2, 3] += UNLOAD_MAX_M
        self._guard_seen_s = None
        self._command_move(T, speed_factor=self.cfg.place_speed_factor * UNLOAD_SPEED_FRACTION,
                           stop=StopCondition.force_below(UNLOAD_FRACTION * self.cfg.place_contact_force_n,
                                                          self._place_tare_n))

    def on_enter_releasing(self, event: Any) -> None:
        # The arm holds while the fingers open (a motion still running ends here, with its stop
        # condition: nothing may stop or move the arm on the object's push as it is let go).
        arm: ArmState = event.kwargs["arm"]
        self.arm.hold()
        self.outcome.release_pose = arm.T_base_tcp.copy()
        self._fingers_at_T = self.outcome.release_pose
        z = float(arm.T_base_tcp[2, 3])
        self.records.event("release", where=event.kwargs["reason"], z_m=z, below_above_m=self._place_above_z_m - z,
                           speed_mps=arm.tcp_speed_mps)
        self._start_grip("open")

    async def _release(self, arm: ArmState, where: str) -> None:
        await self._fire(Trigger.RELEASE, reason=where, arm=arm)

    # ----------------------------------------------------------------------------- the ticks
    async def _step_delivering(self, now: float, arm: ArmState) -> None:
        if arm.stopped_by is not None:
            await self._after_stop_condition(arm)
            return
        push_n = self._table_push_n(arm)
        guarded = push_n is not None and self.cfg.place_contact_force_n > 0 and self._object_below_tcp_m is not None
        T_above = self._move_T
        if guarded and push_n is not None and T_above is not None:
            # The foot can meet the table before the pose above (the reconstruction put it too
            # high): over the set-down spot, the table pushing back ends the move there.
            from_spot_m = float(np.linalg.norm(arm.T_base_tcp[:2, 3] - T_above[:2, 3]))
            if from_spot_m <= PLACE_GUARD_RADIUS_M and self._motion is not None and self._motion.stop is None:
                # Armed before the arm is over the spot: a carry that arrives fast with the foot
                # already low (an object that slipped in the fingers) met the table at 0.4-0.9 m/s
                # on a busy machine before the tick-rate check below saw it. The same motion, now
                # with the stop condition: the trajectory runs on unchanged.
                stop = StopCondition.force_above(self.cfg.place_contact_force_n, self._place_tare_n)
                self._move(dataclasses.replace(self._motion, stop=stop))
            if from_spot_m <= PLACE_OVER_SPOT_M and push_n >= self.cfg.place_contact_force_n:
                self.arm.hold()
                self._place_above_z_m = float(T_above[2, 3])
                await self._release(arm, f"on the table before the pose above ({push_n:.1f} N)")
                return
        # With the guarded descent the pose above is a waypoint (the descent takes over within
        # reach_pos_tol_m of it, without settling); without it the fingers open there, at rest.
        # Tried: taking over only within 3 mm (a time-optimal carry still moves at about 0.12 m/s
        # there, mostly sideways, and the descent braked it all the same: carry and descent 0.05-0.13 s
        # longer per object), and a carry aimed at the descent's speed at the pose above, passing
        # into the descent in the control thread: the descent shortened 0.39 -> 0.23 s, but the
        # carry lengthened 0.96 -> 1.24 s (seed 0, 72 trials each; issue 16 in the README).
        if not await self._arrived(now, arm, settle=not guarded):
            return
        if not guarded or arm.tcp_force_base_n is None or T_above is None:
            await self._release(arm, "above the table")  # no force reading: open at the pose above
            return
        await self._fire(Trigger.DESCEND, reason="above the set-down spot", arm=arm, T_above=T_above)

    async def _step_lowering(self, now: float, arm: ArmState) -> None:
        if arm.stopped_by is not None:
            await self._after_stop_condition(arm)
            return
        push_n = self._table_push_n(arm)
        if push_n is not None and push_n >= self.cfg.place_contact_force_n:
            self.arm.hold()  # at this speed the stop is within a millimetre
            await self._release(arm, f"on the table ({push_n:.1f} N)")
        elif push_n is None or await self._arrived(now, arm):
            await self._release(arm, "at the bottom of the set-down search, no contact felt")

    async def _step_unloading(self, now: float, arm: ArmState) -> None:
        if arm.stopped_by is not None:  # eased off: the control loop stopped the way up
            await self._after_stop_condition(arm)
            return
        push_n = self._table_push_n(arm)
        # The move's own tolerance (reach_pos_tol_m) is wider than the way up: judge the height.
        top = self._move_T is None or float(arm.T_base_tcp[2, 3]) >= float(self._move_T[2, 3]) - 1e-3
        if push_n is None or push_n <= UNLOAD_FRACTION * self.cfg.place_contact_force_n or top or \
                self._time_in_state(now) > self.cfg.move_timeout_s:
            self.arm.hold()
            await self._release(arm, f"{self._guard_where}, eased off to {push_n or 0.0:.1f} N")

    async def _step_releasing(self, now: float, arm: ArmState) -> None:
        result = self._grip_done()
        if result is not None and self._grip_kind == "open":
            if self._approach_start_s is not None:
                self.outcome.t_s = now - self._approach_start_s
            self.outcome.delivered = True
            await self._fire(Trigger.DELIVERED, reason="object released at the delivery pose")

    async def _after_stop_condition(self, arm: ArmState) -> None:
        """The control loop stopped the arm on the table's push (or, unloading, on the push
        easing off): open once it stands still (or after GUARD_SETTLE_S, should the speed reading
        never quite reach zero); still pressed hard, ease off first."""
        now = self.clock()
        if self._guard_seen_s is None:
            self._guard_seen_s = now
        if arm.tcp_speed_mps > GUARD_STILL_MPS and now - self._guard_seen_s < GUARD_SETTLE_S:
            return
        push_n = self._table_push_n(arm)
        if self.state == State.UNLOADING:
            await self._release(arm, f"{self._guard_where}, eased off to {push_n or 0.0:.1f} N")
            return
        if self.state == State.DELIVERING:
            self._place_above_z_m = float(self._move_T[2, 3]) if self._move_T is not None else float("nan")
        where = "on the table" if self.state == State.LOWERING else "on the table before the pose above"
        pushed_n = arm.stopped_by.push_n if arm.stopped_by is not None else 0.0
        self._guard_where = f"{where} ({pushed_n:.1f} N, stopped by the control loop)"
        if push_n is None or push_n <= UNLOAD_FRACTION * self.cfg.place_contact_force_n:
            await self._release(arm, self._guard_where)
            return
        await self._fire(Trigger.EASE_OFF, reason=f"pressed onto the table with {push_n:.1f} N", arm=arm,
                           push_n=push_n)

    def _table_push_n(self, arm: ArmState) -> float | None:
        """How far (N) the vertical TCP force has moved from the set-down's reference reading;
        None when the robot measures no force (the stop conditions' own measure)."""
        return vertical_push_n(arm.tcp_force_base_n, self._place_tare_n)
