"""capture --auto's move path (RtdeRobot: servoStop, moveL, arrival check) against the ur-rtde fake
whose every call is checked against the real pybind11 signatures, with a motion that takes time
and that the controller can refuse (a protective stop part-way, a pose out of reach)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from handover.calibrate import main
from calibration.robot import RtdeRobot
from core.errors import HardwareError
from control.kinematics import ik_all, ik_nearest
from core.geometry import pose_from_vector, vector_from_pose
from tests.calibration.fakes import FakeCamera
from tests.calibration.helpers import one_sentence
from tests.calibration.synthetic import Dataset
from tests.calibration.test_capture import board_yaml, lab_config, start_pose  # noqa: F401 (fixture)
from tests.control.fake_rtde import FakeControl, FakeReceive, FakeRobot


class _PoseView:
    """What ``FakeCamera`` reads of a robot (``.T``), here the ur-rtde fake's measured TCP pose."""

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    @property
    def T(self) -> np.ndarray:
        with self.robot.lock:
            return pose_from_vector(self.robot.pose)


def rtde_robot(robot: FakeRobot, with_control: bool = True) -> RtdeRobot:
    return RtdeRobot("192.0.2.10", with_control=with_control, timeout_s=1.0,
                     interfaces=(lambda h: FakeReceive(robot), lambda h: FakeControl(robot)))


# The synthetic scene's start pose lies 0.99 m from the base, beyond a UR5's reach: the whole cell
# (camera and arm) is shifted by this much so that the fake's UR5 kinematics reach it.
SHIFT_M = np.array([-0.25, -0.35, -0.25])
TCP_OFFSET_M = 0.174  # robot.tcp_offset_m's default


def _ik(pose: list[float], q_near: list[float]) -> list[float] | None:
    q = ik_nearest(pose_from_vector(pose), np.asarray(q_near), "ur5", TCP_OFFSET_M)
    return None if q is None else [float(v) for v in q]


def rig(e2h: Dataset, **kw: object) -> tuple[FakeRobot, FakeCamera]:
    S = np.eye(4)
    S[:3, 3] = SHIFT_M
    T0 = S @ start_pose(e2h)
    q0 = ik_all(T0, "ur5", TCP_OFFSET_M)[0]
    robot = FakeRobot(pose=[float(v) for v in vector_from_pose(T0)], q=[float(v) for v in q0], ik=_ik,
                      **kw)  # type: ignore[arg-type]
    return robot, FakeCamera("left", _PoseView(robot), S @ e2h.X, e2h.Y)  # type: ignore[arg-type]


def capture(robot: FakeRobot, cam: FakeCamera, cfg: Path, out: Path, board: Path) -> int:
    return main(["capture", "--config", str(cfg), "--camera", "left", "--out", str(out), "--auto", "--board", str(board)],
                robot_factory=lambda c, with_control: rtde_robot(robot, with_control),
                camera_factory=lambda v, c: cam, prompt=lambda _t: "", sleep=lambda _s: None)


def test_auto_capture_through_timed_moves(e2h: Dataset, lab_config: Path, tmp_path: Path,  # noqa: F811
                                          capsys: pytest.CaptureFixture[str]) -> None:
    robot, cam = rig(e2h)
    T0 = pose_from_vector(robot.pose)
    seen: list[list[float]] = []
    done = threading.Event()

    def watch() -> None:  # what an RTDE reader sees while the arm moves
        while not done.is_set():
            with robot.lock:
                seen.append(list(robot.pose))
            time.sleep(0.005)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    t0 = time.monotonic()
    rc = capture(robot, cam, lab_config, tmp_path / "out", board_yaml(tmp_path))
    wall_s = time.monotonic() - t0
    done.set()
    th.join(1.0)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert len(robot.moves) >= 16
    # Every move blocked for its (scaled) duration, and the arm passed through the poses in between.
    assert wall_s >= 0.9 * sum(d for *_x, d in robot.moves) * robot.time_scale
    starts_ends = {tuple(np.round(p, 6)) for p, *_x in robot.moves} | {tuple(np.round(vector_from_pose(T0), 6))}
    between = [p for p in seen if tuple(np.round(p, 6)) not in starts_ends]
    assert len(between) > 10
    assert all(m[1] == 0.05 and m[2] == 0.2 for m in robot.moves)  # calibration.move_speed_mps / move_accel_mps2
    # servoStop precedes the moves, the arm is back at the start, and closing stops the script.
    names = [n.split(".")[-1] for n, _a, _k in robot.log]
    assert names.index("servoStop") < names.index("moveL")
    assert np.allclose(pose_from_vector(robot.pose), T0, atol=1e-9)
    assert names[-4:] == ["stopL", "stopScript", "disconnect", "disconnect"]  # control, then receive
    assert len(list((tmp_path / "out" / "samples").glob("*.json"))) >= 12


def test_protective_stop_mid_move_stops_the_capture(e2h: Dataset, lab_config: Path, tmp_path: Path,  # noqa: F811
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    moves_before = 3
    robot, cam = rig(e2h, stop_in_move=moves_before)  # moveL returns False 2 cm into the fourth move, safety mode 3
    rc = capture(robot, cam, lab_config, tmp_path / "out", board_yaml(tmp_path))
    _out, err = capsys.readouterr()
    assert rc == 3 and one_sentence(err)
    assert "not in normal safety mode (RTDE safety mode 3)" in err and "pendant" in err
    assert len(robot.moves) == moves_before + 1  # no further move was sent after the stop, nor the way back
    stopped_at, target = np.asarray(robot.pose[:3]), np.asarray(robot.moves[-1][0][:3])
    assert np.linalg.norm(stopped_at - target) > 0.005  # the arm stands where it was stopped, short of the pose
    saved = list((tmp_path / "out" / "samples").glob("*.json"))
    assert len(saved) == moves_before  # the samples taken before the stop are kept
    assert "stopScript" in robot.calls and "receive.disconnect" in robot.calls


def test_pose_out_of_reach_is_refused_by_moveL(e2h: Dataset) -> None:
    robot, _cam = rig(e2h)
    arm = rtde_robot(robot)
    T = pose_from_vector(robot.pose)
    far = T.copy()
    far[:3, 3] = [1.2, 0.0, 0.3]  # beyond a UR5's 0.85 m reach
    before = list(robot.pose)
    with pytest.raises(HardwareError, match=r"refused moveL to .*out of reach") as err:
        arm.move_linear(far, 0.05, 0.2)
    assert one_sentence(str(err.value))
    assert robot.pose == before and not robot.program_running  # the script stopped; the arm never moved
    assert arm.controller_accepts(far) is False and arm.controller_accepts(T) is True
    arm.close()


def test_arrival_check_catches_a_move_that_ends_short(e2h: Dataset) -> None:
    robot, _cam = rig(e2h, arrive_short_m=0.005)
    arm = rtde_robot(robot)
    T = pose_from_vector(robot.pose)
    T[0, 3] += 0.05
    with pytest.raises(HardwareError, match=r"moveL returned but the arm is 5\.0 mm .* from the target"):
        arm.move_linear(T, 0.05, 0.2)
    robot.arrive_short_m = 0.0
    arm.move_linear(T, 0.05, 0.2)  # a move that arrives passes the check
    np.testing.assert_allclose(pose_from_vector(robot.pose), T, atol=1e-9)
    arm.close()


def test_refused_servo_stop_and_library_range_checks(e2h: Dataset) -> None:
    robot, _cam = rig(e2h, servo_stop_ok=False)
    arm = rtde_robot(robot)
    T = pose_from_vector(robot.pose)
    with pytest.raises(HardwareError, match="refused servoStop"):
        arm.move_linear(T, 0.05, 0.2)
    robot.servo_stop_ok = True
    # ur-rtde itself rejects a tool speed above 3 m/s (std::range_error -> ValueError).
    with pytest.raises(ValueError, match=r"not within \[0;3\]"):
        arm.move_linear(T, 5.0, 0.2)
    arm.close()
    assert "stopL" in robot.calls  # stopL returns None: closing calls it without reading a verdict
