"""capture with a fake arm and fake cameras: manual and --auto, the pose set and its checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from handover.calibrate import main
from calibration.config import CalibrationConfig
from calibration.poses import MIN_POSES, ReachChecker, generate_poses, in_workspace
from calibration.result import load_result
from control.config import WorkspaceBox
from core.errors import HardwareError
from control.kinematics import fk
from core.geometry import rotation_angle
from core.types import invert
from tests.calibration.fakes import FakeCamera, FakeRobot
from tests.calibration.helpers import error_mm_deg, one_sentence
from tests.calibration.synthetic import BOARD, Dataset, look_at


@pytest.fixture
def lab_config(tmp_path: Path) -> Path:
    p = tmp_path / "lab.yaml"
    p.write_text("cameras:\n  type: realsense\n  views:\n    - {name: left, serial: '111'}\n    - {name: right, serial: '222'}\n", encoding="utf-8")
    return p


def board_yaml(tmp_path: Path) -> Path:
    p = tmp_path / "board.yaml"
    p.write_text(yaml.safe_dump(BOARD.to_dict()), encoding="utf-8")
    return p


def start_pose(e2h: Dataset) -> np.ndarray:
    """The TCP pose that puts the board 0.6 m in front of the camera, facing it."""
    V0 = np.eye(4)
    V0[:3, 3] = [0.0, 0.0, 0.6] - BOARD.centre_m()
    return e2h.X @ V0 @ invert(e2h.Y)


def rig(e2h: Dataset, **robot_kw: object) -> tuple[FakeRobot, dict[str, FakeCamera]]:
    robot = FakeRobot(start_pose(e2h), **robot_kw)  # type: ignore[arg-type]
    # A second camera 0.6 m to the side, looking at the same spot.
    centre = (start_pose(e2h) @ e2h.Y @ np.append(BOARD.centre_m(), 1.0))[:3]
    right = look_at(e2h.X[:3, 3] + np.array([0.45, -0.1, 0.0]), centre)
    return robot, {"left": FakeCamera("left", robot, e2h.X, e2h.Y), "right": FakeCamera("right", robot, right, e2h.Y)}


def test_the_auto_pose_set(e2h: Dataset) -> None:
    cfg = CalibrationConfig()
    T0 = start_pose(e2h)
    poses = generate_poses(T0, cfg)
    assert len(poses) >= MIN_POSES and len(poses) == cfg.auto_poses
    box = WorkspaceBox()
    angles = []
    for T in poses:
        assert in_workspace(T, box.min_m, box.max_m)
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) <= cfg.translation_m + 1e-9
        angle = np.rad2deg(rotation_angle(T0[:3, :3], T[:3, :3]))
        assert angle <= cfg.rotation_deg + 1e-6
        angles.append(round(angle, 3))
    # +-25 and +-12.5 deg about each tool axis are all there.
    for a in (25.0, 12.5):
        assert angles.count(a) >= 6
    # Rotations about all three tool axes.
    axes = {int(np.argmax(np.abs(np.linalg.svd(T0[:3, :3].T @ T[:3, :3] - np.eye(3))[2][-1]))) for T in poses}
    assert axes == {0, 1, 2}
    assert len(generate_poses(T0, CalibrationConfig(auto_poses=30))) == 30


def test_reachability_by_ik() -> None:
    reach = ReachChecker("ur5", 0.174, 1.2)
    q = np.array([0.1, -1.4, 1.5, -1.6, -1.5, 0.2])
    T = fk(q, "ur5", 0.174)
    assert reach.available and reach.check(T, q).ok
    far = T.copy()
    far[:3, 3] = [2.0, 0.0, 0.5]
    assert not reach.check(far, q).ok
    assert reach.check(far, None).why == "not checked"


def test_manual_capture_then_solve(e2h: Dataset, lab_config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    robot, cams = rig(e2h)
    T0 = start_pose(e2h)
    poses = iter(generate_poses(T0, CalibrationConfig()))
    answers: list[str] = []

    def prompt(_text: str) -> str:
        # The operator moves the arm (freedrive) between Enter presses.
        try:
            robot.T = next(poses)
        except StopIteration:
            return "q"
        answers.append("")
        return ""

    out = tmp_path / "left"
    rc = main(["capture", "--config", str(lab_config), "--camera", "left", "--out", str(out), "--board", str(board_yaml(tmp_path))],
              robot_factory=lambda cfg, with_control: robot, camera_factory=lambda v, cfg: cams[v.name], prompt=prompt)
    stdout = capsys.readouterr().out
    assert rc == 0, stdout
    assert robot.closed and cams["left"].closed and not robot.moves
    saved = sorted((out / "samples").glob("*.json"))
    assert len(saved) >= 15
    record = json.loads(saved[0].read_text())
    assert len(record["tcp_pose"]) == 6 and record["corners"] >= 8
    cam = yaml.safe_load((out / "camera.yaml").read_text())
    assert cam["serial"] == "fake" and np.allclose(cam["K"], cams["left"].intrinsics().K)
    assert main(["solve", str(out), "--out", str(tmp_path / "left.yaml")]) == 0
    assert error_mm_deg(load_result(tmp_path / "left.yaml").X, e2h.X)[0] < 1.0


def test_a_moving_arm_is_refused(e2h: Dataset, lab_config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    robot, cams = rig(e2h, drift_m=0.003)
    prompts = iter(["", "q"])
    rc = main(["capture", "--config", str(lab_config), "--camera", "left", "--out", str(tmp_path / "x"),
               "--board", str(board_yaml(tmp_path))],
              robot_factory=lambda cfg, c: robot, camera_factory=lambda v, cfg: cams[v.name], prompt=lambda _t: next(prompts))
    out = capsys.readouterr().out
    assert rc == 0 and "not saved: the arm moved 3.0 mm" in out
    assert not list((tmp_path / "x" / "samples").glob("*.json"))


def test_auto_capture_with_two_cameras(e2h: Dataset, lab_config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    robot, cams = rig(e2h)
    T0 = robot.T.copy()
    out = tmp_path / "auto"
    rc = main(["capture", "--config", str(lab_config), "--camera", "left", "--camera", "right", "--out", str(out),
               "--auto", "--board", str(board_yaml(tmp_path))],
              robot_factory=lambda cfg, with_control: robot, camera_factory=lambda v, cfg: cams[v.name],
              prompt=lambda _t: "", sleep=lambda _s: None)
    stdout = capsys.readouterr().out
    assert rc == 0, stdout
    cfg = CalibrationConfig()
    assert len(robot.moves) >= 16  # at least 15 poses and the way back
    assert all(speed == cfg.move_speed_mps and accel == cfg.move_accel_mps2 for _T, speed, accel in robot.moves)
    assert np.allclose(robot.moves[-1][0], T0)  # back at the start
    left = sorted(p.stem for p in (out / "left" / "samples").glob("*.json"))
    right = sorted(p.stem for p in (out / "right" / "samples").glob("*.json"))
    assert len(left) >= 12 and len(right) >= 5 and set(right) & set(left)
    # Solve both and cross-check them on the samples both saw.
    for name in ("left", "right"):
        assert main(["solve", str(out / name), "--out", str(tmp_path / f"{name}.yaml")]) == 0
    assert error_mm_deg(load_result(tmp_path / "left.yaml").X, e2h.X)[0] < 1.0
    capsys.readouterr()
    rc = main(["crosscheck", str(out / "left"), str(out / "right"), "--calibrations", str(tmp_path / "left.yaml"),
               str(tmp_path / "right.yaml")])
    report = capsys.readouterr().out
    assert rc == 0 and "crosscheck passed" in report
    mean_mm = float(report.split("disagreement: ")[1].split(" mm")[0])
    assert mean_mm < 1.0


def test_auto_aborted_by_the_operator_never_moves(e2h: Dataset, lab_config: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    robot, cams = rig(e2h)
    rc = main(["capture", "--config", str(lab_config), "--camera", "left", "--out", str(tmp_path / "a"), "--auto",
               "--board", str(board_yaml(tmp_path))],
              robot_factory=lambda cfg, c: robot, camera_factory=lambda v, cfg: cams[v.name], prompt=lambda _t: "q")
    assert rc == 0 and not robot.moves and "did not move" in capsys.readouterr().out


def test_auto_skips_poses_outside_the_workspace(e2h: Dataset, lab_config: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    robot, cams = rig(e2h)
    z = float(robot.T[2, 3])
    rc = main(["capture", "--config", str(lab_config), "--set", f"safety.workspace.max_m=[0.8, 0.7, {z + 0.03}]",
               "--camera", "left", "--out", str(tmp_path / "b"), "--auto", "--board", str(board_yaml(tmp_path))],
              robot_factory=lambda cfg, c: robot, camera_factory=lambda v, cfg: cams[v.name],
              prompt=lambda _t: "", sleep=lambda _s: None)
    out = capsys.readouterr().out
    assert rc == 0 and "skipped: outside the workspace box" in out
    assert all(T[2, 3] <= z + 0.03 + 1e-9 for T, _s, _a in robot.moves)


def test_auto_skips_what_the_controller_refuses(e2h: Dataset, lab_config: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    robot, cams = rig(e2h, accepts=False)
    rc = main(["capture", "--config", str(lab_config), "--camera", "left", "--out", str(tmp_path / "c"), "--auto",
               "--board", str(board_yaml(tmp_path))],
              robot_factory=lambda cfg, c: robot, camera_factory=lambda v, cfg: cams[v.name], prompt=lambda _t: "")
    _out, err = capsys.readouterr()
    assert rc == 2 and one_sentence(err) and "pass the checks" in err and not robot.moves


def test_a_robot_fault_exits_3(e2h: Dataset, lab_config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    robot, cams = rig(e2h)

    def broken(*_a: object) -> None:
        raise HardwareError("the controller refused moveL (protective stop)")

    robot.move_linear = broken  # type: ignore[method-assign]
    rc = main(["capture", "--config", str(lab_config), "--camera", "left", "--out", str(tmp_path / "d"), "--auto",
               "--board", str(board_yaml(tmp_path))],
              robot_factory=lambda cfg, c: robot, camera_factory=lambda v, cfg: cams[v.name], prompt=lambda _t: "",
              sleep=lambda _s: None)
    _out, err = capsys.readouterr()
    assert rc == 3 and one_sentence(err) and "protective stop" in err
    assert robot.closed and cams["left"].closed
