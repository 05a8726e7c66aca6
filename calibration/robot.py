"""The robot as capture needs it: read the TCP pose (and joints) over RTDE, moveL for --auto.

``CaptureRobot`` is the interface; ``RtdeRobot`` implements it with ur-rtde, imported only when
constructed. ur-rtde's control calls return False instead of raising: every one is checked and a
refusal becomes a ``HardwareError`` with one sentence. Tests pass their own object.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from core.errors import HardwareError
from core.geometry import pose_distance, pose_from_vector, vector_from_pose
from core.types import Mat4

logger = logging.getLogger(__name__)

# RTDE safety modes in which the arm may move (1 normal, 2 reduced).
MOVABLE_SAFETY_MODES = (1, 2)
# After moveL returns, the measured TCP must be this close to the target.
ARRIVE_POSITION_M = 0.002
ARRIVE_ROTATION_RAD = np.deg2rad(0.5)
STOP_DECEL_MPS2 = 0.5

T = TypeVar("T")


class CaptureRobot(Protocol):
    def tcp_pose(self) -> Mat4:
        """The measured TCP pose in the base frame. Raises ``HardwareError``."""
        ...

    def joints(self) -> NDArray[np.float64] | None:
        """The measured joint angles (rad), or None when not known."""
        ...

    def controller_accepts(self, T_base_tcp: Mat4) -> bool | None:
        """The controller's own verdict on a target (IK solution and safety limits); None: unknown."""
        ...

    def move_linear(self, T_base_tcp: Mat4, speed_mps: float, accel_mps2: float) -> None:
        """moveL to the pose; blocks until the arm is there. Raises ``HardwareError``."""
        ...

    def close(self) -> None:
        ...


def _with_deadline(fn: Callable[[], T], timeout_s: float, what: str) -> T:
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["result"] = fn()
        except BaseException as exc:  # handed to the caller below
            box["error"] = exc

    th = threading.Thread(target=work, name="rtde-connect", daemon=True)
    th.start()
    th.join(timeout_s)
    if "error" in box:
        raise HardwareError(f"{what} failed ({box['error']}); check that the robot is on, robot.host is right and "
                            f"(e-Series) Remote Control is enabled") from None
    if "result" not in box:
        raise HardwareError(f"{what} did not answer within {timeout_s:g} s; check the network cable and robot.host")
    return box["result"]


def _no_control(host: str) -> Any:
    raise HardwareError("the robot was opened without the control interface")


class RtdeRobot:
    """A UR arm over ur-rtde. ``with_control`` opens the control interface too (for --auto)."""

    def __init__(self, host: str, *, with_control: bool, timeout_s: float = 5.0,
                 interfaces: tuple[Callable[[str], Any], Callable[[str], Any]] | None = None) -> None:
        """Connects (blocks up to ``timeout_s`` per interface). Raises ``HardwareError``.

        ``interfaces``: the (receive, control) constructors, ur-rtde's by default (tests pass fakes).
        """
        if interfaces is None:
            try:
                import rtde_receive
                if with_control:
                    import rtde_control
            except ImportError as exc:
                raise HardwareError(f"the ur-rtde package is not importable ({exc}); reinstall the project with make") from None
            interfaces = (rtde_receive.RTDEReceiveInterface,
                          rtde_control.RTDEControlInterface if with_control else _no_control)
        open_receive, open_control = interfaces
        self.host = host
        self._receive = _with_deadline(lambda: open_receive(host), timeout_s,
                                       f"connecting to the RTDE receive interface at {host}")
        self._control = None
        if with_control:
            self._control = _with_deadline(lambda: open_control(host), timeout_s,
                                           f"connecting to the RTDE control interface at {host}")

    def tcp_pose(self) -> Mat4:
        try:
            vec = list(self._receive.getActualTCPPose())
        except RuntimeError as exc:
            raise HardwareError(f"reading the TCP pose from {self.host} failed ({exc}); check the network cable") from None
        if len(vec) != 6 or not np.all(np.isfinite(vec)) or not self._receive.isConnected():
            raise HardwareError(f"the RTDE link to {self.host} returned no TCP pose; check the network cable")
        return pose_from_vector(vec)

    def joints(self) -> NDArray[np.float64] | None:
        q = list(self._receive.getActualQ())
        return np.asarray(q, np.float64) if len(q) == 6 else None

    def controller_accepts(self, T_base_tcp: Mat4) -> bool | None:
        if self._control is None:
            return None
        pose = [float(v) for v in vector_from_pose(T_base_tcp)]
        verdicts = []
        for name in ("getInverseKinematicsHasSolution", "isPoseWithinSafetyLimits"):
            fn = getattr(self._control, name, None)
            if fn is not None:
                verdicts.append(bool(fn(pose)))
        return all(verdicts) if verdicts else None

    def _safety_ok(self) -> None:
        mode = int(self._receive.getSafetyMode())
        if mode not in MOVABLE_SAFETY_MODES:
            raise HardwareError(f"the arm is not in normal safety mode (RTDE safety mode {mode}); clear the stop on the "
                                f"pendant and run again")

    def move_linear(self, T_base_tcp: Mat4, speed_mps: float, accel_mps2: float) -> None:
        if self._control is None:
            raise HardwareError("the robot was opened without the control interface; moving needs --auto")
        self._safety_ok()
        if not self._control.servoStop():
            raise HardwareError(f"the controller at {self.host} refused servoStop; is another program driving the arm?")
        pose = [float(v) for v in vector_from_pose(T_base_tcp)]
        if not self._control.moveL(pose, float(speed_mps), float(accel_mps2)):
            self._safety_ok()
            raise HardwareError(f"the controller refused moveL to {np.round(pose, 4).tolist()} (out of reach, a safety "
                                f"limit, or Remote Control off)")
        dp, dr = pose_distance(self.tcp_pose(), T_base_tcp)
        if dp > ARRIVE_POSITION_M or dr > ARRIVE_ROTATION_RAD:
            raise HardwareError(f"moveL returned but the arm is {1000 * dp:.1f} mm / {np.rad2deg(dr):.2f} deg from the "
                                f"target; check the pendant for a stop")

    def close(self) -> None:
        if self._control is not None:
            try:
                self._control.stopL(STOP_DECEL_MPS2)  # returns None (ur-rtde 1.6): nothing to check
                self._control.stopScript()
                self._control.disconnect()
            except RuntimeError as exc:
                logger.warning("closing the RTDE control interface failed: %s", exc)
        try:
            self._receive.disconnect()
        except RuntimeError as exc:
            logger.warning("closing the RTDE receive interface failed: %s", exc)
