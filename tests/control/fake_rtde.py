"""Stand-ins for ur-rtde's RTDEControlInterface / RTDEReceiveInterface, for tests only.

The fake arm follows the last servoL pose at once. Switches reproduce the library's traps:
False returns, a protective stop, an emergency stop, a lost connection, a stopped script.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field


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
    program_running: bool = True
    reupload_ok: bool = True
    watchdog_ok: bool = True
    calls: list[str] = field(default_factory=list)
    servo_poses: list[list[float]] = field(default_factory=list)
    kicks: int = 0
    watchdog_hz: float | None = None


class FakeControl:
    def __init__(self, robot: FakeRobot) -> None:
        self.r = robot

    def isConnected(self) -> bool:
        return self.r.connected

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        self.r.watchdog_hz = min_frequency
        self.r.calls.append("setWatchdog")
        return self.r.watchdog_ok

    def kickWatchdog(self) -> bool:
        self.r.kicks += 1
        return self.r.connected

    def setTcp(self, tcp: list[float]) -> bool:
        self.r.calls.append(f"setTcp {tcp[2]:.3f}")
        return True

    def servoL(self, pose: list[float], speed: float, accel: float, t: float, lookahead: float, gain: float) -> bool:
        if not (0.03 <= lookahead <= 0.2 and 100 <= gain <= 2000):
            raise RuntimeError("servoL argument out of range")
        self.r.servo_poses.append(list(pose))
        if not self.r.servo_ok or self.r.protective or self.r.emergency or not self.r.connected:
            return False
        self.r.pose = list(pose)
        return True

    def servoStop(self, a: float = 10.0) -> bool:
        self.r.calls.append("servoStop")
        return self.r.connected

    def stopScript(self) -> None:
        self.r.calls.append("stopScript")

    def disconnect(self) -> None:
        self.r.calls.append("disconnect")

    def isProgramRunning(self) -> bool:
        return self.r.program_running

    def reuploadScript(self) -> bool:
        self.r.calls.append("reuploadScript")
        if self.r.reupload_ok:
            self.r.program_running = True
        return self.r.reupload_ok

    def initPeriod(self) -> float:
        return time.monotonic()

    def waitPeriod(self, t_start: float) -> None:
        left = t_start + 0.008 - time.monotonic()
        if left > 0:
            time.sleep(left)


class FakeReceive:
    def __init__(self, robot: FakeRobot) -> None:
        self.r = robot

    def isConnected(self) -> bool:
        return self.r.connected

    def getActualTCPPose(self) -> list[float]:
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
