"""Stand-ins for ur-rtde's RTDEControlInterface / RTDEReceiveInterface, checked against the real ones.

Every public method of ``FakeControl`` / ``FakeReceive`` must exist on the real class of the
installed wheel, and every call goes through ``tests.control.rtde_signatures``: a call the real
pybind11 binding would reject (missing method, wrong arity, wrong keyword, wrong type) raises the
same ``TypeError`` here, and a fake returning anything but the documented type fails the test.
Value checks the real C++ does before it talks to the robot (``verifyValueIsWithin``: servoL's
speed, acceleration, lookahead and gain; moveL's speed and acceleration) raise ``ValueError``,
as pybind11 translates ``std::range_error``.

The fake arm: servoL poses are followed at once. moveL is a timed motion at the commanded speed
(``FakeRobot.time_scale`` shortens it for tests); it blocks like the real synchronous moveL and
can be refused the way a controller refuses it (False, not an exception): a pose out of reach
stops the script without moving, a protective stop part-way (``stop_after_m``) leaves the arm
where it was. Switches reproduce the other traps: False returns, emergency stop, a lost link, a
stopped script.
"""

from __future__ import annotations

import datetime
import functools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rtde_control
import rtde_receive

from tests.control.rtde_signatures import check_call, check_return

REAL_CONTROL = rtde_control.RTDEControlInterface
REAL_RECEIVE = rtde_receive.RTDEReceiveInterface

# ur-rtde's rtde_control_interface.h: the ranges verifyValueIsWithin enforces.
SERVO_SPEED_RANGE = (0.0, 3.14)
SERVO_ACCEL_RANGE = (0.0, 40.0)
LOOKAHEAD_RANGE = (0.03, 0.2)
GAIN_RANGE = (100.0, 2000.0)
TOOL_SPEED_RANGE = (0.0, 3.0)
TOOL_ACCEL_RANGE = (0.0, 150.0)


def _within(value: float, lo: float, hi: float) -> None:
    if math.isnan(value):
        raise ValueError("The value is considered NaN")
    if not lo <= value <= hi:
        raise ValueError(f"The value is not within [{lo:g};{hi:g}]")


@dataclass
class FakeRobot:
    pose: list[float] = field(default_factory=lambda: [0.35, 0.1, 0.25, 3.14159, 0.0, 0.0])
    q: list[float] = field(default_factory=lambda: [3.14, -1.9, 1.9, -1.57, -1.57, 0.0])
    tcp_force: list[float] = field(default_factory=lambda: [0.0] * 6)  # base frame, N and N m
    connected: bool = True
    protective: bool = False
    emergency: bool = False
    safety_mode: int = 1
    servo_ok: bool = True
    servo_stop_ok: bool = True
    tcp_ok: bool = True
    program_running: bool = True
    reupload_ok: bool = True
    watchdog_ok: bool = True
    period_s: float = 0.008
    # moveL: real seconds per simulated second; the base-frame reach (m) beyond which IK fails;
    # a protective stop after this many metres of the current move (None: never).
    time_scale: float = 0.05
    reach_m: float = 0.85
    stop_after_m: float | None = None
    stop_in_move: int | None = None  # a protective stop 2 cm into this move (0: the first moveL)
    arrive_short_m: float = 0.0  # moveL reports success this far short of the target (a tracking fault)
    # Inverse kinematics (pose, q_near) -> q or None; when set, moveL needs a solution and keeps q with it.
    ik: Callable[[list[float], list[float]], list[float] | None] | None = None
    calls: list[str] = field(default_factory=list)
    log: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = field(default_factory=list)
    servo_poses: list[list[float]] = field(default_factory=list)
    moves: list[tuple[list[float], float, float, float]] = field(default_factory=list)  # pose, speed, accel, s
    kicks: int = 0
    watchdog_hz: float | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def reachable(self, pose: list[float]) -> bool:
        if float(np.linalg.norm(pose[:3])) > self.reach_m or pose[2] <= -0.05:
            return False
        return self.ik is None or self.ik(pose, self.q) is not None


def _checked(real: type) -> Callable[[type], type]:
    """Route every public method of the fake through the real class's signature."""

    def deco(fake: type) -> type:
        for name, fn in list(vars(fake).items()):
            if name.startswith("_") or not callable(fn):
                continue
            if not hasattr(real, name):
                raise TypeError(f"{fake.__name__}.{name}: {real.__module__}.{real.__name__} has no such method")
            setattr(fake, name, _wrap(real, name, fn))
        fake.REAL = real  # type: ignore[attr-defined]
        return fake

    return deco


def _wrap(real: type, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def call(self: Any, *args: Any, **kwargs: Any) -> Any:
        overload = check_call(real, name, args, kwargs)
        self.r.log.append((f"{real.__name__}.{name}", args, kwargs))
        out = fn(self, *args, **kwargs)
        if not check_return(out, overload):
            raise AssertionError(f"fake {real.__name__}.{name} returned {out!r}; the real one returns {overload.returns}")
        return out

    call.__wrapped_fake__ = fn  # type: ignore[attr-defined]
    return call


@_checked(REAL_CONTROL)
class FakeControl:
    def __init__(self, robot: FakeRobot) -> None:
        self.r = robot

    def isConnected(self) -> bool:
        return self.r.connected

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        self.r.watchdog_hz = min_frequency
        self.r.calls.append("setWatchdog")
        return self.r.watchdog_ok and self.r.connected

    def kickWatchdog(self) -> bool:
        self.r.kicks += 1
        return self.r.connected

    def setTcp(self, arg0: list[float]) -> bool:
        if len(arg0) != 6:
            raise ValueError("tcp_offset must be a 6-vector")
        self.r.calls.append(f"setTcp {arg0[2]:.3f}")
        return self.r.tcp_ok and self.r.connected

    def servoL(self, arg0: list[float], arg1: float, arg2: float, arg3: float, arg4: float, arg5: float) -> bool:
        _within(arg1, *SERVO_SPEED_RANGE)
        _within(arg2, *SERVO_ACCEL_RANGE)
        _within(arg4, *LOOKAHEAD_RANGE)
        _within(arg5, *GAIN_RANGE)
        self.r.servo_poses.append(list(arg0))
        if not self.r.servo_ok or self.r.protective or self.r.emergency or not self.r.connected or not self.r.program_running:
            return False
        self.r.pose = [float(v) for v in arg0]
        return True

    def servoStop(self, a: float = 10.0) -> bool:
        self.r.calls.append("servoStop")
        return self.r.connected and self.r.servo_stop_ok

    def moveL(self, pose: list[float], speed: float = 0.25, acceleration: float = 1.2, asynchronous: bool = False) -> bool:
        """Blocks for the motion (scaled by ``time_scale``); False when the controller refuses or stops."""
        _within(speed, *TOOL_SPEED_RANGE)
        _within(acceleration, *TOOL_ACCEL_RANGE)
        r = self.r
        target = [float(v) for v in pose]
        if len(target) != 6:
            raise ValueError("pose must be a 6-vector")
        if not r.connected or not r.program_running or r.protective or r.emergency:
            return False
        if not r.reachable(target):
            r.program_running = False  # the script stops on "inverse kinematics failed", the arm stays
            return False
        q_goal = r.ik(target, r.q) if r.ik is not None else None
        start = np.asarray(r.pose, np.float64)
        goal = np.asarray(target, np.float64)
        dist = float(np.linalg.norm(goal[:3] - start[:3]))
        length = max(dist - r.arrive_short_m, 0.0)
        t0 = time.monotonic()
        duration_s = max(dist / max(speed, 1e-6), 0.01)
        r.moves.append((target, speed, acceleration, duration_s))
        if r.stop_in_move is not None and len(r.moves) - 1 == r.stop_in_move:
            r.stop_after_m = min(0.02, 0.5 * dist)
        steps = max(int(duration_s / 0.02), 1)
        for k in range(1, steps + 1):
            s = (length / dist if dist > 0 else 1.0) * k / steps
            travelled = s * dist
            if r.stop_after_m is not None and travelled >= r.stop_after_m:
                r.protective, r.safety_mode, r.program_running = True, 3, False
                r.stop_after_m = None
                return False
            with r.lock:
                r.pose = (start + s * (goal - start)).tolist()
            left = t0 + k * duration_s * r.time_scale / steps - time.monotonic()
            if left > 0:
                time.sleep(left)
        if q_goal is not None and r.arrive_short_m == 0.0:
            r.q = list(q_goal)
        return True

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        self.r.calls.append("stopL")

    def getInverseKinematicsHasSolution(self, x: list[float], qnear: list[float] = [],  # noqa: B006 (the real default)
                                        max_position_error: float = 1e-10, max_orientation_error: float = 1e-10) -> bool:
        return self.r.reachable([float(v) for v in x])

    def isPoseWithinSafetyLimits(self, arg0: list[float]) -> bool:
        return self.r.reachable([float(v) for v in arg0])

    def stopScript(self) -> None:
        self.r.calls.append("stopScript")
        self.r.program_running = False

    def disconnect(self) -> None:
        self.r.calls.append("disconnect")

    def isProgramRunning(self) -> bool:
        return self.r.program_running

    def reuploadScript(self) -> bool:
        self.r.calls.append("reuploadScript")
        if self.r.reupload_ok and not self.r.protective:
            self.r.program_running = True
        return self.r.reupload_ok and not self.r.protective

    def initPeriod(self) -> datetime.timedelta:
        return datetime.timedelta(seconds=time.monotonic())

    def waitPeriod(self, arg0: datetime.timedelta) -> None:
        start_s = arg0.total_seconds() if isinstance(arg0, datetime.timedelta) else float(arg0)
        left = start_s + self.r.period_s - time.monotonic()
        if left > 0:
            time.sleep(left)


@_checked(REAL_RECEIVE)
class FakeReceive:
    def __init__(self, robot: FakeRobot) -> None:
        self.r = robot

    def isConnected(self) -> bool:
        return self.r.connected

    def getActualTCPPose(self) -> list[float]:
        with self.r.lock:
            return list(self.r.pose) if self.r.connected else []

    def getActualQ(self) -> list[float]:
        return list(self.r.q) if self.r.connected else []

    def getActualTCPSpeed(self) -> list[float]:
        return [0.0] * 6

    def getActualTCPForce(self) -> list[float]:
        return list(self.r.tcp_force) if self.r.connected else []

    def isProtectiveStopped(self) -> bool:
        return self.r.protective

    def isEmergencyStopped(self) -> bool:
        return self.r.emergency

    def getSafetyMode(self) -> int:
        return self.r.safety_mode

    def disconnect(self) -> None:
        self.r.calls.append("receive.disconnect")
