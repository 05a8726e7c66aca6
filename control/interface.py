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

from control.motion import Motion, StopReport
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
    # The stop condition of the present motion that fired and stopped the arm (``Motion.stop``);
    # None while none has fired since the last ``move`` or ``hold``.
    stopped_by: StopReport | None = None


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
    def move(self, motion: Motion) -> Mat4:
        """Hand the control thread its next motion (it replaces the one before); returns the pose
        actually accepted. Never blocks for longer than a short lock.

        The pose is clamped into the workspace box (logged as a safety event). The motion's stop
        condition, if any, is checked by the control loop every cycle; when it fires the arm holds
        at the measured pose and ``ArmState.stopped_by`` says so. An arm without a force reading
        never fires a force condition (the caller sees ``tcp_force_base_n`` is None), and an arm
        that does not evaluate stop conditions at all never reports one: the state machine keeps
        its own check at its tick rate as the fallback for both.
        """

    @abstractmethod
    def set_hand_points(self, points_base: Points | None, stamp_s: float) -> None:
        """Hand points (base frame) for the hand speed zone; ``None`` clears them."""

    @abstractmethod
    def hold(self) -> None:
        """Decelerate to a stop within the limits and hold there (the present motion ends)."""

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

    def closing_speed_mps(self) -> float | None:
        """How fast the opening shrinks while the fingers close freely (m/s), from the
        configuration; None when unknown. Never blocks."""
        return None

    @abstractmethod
    def close(self) -> None:
        """Release the connection. Idempotent; never raises."""
