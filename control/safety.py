"""The safety envelope as pure functions, applied by the control thread every cycle.

Every function here only ever lowers a speed or moves a point inward: the layers above can ask
for less, never for more than the config allows.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.interface import SafetyEvent
from core.types import Points

# Direction-proportional per-axis limits never go below this fraction of the cap, so an axis the
# path barely uses can still correct noise; it lets the speed norm exceed the cap by at most
# sqrt(1 + 3 * 0.1^2) - 1 = 1.5 %.
AXIS_FLOOR_FRACTION = 0.1


def clamp_to_box(
    p_m: NDArray[np.float64], min_m: Iterable[float], max_m: Iterable[float]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The point clamped into the axis-aligned box, and which axes were clamped."""
    lo = np.asarray(list(min_m), dtype=np.float64)
    hi = np.asarray(list(max_m), dtype=np.float64)
    p = np.asarray(p_m, dtype=np.float64).reshape(3)
    out = np.clip(p, lo, hi)
    return out, out != p


def nearest_distance_m(p_m: NDArray[np.float64], points: Points | None) -> float:
    """Distance from ``p_m`` to the nearest of ``points``; ``inf`` when there are none."""
    if points is None or len(points) == 0:
        return math.inf
    d = np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.asarray(p_m, dtype=np.float64).reshape(1, 3)
    return float(np.sqrt(np.min(np.einsum("ij,ij->i", d, d))))


def stopping_distance_m(speed_mps: float, decel_mps2: float, jerk_mps3: float) -> float:
    """Distance to stop from ``speed_mps`` with a jerk-limited deceleration (a small upper bound).

    v^2 / 2a for the constant-deceleration part plus v a / 2j for the jerk ramp at its start.
    """
    v = abs(speed_mps)
    return v * v / (2.0 * decel_mps2) + v * decel_mps2 / (2.0 * jerk_mps3)


def hand_speed_cap_mps(
    distance_m: float,
    *,
    max_speed_mps: float,
    slow_zone_m: float,
    slow_speed_mps: float,
    stop_m: float,
    near_hand_ok: bool = False,
    near_hand_speed_mps: float = 0.0,
    brake_decel_mps2: float | None = None,
    gain_mps: float = 0.0,
) -> float:
    """TCP speed cap at ``distance_m`` from the nearest hand point.

    Inside ``slow_zone_m`` the cap falls from ``slow_speed_mps`` at the zone's edge to zero at
    ``stop_m`` as a constant-deceleration braking curve, ``v = edge * sqrt((d - stop) / (zone - stop))``:
    from anywhere in the zone the arm can stop before ``stop_m`` braking at
    ``edge^2 / (2 (zone - stop))`` (0.31 m/s^2 with the defaults). A linear fall would also stop
    it, but approaches ``stop_m`` asymptotically, so the last centimetres to a grasp took seconds.
    Outside it is ``max_speed_mps``, or with ``brake_decel_mps2`` the speed from which braking at
    that deceleration reaches ``slow_speed_mps`` at the zone's edge (so the arm arrives at the zone
    already slow). ``gain_mps``, the speed the arm still gains before it can slow, comes off the
    curve's speed, so that the speed it reaches meets the curve; where ``max_speed_mps`` is the
    lower, it takes nothing. With ``near_hand_ok`` (the grasp pose itself) the cap does not fall
    below ``near_hand_speed_mps``.
    """
    edge = min(slow_speed_mps, max_speed_mps)
    if distance_m >= slow_zone_m:
        if brake_decel_mps2 is None:
            return max_speed_mps
        curve = math.sqrt(edge * edge + 2.0 * brake_decel_mps2 * (distance_m - slow_zone_m))
    elif slow_zone_m <= stop_m:
        curve = 0.0
    else:
        curve = min(edge, edge * math.sqrt(max(0.0, distance_m - stop_m) / (slow_zone_m - stop_m)))
    cap = max(0.0, min(max_speed_mps, curve - gain_mps))
    if near_hand_ok:
        cap = max(cap, min(near_hand_speed_mps, edge))
    return cap


def combine_speed_factors(*factors: float) -> float:
    """The product of speed factors, each first clipped to [0, 1]: a layer can only slow the arm."""
    out = 1.0
    for f in factors:
        if not math.isfinite(f):
            return 0.0
        out *= min(1.0, max(0.0, f))
    return out


def axis_limits(direction: NDArray[np.float64], cap: float, floor_fraction: float = AXIS_FLOOR_FRACTION) -> list[float]:
    """Per-axis limits whose vector norm along ``direction`` equals ``cap``.

    A per-axis limit of ``cap`` on each of x, y, z would allow sqrt(3) x cap on a diagonal; scaling
    each axis by the direction's component keeps a straight-line move at the cap itself.
    """
    n = float(np.linalg.norm(direction))
    if n < 1e-12:
        return [cap / math.sqrt(3.0)] * 3
    u = np.abs(direction) / n
    return [cap * max(float(c), floor_fraction) for c in u]


def tracking_axis_limits(v_ref_mps: NDArray[np.float64], cap: float) -> list[float]:
    """Per-axis limits around a moving target's velocity: ``|v_ref_i| + m`` on every axis, with the
    margin ``m`` chosen so that even the box's corner has speed ``cap``.

    The direction-proportional limits of ``axis_limits`` starve the axes a curving target is about
    to need; this box keeps ``m`` of correction authority on every axis and still bounds the
    speed norm by ``cap``. ``|v_ref|`` must be below ``cap``.
    """
    v = np.abs(np.asarray(v_ref_mps, dtype=np.float64).reshape(3))
    v2 = float(v @ v)
    if v2 >= cap * cap:
        raise ValueError(f"target speed {math.sqrt(v2):.3f} m/s must be below the cap {cap:.3f} m/s")
    s1 = float(v.sum())
    # Solve sum_i (v_i + m)^2 = cap^2 for m > 0: 3 m^2 + 2 s1 m + (v2 - cap^2) = 0.
    m = (-2.0 * s1 + math.sqrt(4.0 * s1 * s1 - 12.0 * (v2 - cap * cap))) / 6.0
    return (v + m).tolist()


@dataclass
class _Slot:
    last_s: float = -math.inf
    suppressed: int = 0


class EventLog:
    """Safety events with a per-key rate limit: a repeated intervention is reported once per interval.

    Thread-safe; the control thread adds, the application drains. The number of suppressed
    repeats rides along in the next reported event's data as ``repeats``.
    """

    def __init__(self, repeat_s: float, clock: Callable[[], float], max_events: int = 10_000) -> None:
        self._repeat_s = repeat_s
        self._clock = clock
        self._max = max_events
        self._slots: dict[str, _Slot] = {}
        self._events: list[SafetyEvent] = []
        self._lock = threading.Lock()

    def add(self, kind: str, detail: str, data: dict[str, float] | None = None, *, key: str | None = None, always: bool = False) -> bool:
        """Record an event unless one with the same key was reported within the interval.

        ``key`` defaults to ``kind``; ``always`` bypasses the limit (state changes such as a stop).
        Returns whether it was recorded.
        """
        now = self._clock()
        k = key or kind
        with self._lock:
            slot = self._slots.setdefault(k, _Slot())
            if not always and now - slot.last_s < self._repeat_s:
                slot.suppressed += 1
                return False
            payload = dict(data or {})
            if slot.suppressed:
                payload["repeats"] = float(slot.suppressed)
            slot.last_s, slot.suppressed = now, 0
            if len(self._events) >= self._max:
                # The consumer stopped draining; keep the newest so the run record shows the end.
                del self._events[0]
            self._events.append(SafetyEvent(t_s=now, kind=kind, detail=detail, data=payload))
            return True

    def reset(self, key: str) -> None:
        """Forget the rate limit of one key (a new setpoint is a new clamp worth reporting)."""
        with self._lock:
            self._slots.pop(key, None)

    def drain(self) -> list[SafetyEvent]:
        with self._lock:
            out, self._events = self._events, []
        return out
