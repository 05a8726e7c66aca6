"""Motions as values: what the state machine hands the control thread in one call (``Arm.move``).

A ``Motion`` is immutable: the target pose and everything that says how to get there (tracking or
not, free space or toward a person, near-hand permission, the speed factor) and when to stop short
of it (``StopCondition``). The control thread evaluates a motion's stop condition on every cycle,
at its own rate; when it fires, the arm holds at the measured pose and ``ArmState.stopped_by``
reports it (``StopReport``) until the next motion or hold.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.types import Mat4


def vertical_push_n(tcp_force_base_n: NDArray[np.float64] | None, tare_n: float) -> float | None:
    """How far (N) the vertical TCP force has moved from ``tare_n``; None without a reading. The
    size of the change, not its sign: controllers differ on whether they report the force on the
    tool or the force the tool exerts."""
    return abs(float(tcp_force_base_n[2]) - tare_n) if tcp_force_base_n is not None else None


class StopKind(enum.Enum):
    """What a stop condition watches: the change of the vertical TCP force (N) from a tare reading."""

    FORCE_ABOVE = "force_above"  # the push reached the limit (the table pushing back)
    FORCE_BELOW = "force_below"  # the push fell below the limit (a press that has eased off)


@dataclass(frozen=True)
class StopCondition:
    """Stop the motion when the vertical TCP force has changed from ``tare_n`` by ``limit_n`` or
    more (``FORCE_ABOVE``) or by less than ``limit_n`` (``FORCE_BELOW``).

    The size of the change counts, not its sign: controllers differ on whether they report the
    force on the tool or the force the tool exerts. What happens when it fires is always the same:
    the arm holds at the measured pose within that cycle and the arm's state reports it.
    """

    kind: StopKind
    limit_n: float
    tare_n: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.limit_n) and self.limit_n > 0 and math.isfinite(self.tare_n)):
            raise ValueError(f"a stop condition needs a positive finite limit and a finite tare, "
                             f"got {self.limit_n}, {self.tare_n}")

    @classmethod
    def force_above(cls, limit_n: float, tare_n: float = 0.0) -> StopCondition:
        """Stop once the push (|F_z - tare_n|) reaches ``limit_n`` newtons."""
        return cls(StopKind.FORCE_ABOVE, float(limit_n), float(tare_n))

    @classmethod
    def force_below(cls, limit_n: float, tare_n: float = 0.0) -> StopCondition:
        """Stop once the push (|F_z - tare_n|) is less than ``limit_n`` newtons."""
        return cls(StopKind.FORCE_BELOW, float(limit_n), float(tare_n))

    def check(self, tcp_force_base_n: NDArray[np.float64] | None) -> float | None:
        """The push (N) when the condition holds for this force reading, else None (also without
        a reading: an arm that measures no force never stops on one)."""
        push_n = vertical_push_n(tcp_force_base_n, self.tare_n)
        if push_n is None:
            return None
        reached = push_n >= self.limit_n
        return push_n if reached == (self.kind is StopKind.FORCE_ABOVE) else None


@dataclass(frozen=True)
class StopReport:
    """A stop condition that fired: which one, the push (N) it measured, and when (the arm's clock)."""

    condition: StopCondition
    push_n: float
    t_s: float


@dataclass(frozen=True)
class Motion:
    """One motion toward ``T_base_tcp`` (base frame), handed to the control thread whole.

    ``stamp_s`` is the time of the information behind the target (the arm's clock). ``tracking``:
    a moving target, refreshed by a newer motion each tick; the watchdog stops it when none comes
    within ``safety.setpoint_max_age_s``. ``v_base_mps``: the target's velocity (m/s, base frame),
    for tracking. ``near_hand_ok`` lifts the hand-zone stop (the grasp pose itself), not the speed
    cap; with ``tracking`` it is the grasp approach, which gets onto the target's approach axis (its
    z) before it goes in (``control.trajectory.CartesianTrajectory.plan``). ``free_space`` (away
    from people: the carry, the way home; never a tracking motion) may run at
    ``control.limits.free_space_speed_mps``. ``speed_factor`` (0..1, above 1 counts as 1)
    multiplies the envelope's caps, so it can only slow the arm; it belongs to this motion alone.
    ``stop`` ends the motion early (see ``StopCondition``).

    Raises ``ValueError`` for a non-finite pose, stamp, velocity or speed factor.
    """

    T_base_tcp: Mat4
    stamp_s: float
    v_base_mps: NDArray[np.float64] | None = None
    tracking: bool = False
    near_hand_ok: bool = False
    free_space: bool = False
    speed_factor: float = 1.0
    stop: StopCondition | None = None

    def __post_init__(self) -> None:
        T = np.array(self.T_base_tcp, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"a motion needs a finite 4x4 pose, got shape {T.shape}")
        if not math.isfinite(self.stamp_s):
            raise ValueError(f"stamp_s must be finite, got {self.stamp_s}")
        if not (math.isfinite(self.speed_factor) and self.speed_factor >= 0.0):
            raise ValueError(f"speed_factor must be a finite factor >= 0, got {self.speed_factor}")
        T.flags.writeable = False  # a value: nobody changes the pose after handing it on
        object.__setattr__(self, "T_base_tcp", T)
        if self.v_base_mps is not None:
            v = np.array(self.v_base_mps, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"v_base_mps must be finite, got {v}")
            v.flags.writeable = False
            object.__setattr__(self, "v_base_mps", v)
