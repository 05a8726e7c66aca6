"""The ur-rtde backend: a closed port with the real library, and its traps with fake interfaces."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from core.configbase import backend_config
from control.config import ControlConfig, RobotConfig, SafetyConfig, URRtdeConfig
from control.backends.ur_rtde import URRtdeBackend
from core.errors import HardwareError
from control.factory import make_arm
from control.interface import SafetyStatus
from control.motion import Motion
from control.servo import ServoArm
from tests.control.conftest import BOX, wait_until
from tests.control.fake_rtde import FakeControl, FakeReceive, FakeRobot


def _cfg(**kw: object) -> RobotConfig:
    base = dict(type="ur_rtde", host="127.0.0.1", controller="cb3", connect_timeout_s=1.5, connect_backoff_s=0.05)
    base.update(kw)
    return backend_config(RobotConfig, **base)  # type: ignore[arg-type]


def _fake_arm(robot: FakeRobot, **cfg: object) -> ServoArm:
    rc = _cfg(**cfg)
    backend = URRtdeBackend(rc, open_interfaces=lambda host, hz: (FakeControl(robot), FakeReceive(robot)))
    return ServoArm(backend, ControlConfig(), SafetyConfig(workspace=BOX), servo_reject_limit=rc.servo_reject_limit)


def test_closed_port_fails_with_a_clear_error_within_2_s() -> None:
    # Nothing listens on 127.0.0.1:30004 (RTDE) or 29999 (dashboard) on a test machine.
    with socket.socket() as s:
        if s.connect_ex(("127.0.0.1", 30004)) == 0:
            pytest.skip("something listens on 127.0.0.1:30004")
    arm = make_arm(URRtdeConfig(host="127.0.0.1"), ControlConfig(), SafetyConfig())
    t0 = time.monotonic()
    with pytest.raises(HardwareError) as err:
        arm.start()
    assert time.monotonic() - t0 < 2.0
    msg = str(err.value)
    assert msg.startswith("Cannot connect to the UR controller at 127.0.0.1")
    assert "robot.host" in msg and "\n" not in msg
    arm.close()
    arm.close()


def test_hanging_constructor_is_cut_off_at_the_deadline() -> None:
    release = threading.Event()

    def hang(host: str, hz: float) -> tuple:
        release.wait(5.0)
        raise RuntimeError("late")

    backend = URRtdeBackend(_cfg(connect_timeout_s=0.3), open_interfaces=hang)
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match="no answer within 0.3 s"):
        backend.connect()
    assert time.monotonic() - t0 < 0.6
    release.set()


def test_retries_with_back_off_then_connects() -> None:
    robot = FakeRobot()
    attempts: list[float] = []

    def flaky(host: str, hz: float) -> tuple:
        attempts.append(time.monotonic())
        if len(attempts) < 3:
            raise RuntimeError("RTDE: connection refused")
        return FakeControl(robot), FakeReceive(robot)

    backend = URRtdeBackend(_cfg(), open_interfaces=flaky)
    backend.connect()
    assert len(attempts) == 3
    assert attempts[2] - attempts[1] > attempts[1] - attempts[0]  # the back-off doubles
    assert robot.watchdog_hz == 10.0 and "setTcp 0.174" in robot.calls
    backend.disconnect()
    backend.disconnect()
    assert robot.calls.count("disconnect") == 1


def test_remote_control_off_is_reported_with_the_fix() -> None:
    def refuse(host: str, hz: float) -> tuple:
        raise RuntimeError("ur_rtde: Please enable remote control on the robot!")

    with pytest.raises(HardwareError, match="Remote Control is off: on the teach pendant"):
        URRtdeBackend(_cfg(), open_interfaces=refuse).connect()


def test_rate_from_controller_version() -> None:
    robot = FakeRobot()
    opened: list[float] = []

    def opener(host: str, hz: float) -> tuple:
        opened.append(hz)
        return FakeControl(robot), FakeReceive(robot)

    b = URRtdeBackend(_cfg(controller="auto", model="ur5"), open_interfaces=opener, probe_version=lambda h, t: (5, 11))
    b.connect()
    assert b.rate_hz == 500.0 and opened == [500.0] and b.period_s == pytest.approx(0.002)
    b = URRtdeBackend(_cfg(controller="auto", model="ur5e"), open_interfaces=opener, probe_version=lambda h, t: (3, 15))
    b.connect()
    assert b.rate_hz == 125.0

    def no_dashboard(h: str, t: float) -> None:
        raise OSError("refused")

    b = URRtdeBackend(_cfg(controller="auto", model="ur5e"), open_interfaces=opener, probe_version=no_dashboard)
    b.connect()
    assert b.rate_hz == 500.0  # falls back on the model


def test_watchdog_refused_is_an_error_and_disconnects() -> None:
    robot = FakeRobot(watchdog_ok=False)
    b = URRtdeBackend(_cfg(), open_interfaces=lambda h, hz: (FakeControl(robot), FakeReceive(robot)))
    with pytest.raises(HardwareError, match="watchdog"):
        b.connect()
    assert "disconnect" in robot.calls


def test_servoing_kicks_the_watchdog_and_tracks() -> None:
    robot = FakeRobot()
    arm = _fake_arm(robot)
    arm.start()
    try:
        T = arm.state().T_base_tcp.copy()
        T[1, 3] += 0.05
        arm.move(Motion(T, stamp_s=time.monotonic()))
        assert wait_until(lambda: abs(arm.state().T_base_tcp[1, 3] - T[1, 3]) < 1e-4, 2.0)
        assert robot.kicks > 10
        assert all(len(p) == 6 for p in robot.servo_poses)
    finally:
        arm.close()
    assert robot.calls.index("servoStop") < robot.calls.index("disconnect")
    assert "stopScript" in robot.calls


def test_rejected_servo_commands_become_a_fault() -> None:
    robot = FakeRobot()
    arm = _fake_arm(robot, servo_reject_limit=5)
    arm.start()
    try:
        robot.servo_ok = False  # the library returns False instead of raising
        assert wait_until(lambda: arm.state().safety is SafetyStatus.FAULT, 1.0)
        assert "rejected 5 servo commands in a row" in arm.state().fault
    finally:
        arm.close()


def test_protective_stop_sets_safety_and_sends_servo_stop() -> None:
    robot = FakeRobot()
    arm = _fake_arm(robot)
    arm.start()
    try:
        robot.protective, robot.safety_mode = True, 3
        robot.program_running = False  # the robot-side script ends on a protective stop
        assert wait_until(lambda: arm.state().safety is SafetyStatus.PROTECTIVE_STOP, 0.5)
        assert "Unlock on the pendant" in [e for e in arm.drain_events() if e.kind == "protective_stop"][0].detail
        assert "servoStop" in robot.calls
        robot.protective, robot.safety_mode = False, 1
        assert wait_until(lambda: arm.state().safety is SafetyStatus.NORMAL, 0.5)
        assert "reuploadScript" in robot.calls
    finally:
        arm.close()


def test_emergency_stop_and_safety_fault_modes() -> None:
    robot = FakeRobot()
    arm = _fake_arm(robot)
    arm.start()
    try:
        robot.emergency, robot.safety_mode = True, 7
        assert wait_until(lambda: arm.state().safety is SafetyStatus.EMERGENCY_STOP, 0.5)
        robot.emergency, robot.safety_mode = False, 9
        assert wait_until(lambda: arm.state().safety is SafetyStatus.FAULT, 0.5)
        assert "safety fault" in arm.state().fault
    finally:
        arm.close()


def test_lost_connection_faults_with_a_clear_message() -> None:
    robot = FakeRobot()
    arm = _fake_arm(robot)
    arm.start()
    try:
        robot.connected = False
        assert wait_until(lambda: arm.state().safety is SafetyStatus.FAULT, 0.5)
        assert arm.state().fault.startswith("Lost the connection to the UR controller at 127.0.0.1")
        assert arm._thread is not None
        arm._thread.join(0.5)
        assert not arm._thread.is_alive()
    finally:
        arm.close()


def test_servo_arguments_stay_in_ur_rtde_ranges() -> None:
    robot = FakeRobot()
    arm = _fake_arm(robot, servo_lookahead_s=0.03, servo_gain=2000.0)
    arm.start()
    arm.close()
    with pytest.raises(ValueError):
        _cfg(servo_lookahead_s=0.01)
    with pytest.raises(ValueError):
        _cfg(servo_gain=50.0)
    assert np.isfinite(robot.pose).all()


def test_the_controllers_tcp_force_reaches_the_arm_state() -> None:
    """The set-down feels the table through getActualTCPForce (base frame, N): it must arrive in
    the published state unchanged, every cycle."""
    robot = FakeRobot()
    arm = _fake_arm(robot)
    arm.start()
    try:
        robot.tcp_force = [0.5, -0.2, 12.0, 0.0, 0.0, 0.0]
        assert wait_until(lambda: arm.state().tcp_force_base_n is not None
                          and arm.state().tcp_force_base_n[2] == 12.0, 0.5)
        np.testing.assert_allclose(arm.state().tcp_force_base_n, [0.5, -0.2, 12.0])
    finally:
        arm.close()
