"""The low-level robot interface the control thread drives, one cycle at a time.

Only the control thread calls a backend after ``connect``; backends need no locking of their own.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.interface import SafetyEvent, SafetyStatus
from core.types import Mat4


@dataclass(frozen=True)
class RobotSample:
    """What the robot reports in one cycle."""

    T_base_tcp: Mat4
    joints_rad: NDArray[np.float64]
    safety: SafetyStatus = SafetyStatus.NORMAL
    # One operator sentence when safety is not NORMAL (what stopped it and how to recover).
    safety_detail: str = ""
    # The controller's own TCP speed when it reports one; else the control thread differentiates.
    tcp_speed_mps: float | None = None
    # The force (N, base frame) from outside on the tool and what it holds, when the robot measures
    # one (the UR's TCP force; the sim's contacts); None when it does not. Not tared: gravity and
    # sensor offset are in it, so a user compares it with a reading taken just before.
    tcp_force_base_n: NDArray[np.float64] | None = None


class RobotBackend(ABC):
    """A robot connection. ``connect`` blocks up to the configured time-out; the rest is per cycle."""

    #: seconds between cycles (the controller's servo period)
    period_s: float
    #: a name for logs, e.g. ``URRtdeBackend(192.168.1.10)``
    name: str

    @abstractmethod
    def connect(self) -> None:
        """Open the connection. Raises ``HardwareError`` with an operator sentence on failure."""

    @abstractmethod
    def read(self) -> RobotSample:
        """The latest state. Raises ``HardwareError`` when the connection is lost."""

    @abstractmethod
    def servo(self, T_base_tcp: Mat4) -> bool:
        """Send one servo target for this cycle; False when the controller rejected it."""

    @abstractmethod
    def servo_stop(self) -> bool:
        """Leave servo mode, decelerating; False when the controller rejected it. Never raises."""

    @abstractmethod
    def begin_cycle(self) -> None:
        """Mark the start of a cycle (``initPeriod`` on the real arm)."""

    @abstractmethod
    def end_cycle(self) -> None:
        """Block until the end of the current period."""

    def recover(self) -> None:
        """Make the backend ready to servo again after a protective stop was cleared.

        Raises ``HardwareError`` when it cannot.
        """

    def drain_events(self) -> list[SafetyEvent]:
        """Interventions the backend made itself (e.g. an unreachable pose in the simulator)."""
        return []

    @abstractmethod
    def disconnect(self) -> None:
        """Close the connection. Idempotent; never raises."""
