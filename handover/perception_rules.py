"""The perception rules of the handover state machine: which result it acts on, and when not.

A result older than ``task.target_max_age_s`` never moves the arm; without a usable one the arm
holds, and aborts after ``task.stale_timeout_s`` (stale) or ``task.no_object_timeout_s`` (no
valid hand-object pair, the 10 s rule). In the tracking states every new result is also watched
for the object being withdrawn or falling from the hand.

``PerceptionRules`` is a part of ``handover.fsm.HandoverTask`` (a mixin) and uses the task's
own attributes (its config, clock, records, the ``targets`` slot and the arm).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from core.types import HandoverTarget
from handover.fsm_table import TRACKING_STATES, Trigger

# The target speed of the "stable" rule is the length of the grasp pose's path over this last
# stretch (s) divided by its time. The exponential average it replaces lagged a person's stop by
# 0.2-0.3 s at the cameras' 10 Hz, and the rule's timer then counted stable_time_s on top of that
# lag: the arm waited at the standoff for a hand that had stopped long before (issue 16). A path
# length, not a fitted line: a hand swaying to and fro has a line of slope zero through it.
SPEED_WINDOW_S = 0.25


class PathSpeed:
    """The mean speed (m/s) along the path of the grasp pose over the last ``window_s``: the path
    length through the samples divided by their time span. inf until two samples span some time
    (a first sighting, or one after a gap longer than the window, is not yet known to be still)."""

    def __init__(self, window_s: float = SPEED_WINDOW_S) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, np.ndarray]] = deque()

    def update(self, t_s: float, p_m: np.ndarray) -> float:
        """Add a sample and return the speed; a sample no newer than the last changes nothing."""
        samples = self._samples
        if not samples or t_s > samples[-1][0]:
            samples.append((t_s, np.array(p_m, dtype=np.float64).reshape(3)))
            while samples[0][0] < t_s - self.window_s:
                samples.popleft()
        if len(samples) < 2:
            return float("inf")
        p = np.array([s[1] for s in samples])
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() / (samples[-1][0] - samples[0][0]))


class PerceptionRules:
    """Reading the newest perception result under the freshness and withdrawal rules."""

    def _reset_perception_rules(self, now: float) -> None:
        """The rules' state for a new trial (called by the task's ``_reset``)."""
        self._last_valid_s = now  # the 10 s rule counts from the trial start
        self._last_seq = -1
        self._hold_since_s: float | None = None
        self._min_object_range_m = float("inf")
        self._max_object_z_m = -float("inf")
        self._object_gone = ""  # why the object counts as withdrawn or dropped, once it does
        self._last_invalid_reason = ""  # the newest invalid result's reason, for the 10 s rule's message
        self._speed_mps = float("inf")  # the target speed of the "stable" rule
        self._grasp_path = PathSpeed()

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
            else:
                self._last_invalid_reason = tgt.reason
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
        """The target speed of the "stable" rule from this result's grasp pose; the caller has
        checked that it carries a grasp. The path's length, not the target's velocity: a swaying
        cup's velocity passes through zero at each turn, its path does not."""
        self._speed_mps = self._grasp_path.update(tgt.t_s, tgt.T_base_grasp[:3, 3])

    async def _tracked_target(self, now: float) -> HandoverTarget | None:
        """The target to act on in a tracking state, or None after holding/aborting as the rules say."""
        tgt, fresh = self._read_target(now)
        if now - self._last_valid_s > self.cfg.no_object_timeout_s:
            await self._fire(Trigger.ABORT, reason=self._no_pair_reason())
            return None
        if self._object_gone:
            await self._fire(Trigger.ABORT, reason=self._object_gone)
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
                await self._fire(Trigger.ABORT, reason=f"{problem}: {why}" if problem else why)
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
        # The perception results may have had a pair and failed later (no grasp clear of the hand,
        # every grasp outside the workspace box): say what the last one said.
        last = self._last_invalid_reason
        seen = f" (the last result: {last})" if last and not last.startswith("no hand-object pair") else ""
        return (f"no hand-object pair in every view with a valid triangulation for "
                f"{self.cfg.no_object_timeout_s:.0f} s{seen}")
