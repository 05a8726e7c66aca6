"""handover doctor's device checks: simulated, unreachable, and against loopback fakes."""

from __future__ import annotations

import socket
import threading
import time

from control.config import RobotiqURCapConfig, SimGripperConfig, SimRobotConfig, URRtdeConfig
from control.dashboard import parse_polyscope_version
from control.doctor import _check_robot, check_devices
from tests.control.fake_urcap import FakeGripperBehaviour, FakeURCap
from tests.control.test_gripper import closed_port


def test_sim_devices_pass_trivially() -> None:
    results = check_devices(SimRobotConfig(), SimGripperConfig())
    assert all(r.ok for r in results)
    assert all("simulated" in r.detail for r in results)


def test_unreachable_devices_fail_fast_with_one_sentence_each() -> None:
    t0 = time.monotonic()
    results = check_devices(
        URRtdeConfig(host="127.0.0.1"), RobotiqURCapConfig(host="127.0.0.1", port=closed_port())
    )
    assert time.monotonic() - t0 < 5.0
    assert [r.ok for r in results] == [False, False]
    assert "robot.host" in results[0].detail and "\n" not in results[0].detail
    assert "gripper.host/port" in results[1].detail


def test_gripper_activated_or_not() -> None:
    with FakeURCap(FakeGripperBehaviour(start_active=True)) as srv:
        results = check_devices(SimRobotConfig(), RobotiqURCapConfig(port=srv.port))
        assert all(r.ok for r in results)
        assert not any(line.startswith("SET") for line in srv.lines)  # read only
    with FakeURCap() as srv:
        results = check_devices(SimRobotConfig(), RobotiqURCapConfig(port=srv.port))
        activated = [r for r in results if r.name == "gripper activated"][0]
        assert not activated.ok and "activate it" in activated.detail


class FakeDashboard:
    """Answers the few dashboard commands the doctor asks, on 127.0.0.1 (ephemeral port)."""

    def __init__(self, answers: dict[str, str]) -> None:
        self.answers = answers
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        try:
            conn, _ = self.srv.accept()
        except OSError:
            return
        with conn:
            conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
            buf = b""
            while True:
                chunk = conn.recv(256)
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    reply = self.answers.get(line.decode().strip(), "could not understand: '" + line.decode() + "'")
                    conn.sendall(reply.encode() + b"\n")


def test_robot_checks_read_remote_control_and_modes() -> None:
    dash = FakeDashboard(
        {
            "PolyscopeVersion": "URSoftware 5.11.1.108318 (Dec 13 2021)",
            "is in remote control": "false",
            "robotmode": "Robotmode: RUNNING",
            "safetystatus": "Safetystatus: PROTECTIVE_STOP",
        }
    )
    results = {r.name: r for r in _check_robot(URRtdeConfig(host="127.0.0.1"), 2.0, port=dash.port)}
    assert results["robot reachable"].ok and "5.11" in results["robot reachable"].detail
    assert not results["remote control"].ok and "Remote Control is off" in results["remote control"].detail
    assert results["robot mode"].ok
    assert not results["safety mode"].ok and "PROTECTIVE_STOP" in results["safety mode"].detail


def test_parse_polyscope_version() -> None:
    assert parse_polyscope_version("URSoftware 5.11.1.108318 (Dec 13 2021)") == (5, 11)
    assert parse_polyscope_version("URSoftware 3.15.7.106331") == (3, 15)
    assert parse_polyscope_version("nothing") is None
