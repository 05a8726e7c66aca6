"""What the application sees of the arm and the gripper.

The state machine only says where to go and what to do with the gripper. The control thread behind
``Arm`` owns the robot connection, runs the trajectory generator at the controller's rate and
applies the safety envelope every cycle; nothing here blocks the caller for longer than a lock.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from core.types import Mat4, Points


class SafetyStatus(enum.Enum):
    NORMAL = "normal"
    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    FAULT = "fault"  # connection lost or controller fault: the control thread has stopped


@dataclass(frozen=True)
class ArmState:
    """A snapshot published by the control thread every cycle."""

    t_s: float
    T_base_tcp: Mat4  # measured
    T_base_cmd: Mat4  # last commanded (after the safety envelope)
    tcp_speed_mps: float
    settled: bool  # the trajectory has reached the current setpoint and the arm is at rest
    safety: SafetyStatus = SafetyStatus.NORMAL
    fault: str = ""  # one sentence for the operator when safety is FAULT
    speed_factor: float = 1.0  # the product of the active speed caps, 0..1
    joints_rad: NDArray[np.float64] | None = None
    # The robot's TCP force reading (N, base frame, not tared); None when it measures none.
    tcp_force_base_n: NDArray[np.float64] | None = None
    # The change of the vertical force (N) that tripped the force guard (``Arm.set_force_guard``)
    # and stopped the arm; None while no guard has tripped since it was armed.
    force_guard_n: float | None = None


@dataclass(frozen=True)
class SafetyEvent:
    """One intervention of the safety envelope (clamp, speed cap, watchdog stop, safety stop)."""

    t_s: float
    kind: str
    detail: str
    data: dict[str, float] = field(default_factory=dict)


class Arm(ABC):
    """The control thread and the robot behind it.

    ``start`` connects and starts the thread; ``close`` stops the arm first (decelerate, servo stop)
    and then disconnects; it is idempotent and safe to call from any exit path.
    """

    @abstractmethod
    def start(self) -> None:
        """Connect and start the control thread. Blocks until the first state is published.

        Raises ``core.errors.HardwareError`` with an operator sentence when it cannot connect.
        """

    @abstractmethod
    def set_target(
        self,
        T_base_tcp: Mat4,
        *,
        stamp_s: float,
        v_base_mps: NDArray[np.float64] | None = None,
        tracking: bool = False,
        near_hand_ok: bool = False,
        free_space: bool = False,
    ) -> Mat4:
        """Set the Cartesian setpoint the trajectory runs toward; returns the pose actually accepted.

        The pose is clamped into the workspace box (logged as a safety event). ``stamp_s`` is the
        time of the information behind it; with ``tracking`` the watchdog stops the arm when no
        fresher setpoint arrives within ``safety.setpoint_max_age_s``. ``near_hand_ok`` lifts the
        hand-zone stop for this setpoint (the grasp pose itself), not the speed cap. ``free_space``
        (a motion away from people: the carry, the way home; never a tracking one) may run at
        ``control.limits.free_space_speed_mps`` instead of ``max_speed_mps``; the hand zone's
        braking curve caps it near any hand as it caps every motion.
        Raises ``ValueError`` for a non-finite pose.
        """

    @abstractmethod
    def set_hand_points(self, points_base: Points | None, stamp_s: float) -> None:
        """Hand points (base frame) for the hand speed zone; ``None`` clears them."""

    @abstractmethod
    def set_speed_factor(self, factor: float) -> float:
        """The application's speed factor (0..1) on top of the envelope's caps: it can only slow
        the arm (above 1 counts as 1). Returns the factor in effect. Never blocks."""

    @abstractmethod
    def hold(self) -> None:
        """Decelerate to a stop within the limits and hold there (the setpoint becomes the stop pose)."""

    def set_force_guard(self, limit_n: float | None, tare_n: float = 0.0, *, below: bool = False) -> bool:
        """Arm (``limit_n``) or disarm (None) a guarded stop: once the vertical TCP force differs
        from ``tare_n`` by ``limit_n`` or more (with ``below``: by less than ``limit_n``, a push
        that has eased off), the control loop stops the arm where it is within that cycle and
        reports the change in ``ArmState.force_guard_n``. Never blocks. Returns False where the
        arm has no such guard (the caller then watches the force itself)."""
        return False

    @abstractmethod
    def state(self) -> ArmState:
        """The latest published state (never blocks on the robot)."""

    @abstractmethod
    def drain_events(self) -> list[SafetyEvent]:
        """Safety events since the last call, oldest first."""

    @abstractmethod
    def stats(self) -> dict[str, float]:
        """Cycle-time statistics: period p50/p99/max in ms, overruns, cycles."""

    @abstractmethod
    def close(self) -> None:
        """Stop the arm first, then stop the thread and disconnect. Idempotent; never raises."""


# A parallel gripper closed narrower than this holds nothing (the 2F-85's pads touch at about 0 mm).
MIN_HELD_WIDTH_M = 0.004


@dataclass(frozen=True)
class GripResult:
    """The outcome of one gripper move."""

    object_detected: bool
    width_m: float
    fault: str = ""


class Gripper(ABC):
    """A parallel gripper. Calls block until the move ends or ``timeout_s`` passes."""

    @abstractmethod
    def activate(self) -> None:
        """Activate (or check activation). Raises ``HardwareError`` on a fault or time-out."""

    @abstractmethod
    def open(self) -> GripResult:
        """Open fully. Blocks until the fingers stop. Raises ``HardwareError`` on a fault."""

    @abstractmethod
    def grasp(self) -> GripResult:
        """Close until the fingers stop on an object or at the closed position. Blocks."""

    @abstractmethod
    def width_m(self) -> float:
        """Current opening in metres."""

    @abstractmethod
    def close(self) -> None:
        """Release the connection. Idempotent; never raises."""
