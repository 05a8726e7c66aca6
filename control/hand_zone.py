"""The hand zone of the control thread: the TCP speed cap that follows from the hand's distance.

Pure computation on the control thread's own values (no lock, no robot): ``HandZone.cap_mps`` is
called once per cycle by ``control.servo.ServoArm`` with the commanded motion and the newest hand
points, and reports what it did through the arm's ``EventLog``. The distance it brakes on is the
one left once the hand's own approach is taken off (speed and separation monitoring, ISO/TS 15066:
the separation shrinks by the person's speed too, over the time the arm needs to stop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.config import MotionLimits, SafetyConfig
from control.safety import EventLog, hand_speed_cap_mps, nearest_distance_m
from core.types import Points

# Nearer than this to a still target the direction of the remaining move is left as it was.
DIRECTION_MIN_M = 0.002
# Retreat from the hand: the first this-many metres of the way to the setpoint are checked, and the
# move counts as a retreat when they open the distance to the hand by at least RETREAT_MIN_GAIN of
# their length (a move that slides along the hand gains nothing and stays capped).
RETREAT_PROBE_M = 0.05
RETREAT_MIN_GAIN = 0.5


@dataclass(frozen=True)
class HandPoints:
    """The newest hand points (base frame) and the time they were seen."""

    points_base: Points
    stamp_s: float


def is_retreat(p_cmd: NDArray[np.float64], p_target: NDArray[np.float64], d_now_m: float, hand_points: Points,
               min_gain: float = RETREAT_MIN_GAIN) -> bool:
    """Whether the way to ``p_target`` starts by opening the distance to the hand by at least
    ``min_gain`` of the way gone (0: it does not close on the hand; the distance from a point to
    a straight line only grows past its nearest point, so neither does the rest of the way)."""
    to_go = p_target - p_cmd
    n = float(np.linalg.norm(to_go))
    if n < DIRECTION_MIN_M:
        return False
    step = to_go / n * min(n, RETREAT_PROBE_M)
    for frac in (0.5, 1.0):  # both halves of the probe must gain distance
        if nearest_distance_m(p_cmd + frac * step, hand_points) < d_now_m + min_gain * frac * float(np.linalg.norm(step)):
            return False
    return True


class HandZone:
    """The speed cap near a hand, for one arm (its limits, its safety section, its cycle)."""

    def __init__(self, limits: MotionLimits, safety_cfg: SafetyConfig, dt_s: float, events: EventLog) -> None:
        self._lim = limits
        self._scfg = safety_cfg
        self.dt_s = dt_s
        self._events = events
        self._last_hand: HandPoints | None = None
        # How fast (m/s, >= 0) the hand came toward the arm between its last two point sets.
        self.hand_approach_mps = 0.0

    def _update_approach(self, hand: HandPoints, p_m: NDArray[np.float64], d_m: float) -> None:
        """On a new hand point set (``d_m``: its distance from ``p_m``): the rate at which the
        hand's nearest surface came toward the point ``p_m`` since the set before, both distances
        from the same point so that the arm's own motion drops out. Clipped to [0,
        ``hand_max_speed_mps``]: a receding hand gives no room (it may turn), and a jump of a
        rebuilt hand surface is not a hand faster than a person's."""
        prev = self._last_hand
        if prev is hand:
            return
        self._last_hand = hand
        if prev is None or hand.stamp_s <= prev.stamp_s:
            return
        rate = (nearest_distance_m(p_m, prev.points_base) - d_m) / (hand.stamp_s - prev.stamp_s)
        self.hand_approach_mps = min(max(0.0, rate), self._scfg.hand_max_speed_mps) if np.isfinite(rate) else 0.0

    def reaction_time_s(self, v_mps: NDArray[np.float64], a_mps2: NDArray[np.float64]) -> float:
        """Time (s) before a full deceleration takes hold from the commanded motion: the jerk ramp
        from the present acceleration along the motion to full deceleration, plus two cycles (one
        to see, one to act). From full acceleration that is 2 a / j + 2 cycles (0.18 s with the
        defaults); an arm cruising at the zone's cap needs about half of it."""
        lim = self._lim
        speed = float(np.linalg.norm(v_mps))
        a_along = float(np.dot(a_mps2, v_mps)) / speed if speed > 1e-9 else float(np.linalg.norm(a_mps2))
        a_along = min(max(a_along, -lim.max_accel_mps2), lim.max_accel_mps2)
        return (lim.max_accel_mps2 + a_along) / lim.max_jerk_mps3 + 2.0 * self.dt_s

    def ramp_out_gain_mps(self, v_mps: NDArray[np.float64], a_mps2: NDArray[np.float64]) -> float:
        """Speed (m/s, >= 0) the motion gains before it can start to slow: Ruckig's limits are
        per axis, and an axis accelerating in its direction of motion goes on speeding up by
        a_i^2 / 2 j while its acceleration ramps out. On a diagonal at full acceleration that is
        sqrt(3) a^2 / 2 j (0.18 m/s with the defaults), added to the speed the arm had when the
        hand zone first asked it to slow."""
        a = np.asarray(a_mps2, dtype=np.float64)
        v = np.asarray(v_mps, dtype=np.float64)
        g = np.where(a * v >= 0.0, a * np.abs(a) / (2.0 * self._lim.max_jerk_mps3), 0.0)
        return max(0.0, float(np.linalg.norm(v + g)) - float(np.linalg.norm(v)))

    def cap_mps(
        self,
        hand: HandPoints | None,
        *,
        p_cmd: NDArray[np.float64],
        v_cmd: NDArray[np.float64],
        a_cmd: NDArray[np.float64],
        p_target: NDArray[np.float64] | None,
        near_hand_ok: bool,
        top_mps: float,
        now_s: float,
    ) -> float:
        """The TCP speed cap (m/s, at most ``top_mps``) for the commanded motion at ``p_cmd``.

        Distance from the commanded TCP, less the way it goes before a deceleration can start
        (``reaction_time_s``, at the speed it reaches meanwhile: ``ramp_out_gain_mps``) and less
        the way the hand comes toward it (``hand_approach_mps``) from when its points were seen
        until the arm could have stopped at ``max_accel_mps2``. Outside the zone the cap is the
        speed that can still brake to the zone's speed at its edge (at ``hand_brake_decel_mps2``;
        a move receding from the hand, at the arm's own ``max_accel_mps2``), less the speed the
        arm still gains before it slows. The motion's own top speed is the ceiling. ``p_target``
        is the motion's target (None while braking): a move away from the hand keeps the zone's
        speed.
        """
        if hand is None:
            return top_mps
        scfg = self._scfg
        d = nearest_distance_m(p_cmd, hand.points_base)
        self._update_approach(hand, p_cmd, d)
        gain_mps = self.ramp_out_gain_mps(v_cmd, a_cmd)
        # The fastest the arm goes before a deceleration takes hold: the way it covers meanwhile,
        # and the speed the braking curve must hold, are from this, not from the present speed.
        # Without the gain a hand seen ahead of a carry accelerating on a diagonal, where the
        # curve allowed its present speed, was met inside the zone at 0.32 m/s against 0.25.
        speed = float(np.linalg.norm(v_cmd)) + gain_mps
        t_react_s = self.reaction_time_s(v_cmd, a_cmd)
        age_s = now_s - hand.stamp_s
        # The hand seen age_s ago has come on since, and keeps coming while the arm reacts and
        # brakes: without this a hand reaching in at 0.4 m/s met an arm still heading for the
        # standoff at 0.37 m/s, and the pad came within 9 mm of a finger (bench seed 0, trial 8).
        hand_way_m = self.hand_approach_mps * (max(0.0, age_s) + t_react_s + speed / self._lim.max_accel_mps2)
        d_eff = d - speed * t_react_s - hand_way_m
        cap = hand_speed_cap_mps(
            d_eff,
            max_speed_mps=top_mps,
            slow_zone_m=scfg.hand_slow_zone_m,
            slow_speed_mps=scfg.hand_slow_speed_mps,
            stop_m=scfg.hand_stop_m,
            near_hand_ok=near_hand_ok,
            near_hand_speed_mps=scfg.near_hand_speed_mps,
            brake_decel_mps2=scfg.hand_brake_decel_mps2,
            gain_mps=gain_mps,
        )
        if p_target is not None and d_eff >= scfg.hand_slow_zone_m and cap < top_mps and \
                is_retreat(p_cmd, p_target, d, hand.points_base, min_gain=0.0):
            # Outside the zone, on a way that does not close on the hand: the cap is the speed from
            # which the arm can still brake to the zone's speed at the zone's edge at its own
            # deceleration limit (after the reaction allowance), not at the gentler
            # hand_brake_decel_mps2 kept for the motions toward the hand. Should the motion turn
            # toward the hand, that guarantee still holds; the gentler curve takes over again from
            # the next cycle. Without this the carry to the table, sideways and away from the
            # person, ran at 0.6-0.8 m/s with their hand 0.35-0.6 m from it.
            recede_cap = hand_speed_cap_mps(
                d_eff, max_speed_mps=top_mps, slow_zone_m=scfg.hand_slow_zone_m, slow_speed_mps=scfg.hand_slow_speed_mps,
                stop_m=scfg.hand_stop_m, brake_decel_mps2=self._lim.max_accel_mps2, gain_mps=gain_mps)
            if recede_cap > cap:
                cap = recede_cap
                self._events.add("hand_receding", f"not closing on the hand: up to {cap:.3f} m/s, {d:.3f} m from it",
                                 {"cap_mps": cap, "distance_m": d})
        if p_target is not None and cap < scfg.hand_slow_speed_mps and is_retreat(p_cmd, p_target, d, hand.points_base):
            # Moving away from the hand is always allowed at the zone's speed: a person who
            # steps into the arm must never pin it in place next to their hand.
            cap = min(scfg.hand_slow_speed_mps, top_mps)
            self._events.add("hand_retreat", f"retreating from the hand at up to {cap:.3f} m/s, {d:.3f} m from it",
                             {"cap_mps": cap, "distance_m": d})
        if age_s > scfg.hand_points_max_age_s:
            # Old points say where the hand was, not where it is: it may have followed the
            # arm. Nowhere faster than the zone's speed until the hand is seen again (the
            # braking curve near the old points still applies).
            cap = min(cap, scfg.hand_slow_speed_mps)
            self._events.add(
                "hand_points_stale",
                f"hand points are {age_s:.2f} s old; the arm moves at most at the hand zone's "
                f"speed ({scfg.hand_slow_speed_mps:.2f} m/s) until the hand is seen again",
                {"age_s": age_s, "cap_mps": cap},
            )
        elif cap < top_mps:
            self._events.add("hand_speed_cap", f"TCP speed capped to {cap:.3f} m/s, {d:.3f} m from the hand"
                             + (f" coming at {self.hand_approach_mps:.2f} m/s" if self.hand_approach_mps > 0 else ""),
                             {"cap_mps": cap, "distance_m": d, "hand_approach_mps": self.hand_approach_mps})
        return cap
