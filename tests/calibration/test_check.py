"""check (saved samples and live), crosscheck limits, the board command, the module entry point."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from handover.calibrate import main
from calibration.result import load_result
from tests.calibration.fakes import FakeCamera, FakeRobot
from tests.calibration.helpers import copy_folder
from tests.calibration.synthetic import BOARD, Dataset

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def e2h_cal(e2h_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cal") / "left.yaml"
    assert main(["solve", str(e2h_dir), "--out", str(out)]) == 0
    return out


def test_check_passes_and_writes_overlays(e2h_dir: Path, e2h_cal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    overlays = tmp_path / "ov"
    capsys.readouterr()
    rc = main(["check", str(e2h_dir), "--calibration", str(e2h_cal), "--overlays", str(overlays)])
    out = capsys.readouterr().out
    assert rc == 0 and "check passed" in out
    pngs = sorted(overlays.glob("*.png"))
    assert len(pngs) == 20
    img = cv2.imread(str(pngs[0]))
    original = cv2.imread(str(e2h_dir / "samples" / "000.png"))
    assert img.shape == original.shape and np.any(img != original)
    # The predicted corners (red) are drawn: pure red pixels exist only in the overlay.
    red = (img[:, :, 2] > 200) & (img[:, :, 1] < 60) & (img[:, :, 0] < 60)
    assert red.sum() > 50


def test_check_fails_for_a_moved_camera(e2h_dir: Path, e2h_cal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = yaml.safe_load(e2h_cal.read_text())
    data["T_base_cam"][0][3] += 0.01  # the tripod was pushed by a centimetre
    moved = tmp_path / "moved.yaml"
    moved.write_text(yaml.safe_dump(data))
    capsys.readouterr()
    rc = main(["check", str(e2h_dir), "--calibration", str(moved), "--overlays", str(tmp_path / "ov")])
    out = capsys.readouterr().out
    assert rc == 1 and "check FAILED" in out


def test_check_eye_in_hand(eih_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cal = tmp_path / "wrist.yaml"
    assert main(["solve", str(eih_dir), "--setup", "eye-in-hand", "--out", str(cal)]) == 0
    capsys.readouterr()
    assert main(["check", str(eih_dir), "--calibration", str(cal)]) == 0
    assert len(list((eih_dir / "check").glob("*.png"))) == 20


def test_live_check(e2h: Dataset, e2h_cal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.calibration.test_capture import start_pose

    robot = FakeRobot(start_pose(e2h))
    cam = FakeCamera("left", robot, e2h.X, e2h.Y)
    cfg = tmp_path / "lab.yaml"
    cfg.write_text("cameras:\n  type: realsense\n  views:\n    - {name: left, serial: '111'}\n")
    board = tmp_path / "board.yaml"
    board.write_text(yaml.safe_dump(BOARD.to_dict()))
    answers = iter(["", "", "q"])
    rc = main(["check", "--live", "--config", str(cfg), "--camera", "left", "--calibration", str(e2h_cal),
               "--board", str(board), "--overlays", str(tmp_path / "live")],
              robot_factory=lambda c, w: robot, camera_factory=lambda v, c: cam, prompt=lambda _t: next(answers))
    out = capsys.readouterr().out
    assert rc == 0 and "2 live overlays" in out and " px" in out
    assert len(list((tmp_path / "live").glob("live*.png"))) == 2 and robot.closed and cam.closed


def test_crosscheck_reports_a_disagreement(e2h_dir: Path, e2h_cal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = yaml.safe_load(e2h_cal.read_text())
    data["T_base_cam"][2][3] += 0.008
    data["camera"] = "right"
    other = tmp_path / "right.yaml"
    other.write_text(yaml.safe_dump(data))
    copy = copy_folder(e2h_dir, tmp_path / "right")
    capsys.readouterr()
    rc = main(["crosscheck", str(e2h_dir), str(copy), "--calibrations", str(e2h_cal), str(other)])
    out = capsys.readouterr().out
    assert rc == 1 and "crosscheck FAILED" in out and "disagreement: 8.00 mm mean" in out


def test_board_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "board.png"
    assert main(["board", "--out", str(out), "--dpi", "150"]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    spec = yaml.safe_load((tmp_path / "board.yaml").read_text())
    assert spec["type"] == "charuco" and spec["dictionary"] == "DICT_4X4_50"
    px = round(spec["square_m"] / 0.0254 * 150)
    assert img.shape == (spec["squares_y"] * px + px // 2 * 2, spec["squares_x"] * px + px // 2 * 2)


def test_loaded_result_round_trips(e2h_cal: Path, e2h: Dataset) -> None:
    res = load_result(e2h_cal)
    assert res.setup == "eye-to-hand" and res.camera == "left" and res.intrinsics.width == 640
    assert np.allclose(res.X, e2h.X, atol=1e-3)


def test_module_entry_point() -> None:
    r = subprocess.run([sys.executable, "-m", "handover.calibrate", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0 and "capture" in r.stdout and "solve" in r.stdout and "crosscheck" in r.stdout
    r = subprocess.run([sys.executable, "-m", "handover.calibrate", "solve", "nowhere"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "nowhere does not exist" in r.stderr and "Traceback" not in r.stderr
