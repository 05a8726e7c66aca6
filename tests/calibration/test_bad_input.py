"""Bad input: one clear sentence on stderr and exit code 2 (hardware: 3), never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from handover.calibrate import main
from tests.calibration.helpers import copy_folder, one_sentence
from tests.calibration.synthetic import eye_to_hand, write_dataset


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    rc = main(list(args))
    _out, err = capsys.readouterr()
    return rc, err


def expect_input_error(capsys: pytest.CaptureFixture[str], folder: Path, *words: str, setup: str = "eye-to-hand") -> None:
    rc, err = run(capsys, "solve", str(folder), "--setup", setup, "--out", str(folder / "out.yaml"))
    assert rc == 2, err
    assert one_sentence(err), err
    for w in words:
        assert w in err, (w, err)


def test_missing_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    expect_input_error(capsys, tmp_path / "nowhere", "does not exist")


def test_missing_board_yaml(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    (folder / "board.yaml").unlink()
    expect_input_error(capsys, folder, "board.yaml", "does not exist")


def test_corrupt_image(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    img = folder / "samples" / "005.png"
    img.write_bytes(img.read_bytes()[:200])
    expect_input_error(capsys, folder, "005.png", "not a readable image")


def test_malformed_json(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    (folder / "samples" / "003.json").write_text('{"tcp_pose": [0.1, 0.2,', encoding="utf-8")
    expect_input_error(capsys, folder, "003.json", "not valid JSON")


def test_json_without_a_pose(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    (folder / "samples" / "003.json").write_text('{"tcp_pose": [0.1, 0.2, 0.3]}', encoding="utf-8")
    expect_input_error(capsys, folder, "003.json", "6 finite numbers")


def test_image_without_json(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    (folder / "samples" / "008.json").unlink()
    expect_input_error(capsys, folder, "008.png", "has no 008.json")


def test_two_samples_only(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    for p in (folder / "samples").iterdir():
        if p.stem not in ("000", "001"):
            p.unlink()
    expect_input_error(capsys, folder, "only 2 of the 2 samples", "at least 5")


def test_rotations_about_one_axis_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = write_dataset(eye_to_hand(10, seed=4, axes="z"), tmp_path / "one-axis")
    expect_input_error(capsys, folder, "one axis only")


def test_board_never_found(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    board = yaml.safe_load((folder / "board.yaml").read_text())
    board["dictionary"] = "DICT_4X4_50"  # not the printed board's dictionary
    (folder / "board.yaml").write_text(yaml.safe_dump(board))
    expect_input_error(capsys, folder, "found in none of the 20 images", "check board.yaml")


def test_wrong_board_layout(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    board = yaml.safe_load((folder / "board.yaml").read_text())
    board["squares_x"], board["squares_y"] = 9, 12  # same dictionary, other layout: the ids do not fit
    (folder / "board.yaml").write_text(yaml.safe_dump(board))
    rc, err = run(capsys, "solve", str(folder), "--out", str(folder / "out.yaml"))
    assert rc == 2 and one_sentence(err), err


@pytest.mark.parametrize("board, words", [
    ({"type": "hexagons"}, "type must be charuco or chessboard"),
    ({"type": "charuco", "squares_x": 5, "squares_y": 7, "square_m": 0.04, "marker_m": 0.05, "dictionary": "DICT_6X6_100"},
     "smaller than square_m"),
    ({"type": "charuco", "squares_x": 5, "squares_y": 7, "square_m": 0.04, "marker_m": 0.03, "dictionary": "DICT_7X7"},
     "not an OpenCV ArUco dictionary"),
])
def test_invalid_board_yaml(board: dict, words: str, e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    (folder / "board.yaml").write_text(yaml.safe_dump(board))
    expect_input_error(capsys, folder, words)


def test_bad_camera_yaml(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    (folder / "camera.yaml").write_text("K: [1, 2, 3]\ndist: [0, 0, 0, 0, 0]\nwidth: 640\nheight: 480\n")
    expect_input_error(capsys, folder, "camera.yaml", "K must be a 3x3")


def test_image_size_differs_from_camera_yaml(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "f")
    cam = yaml.safe_load((folder / "camera.yaml").read_text())
    cam["width"], cam["height"] = 1280, 720
    (folder / "camera.yaml").write_text(yaml.safe_dump(cam))
    expect_input_error(capsys, folder, "is 640x480 but camera.yaml says 1280x720")


def test_missing_calibration_for_check(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = run(capsys, "check", str(e2h_dir), "--calibration", str(tmp_path / "none.yaml"))
    assert rc == 2 and one_sentence(err) and "does not exist" in err


def test_unknown_camera_for_capture(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = Path(__file__).resolve().parents[2] / "config" / "default.yaml"
    rc, err = run(capsys, "capture", "--config", str(cfg), "--camera", "middle", "--out", str(tmp_path / "x"))
    assert rc == 2 and one_sentence(err) and "not in cameras.views" in err


def test_bad_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = run(capsys, "capture", "--config", str(tmp_path / "none.yaml"), "--camera", "left", "--out", str(tmp_path / "x"))
    assert rc == 2 and one_sentence(err)


def test_realsense_not_connected_is_a_hardware_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pyrealsense2")
    cfg = tmp_path / "lab.yaml"
    cfg.write_text("cameras:\n  type: realsense\n  views:\n    - {name: left, serial: '000000000000'}\n")
    rc, err = run(capsys, "capture", "--config", str(cfg), "--camera", "left", "--out", str(tmp_path / "x"))
    assert rc == 3 and one_sentence(err), err
    assert "RealSense 000000000000" in err or "pyrealsense2" in err


def test_unreachable_robot_is_a_hardware_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from calibration.robot import RtdeRobot
    from core.errors import HardwareError

    pytest.importorskip("rtde_receive")
    with pytest.raises(HardwareError, match="192.0.2.1"):
        RtdeRobot("192.0.2.1", with_control=False, timeout_s=0.3)  # TEST-NET-1: never answers
