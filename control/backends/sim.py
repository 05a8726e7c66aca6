"""A kinematic UR5 / UR5e: servo pose -> nearest IK branch -> joint-speed-limited step -> FK.

This is a real backend (the embedded simulator and the MuJoCo scene drive it), not a test fake.
It also simulates the controller's safety reports (``trigger_safety``) and a lost link
(``drop_connection``) so the scene can exercise those paths.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from control.backends.base import RobotBackend, RobotSample
from core.errors import HardwareError
from control.interface import SafetyEvent, SafetyStatus
from control.kinematics import fk, ik_nearest
from control.timing import PeriodicSleeper
from core.types import Mat4

logger = logging.getLogger(__name__)


class SimRobotBackend(RobotBackend):
    """Kinematic arm at a fixed servo rate on a real-time clock."""

    def __init__(
        self,
        *,
        model: str,
        tcp_offset_m: float,
        rate_hz: float,
        start_joints_rad: Sequence[float],
        max_joint_speed_rps: float,
        clock: Callable[[], float] = time.monotonic,
        spin_s: float = 0.001,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if max_joint_speed_rps <= 0:
            raise ValueError(f"max_joint_speed_rps must be positive, got {max_joint_speed_rps}")
        self.model = model
        self.tcp_offset_m = tcp_offset_m
        self.period_s = 1.0 / rate_hz
        self.name = f"SimRobotBackend({model}, {rate_hz:g} Hz)"
        self._q = np.asarray(start_joints_rad, dtype=np.float64).reshape(6).copy()
        self._max_step_rad = max_joint_speed_rps * self.period_s
        self._clock = clock
        self._sleeper = PeriodicSleeper(self.period_s, clock=clock, spin_s=spin_s)
        self._connected = False
        self._lost = False
        self._safety = SafetyStatus.NORMAL
        self._safety_detail = ""
        self._events: list[SafetyEvent] = []
        self._unreachable = False

    # -- simulated controller events (for the scene and fault-injection tests) --------------
    def trigger_safety(self, status: SafetyStatus, detail: str = "") -> None:
        """Report a safety stop from the next cycle on; ``NORMAL`` clears it."""
        self._safety = status
        self._safety_detail = detail or (
            "" if status is SafetyStatus.NORMAL else f"The simulated controller reports {status.value}."
        )

    def drop_connection(self) -> None:
        """Make the next read fail as a lost link would."""
        self._lost = True

    @property
    def joints_rad(self) -> NDArray[np.float64]:
        return self._q.copy()

    # -- RobotBackend -------------------------------------------------------------------------
    def connect(self) -> None:
        self._connected = True
        self._lost = False
        logger.info("%s connected (simulated)", self.name)

    # -- the joints: hooks a simulator with its own arm (the MuJoCo cell) overrides -------------
    def _joints(self) -> NDArray[np.float64]:
        return self._q.copy()

    def _command_joints(self, q_goal: NDArray[np.float64]) -> None:
        """Move toward ``q_goal`` this cycle, every joint within the joint speed."""
        dq = q_goal - self._q
        biggest = float(np.max(np.abs(dq)))
        if biggest > self._max_step_rad:
            # Scale the whole step so every joint keeps its share of the motion.
            dq *= self._max_step_rad / biggest
        self._q = self._q + dq

    def _stand_still(self) -> None:
        """Keep the present joints (the kinematic arm does so by itself)."""

    def _tcp_force(self) -> NDArray[np.float64] | None:
        """The kinematic arm touches nothing and measures no force."""
        return None

    def read(self) -> RobotSample:
        if self._lost or not self._connected:
            raise HardwareError("The simulated robot link was dropped: restart the run.")
        q = self._joints()
        return RobotSample(
            T_base_tcp=fk(q, self.model, self.tcp_offset_m),
            joints_rad=q,
            safety=self._safety,
            safety_detail=self._safety_detail,
            tcp_force_base_n=self._tcp_force(),
        )

    def servo(self, T_base_tcp: Mat4) -> bool:
        if self._safety is not SafetyStatus.NORMAL or self._lost:
            # A stopped controller drops servo commands, as the real one does.
            return False
        q_goal = ik_nearest(T_base_tcp, self._joints(), self.model, self.tcp_offset_m)
        if q_goal is None:
            if not self._unreachable:
                self._events.append(
                    SafetyEvent(
                        t_s=self._clock(),
                        kind="unreachable",
                        detail="servo target out of reach; the simulated arm keeps its last pose",
                        data={"x": float(T_base_tcp[0, 3]), "y": float(T_base_tcp[1, 3]), "z": float(T_base_tcp[2, 3])},
                    )
                )
            self._unreachable = True
            self._stand_still()
            return True
        self._unreachable = False
        self._command_joints(q_goal)
        return True

    def servo_stop(self) -> bool:
        self._stand_still()
        return True

    def begin_cycle(self) -> None:
        pass

    def end_cycle(self) -> None:
        self._sleeper.wait()

    def recover(self) -> None:
        if self._safety is not SafetyStatus.NORMAL:
            raise HardwareError(self._safety_detail or "The simulated controller is still stopped.")

    def drain_events(self) -> list[SafetyEvent]:
        out, self._events = self._events, []
        return out

    def disconnect(self) -> None:
        self._connected = False
