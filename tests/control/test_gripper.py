"""The URCap gripper against the loopback fake, and the simulated gripper on a fake clock."""

from __future__ import annotations

import socket
import time

import pytest

from core.configbase import backend_config
from control.config import GripperConfig, RobotiqURCapConfig, SimGripperConfig
from core.errors import HardwareError
from control.factory import make_gripper
from control.gripper.sim import SimGripper
from control.gripper.stroke import pos_from_width, width_from_pos
from control.gripper.urcap import RobotiqURCapGripper
from tests.control.fake_urcap import FakeGripperBehaviour, FakeURCap


@pytest.fixture(params=[b"", b"\n"], ids=["urcap-bytes", "line-ended"])
def line_end(request: pytest.FixtureRequest) -> bytes:
    """Every URCap test runs against the real bytes (no line end) and a server that ends replies."""
    return bytes(request.param)


def fake(line_end: bytes, **behaviour: object) -> FakeURCap:
    return FakeURCap(FakeGripperBehaviour(line_end=line_end, **behaviour))  # type: ignore[arg-type]


def _cfg(port: int, **kw: object) -> GripperConfig:
    base = dict(type="robotiq_urcap", host="127.0.0.1", port=port, timeout_s=1.0, activate_timeout_s=0.5, connect_timeout_s=0.5, poll_interval_s=0.005)
    base.update(kw)
    return backend_config(GripperConfig, **base)  # type: ignore[arg-type]


def test_width_mapping_round_trip() -> None:
    cfg = RobotiqURCapConfig(open_pos=3, closed_pos=228)
    assert width_from_pos(3, cfg) == pytest.approx(0.085)
    assert width_from_pos(228, cfg) == pytest.approx(0.0)
    assert width_from_pos(255, cfg) == 0.0  # past closed clips to zero
    for w in (0.0, 0.01, 0.04, 0.085):
        assert width_from_pos(pos_from_width(w, cfg), cfg) == pytest.approx(w, abs=cfg.stroke_m / 225)


def test_activation_resets_then_activates(line_end: bytes) -> None:
    with fake(line_end) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port))
        g.activate()
        assert srv.reg["STA"] == 3
        sets = [line for line in srv.lines if line.startswith("SET")]
        assert sets[:2] == ["SET ACT 0 ATR 0", "SET ACT 1"]
        g.close()
        g.close()


def test_activation_skipped_when_already_active(line_end: bytes) -> None:
    with fake(line_end, start_active=True) as srv:
        g = make_gripper(_cfg(srv.port))
        g.activate()
        assert not any(line.startswith("SET") for line in srv.lines)  # a reset would drop a held object
        g.close()


def test_grasp_detects_object_and_open_reports_none(line_end: bytes) -> None:
    with fake(line_end, object_pos=120) as srv:
        cfg = _cfg(srv.port)
        g = RobotiqURCapGripper(cfg)
        g.activate()
        res = g.grasp()
        assert res.object_detected
        assert res.width_m == pytest.approx(width_from_pos(120, cfg))
        assert "SET POS 230 SPE 255 FOR 100 GTO 1" in srv.lines
        res = g.open()
        assert not res.object_detected
        assert res.width_m == pytest.approx(cfg.stroke_m)
        assert g.width_m() == pytest.approx(cfg.stroke_m)
        g.close()


def test_grasp_without_object_closes_fully(line_end: bytes) -> None:
    with fake(line_end) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port))
        g.activate()
        res = g.grasp()
        assert not res.object_detected
        assert res.width_m == pytest.approx(0.0)
        g.close()


def test_slow_echo_and_slow_fingers_are_waited_for(line_end: bytes) -> None:
    with fake(line_end, echo_delay_s=0.1, stroke_s=0.3) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port))
        g.activate()
        t0 = time.monotonic()
        res = g.grasp()
        assert time.monotonic() - t0 >= 0.25
        assert res.width_m == pytest.approx(0.0)
        g.close()


def test_fault_is_a_clear_error(line_end: bytes) -> None:
    with fake(line_end, fault_on_move=14) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port))
        g.activate()
        with pytest.raises(HardwareError, match="fault 14: overcurrent"):
            g.grasp()
        g.close()


def test_move_time_out(line_end: bytes) -> None:
    with fake(line_end, stuck=True) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port, timeout_s=0.2))
        g.activate()
        t0 = time.monotonic()
        with pytest.raises(HardwareError, match="did not finish its move within"):
            g.grasp()
        assert time.monotonic() - t0 < 1.0
        g.close()


def test_activation_time_out(line_end: bytes) -> None:
    with fake(line_end, never_activates=True) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port, activate_timeout_s=0.2))
        with pytest.raises(HardwareError, match="did not finish activating"):
            g.activate()
        g.close()


def test_the_fake_sends_exactly_the_urcap_bytes() -> None:
    """What a real URCap sends: ``ack`` and ``VAR value``, nothing more, so a client that waits
    for a line end hangs on the first SET."""
    with FakeURCap() as srv, socket.create_connection(("127.0.0.1", srv.port), timeout=1.0) as s:
        s.sendall(b"SET ACT 1\n")
        assert s.recv(1024) == b"ack"
        s.sendall(b"GET ACT\n")
        assert s.recv(1024) == b"ACT 1"


def test_a_link_cut_mid_run_is_a_hardware_error_naming_the_gripper(line_end: bytes) -> None:
    with fake(line_end) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port))
        g.activate()
        srv.kill()
        with pytest.raises(HardwareError, match="Robotiq"):
            g.width_m()
        with pytest.raises(HardwareError, match="Cannot reach the Robotiq gripper"):
            g.width_m()  # the next call tries to reconnect, and says so
        g.close()


def closed_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_urcap_is_a_clear_error() -> None:
    g = RobotiqURCapGripper(_cfg(closed_port()))
    with pytest.raises(HardwareError, match="Cannot reach the Robotiq gripper"):
        g.activate()


class FakeTime:
    def __init__(self) -> None:
        self.t = 100.0

    def clock(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


def test_sim_gripper_stroke_time_and_object_probe() -> None:
    ft = FakeTime()
    width: list[float | None] = [0.03]
    cfg = SimGripperConfig(sim_stroke_time_s=0.6)
    g = SimGripper(cfg, object_probe=lambda: width[0], clock=ft.clock, sleep=ft.sleep)
    with pytest.raises(HardwareError, match="activate"):
        g.grasp()
    g.activate()
    t0 = ft.t
    res = g.grasp()
    assert res.object_detected and res.width_m == pytest.approx(0.03)
    assert ft.t - t0 == pytest.approx((0.085 - 0.03) / 0.085 * 0.6)
    assert g.width_m() == pytest.approx(0.03)
    g.open()
    width[0] = None
    res = g.grasp()
    assert not res.object_detected and res.width_m == 0.0
    assert ft.t - t0 > 1.0


def test_sim_gripper_width_during_a_move() -> None:
    ft = FakeTime()
    cfg = SimGripperConfig(sim_stroke_time_s=1.0)
    seen: list[float] = []

    def sleep(dt: float) -> None:
        ft.t += dt / 2
        seen.append(g.width_m())
        ft.t += dt / 2

    g = SimGripper(cfg, clock=ft.clock, sleep=sleep)
    g.activate()
    g.grasp()
    assert seen == [pytest.approx(0.0425)]


def test_a_width_reading_does_not_wait_for_a_whole_move(line_end: bytes) -> None:
    """The scripted perception reads the width every frame while the gripper thread moves."""
    import threading

    with fake(line_end, stroke_s=0.6) as srv:
        g = RobotiqURCapGripper(_cfg(srv.port))
        g.activate()
        mover = threading.Thread(target=g.grasp)
        mover.start()
        time.sleep(0.1)
        t0 = time.monotonic()
        width = g.width_m()
        waited_s = time.monotonic() - t0
        mover.join()
        assert waited_s < 0.1 and 0.0 < width < 0.085  # mid-stroke, read while the move goes on
        g.close()
