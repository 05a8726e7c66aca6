"""solve on rendered sample folders: every method, both setups, Tsai at 180 deg, noise, outliers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calibration.config import CalibrationConfig
from calibration.dataset import load_folder
from calibration.pipeline import detect_folder, raw_opencv_tsai, solve_detections
from calibration.result import load_result
from calibration.solver import METHODS, opencv_inputs, raw_opencv, solve_handeye
from core.geometry import rotation_angle
from perception.cameras.calibration_file import load_calibration
from tests.calibration.helpers import copy_folder, error_mm_deg, solve
from tests.calibration.synthetic import Dataset, eye_in_hand, eye_to_hand, write_dataset

# Noise-free renders: the bound. The closed form alone is looser (not a maximum-likelihood estimate).
EXACT_MM, EXACT_DEG = 1.0, 0.1
LINEAR_MM, LINEAR_DEG = 2.0, 0.2
# 0.5 px corner noise (+ blur 0.7 px, grey noise 2 levels), 20 samples: the stated bound (measured
# worst over 5 seeds: 0.82 mm, 0.098 deg; python -m tests.calibration.accuracy_report).
NOISY_MM, NOISY_DEG = 1.5, 0.2


def test_the_eye_to_hand_camera_faces_the_robot_at_180_deg(e2h: Dataset) -> None:
    assert np.rad2deg(rotation_angle(e2h.X[:3, :3], np.eye(3))) == pytest.approx(180.0, abs=1e-6)


@pytest.mark.parametrize("setup", ["eye-to-hand", "eye-in-hand"])
def test_every_method_recovers_the_transform(setup: str, e2h: Dataset, eih: Dataset, e2h_dir: Path, eih_dir: Path,
                                             tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ds, folder = (e2h, e2h_dir) if setup == "eye-to-hand" else (eih, eih_dir)
    for method in METHODS:
        for refine in (True, False):
            out = tmp_path / f"{method}-{refine}.yaml"
            rc, stdout, _ = solve(capsys, str(folder), "--setup", setup, "--method", method, "--out", str(out),
                                  *([] if refine else ["--no-refine"]))
            assert rc == 0, stdout
            res = load_result(out)
            mm, deg = error_mm_deg(res.X, ds.X)
            zmm, zdeg = error_mm_deg(res.Z, ds.Y)
            bound = (EXACT_MM, EXACT_DEG) if refine else (LINEAR_MM, LINEAR_DEG)
            assert mm < bound[0] and deg < bound[1], (method, refine, mm, deg)
            assert zmm < bound[0] and zdeg < bound[1], (method, refine, zmm, zdeg)
            assert res.method == method and res.setup == setup


def test_raw_opencv_tsai_is_wrong_at_180_deg_and_ours_is_right(e2h: Dataset) -> None:
    # Exact data: no detection noise at all.
    G = opencv_inputs(e2h.T_base_tcp, "eye-to-hand")
    raw = raw_opencv(G, e2h.T_cam_board, "tsai")
    ours = solve_handeye(e2h.T_base_tcp, e2h.T_cam_board, "eye-to-hand", "tsai")
    assert error_mm_deg(raw, e2h.X)[0] > 100.0
    mm, deg = error_mm_deg(ours, e2h.X)
    assert mm < 1e-3 and deg < 1e-4
    for method in ("park", "horaud", "andreff", "daniilidis"):
        assert error_mm_deg(raw_opencv(G, e2h.T_cam_board, method), e2h.X)[0] < 1e-3


def test_residuals_expose_the_raw_tsai_answer(e2h_dir: Path, e2h: Dataset) -> None:
    folder = load_folder(e2h_dir)
    cfg = CalibrationConfig()
    det = detect_folder(folder, cfg)
    ours = solve_detections(det, folder, "eye-to-hand", "tsai", cfg, refine_result=False)
    raw = raw_opencv_tsai(det, folder, "eye-to-hand", ours.used)
    assert raw is not None
    X_raw, q_raw = raw
    assert error_mm_deg(X_raw, e2h.X)[0] > 5.0 and error_mm_deg(ours.X, e2h.X)[0] < EXACT_MM
    assert q_raw.reprojection.mean > 3 * ours.quality.reprojection.mean
    assert q_raw.position.mean > 2 * ours.quality.position.mean


def test_all_prints_the_methods_side_by_side(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = solve(capsys, str(e2h_dir), "--method", "all", "--out", str(tmp_path / "all.yaml"))
    assert rc == 0
    table = out[out.index("by every method"):]
    for method in METHODS:
        assert f"\n{method} " in table and f"{method} + refined" in table
    assert "tsai raw OpenCV" in table and "written: tsai" in out


def test_the_output_is_a_camera_calibration_file(e2h_dir: Path, e2h: Dataset, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "left.yaml"
    assert solve(capsys, str(e2h_dir), "--out", str(out))[0] == 0
    calib = load_calibration(out, "left")
    assert error_mm_deg(calib.T_base_cam, e2h.X)[0] < EXACT_MM
    import yaml

    data = yaml.safe_load(out.read_text())
    for key in ("setup", "method", "camera", "T_base_cam", "T_tcp_board", "residuals", "samples_used",
                "samples_rejected", "created", "K", "dist", "width", "height"):
        assert key in data, key
    for key in ("position_mm", "rotation_deg", "reprojection_px"):
        assert set(data["residuals"][key]) == {"mean", "max"}
    assert data["camera"] == "left" and len(data["samples_used"]) == 20


def test_eye_in_hand_output_keys(eih_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "wrist.yaml"
    assert solve(capsys, str(eih_dir), "--setup", "eye-in-hand", "--out", str(out))[0] == 0
    import yaml

    data = yaml.safe_load(out.read_text())
    assert "T_tcp_cam" in data and "T_base_board" in data and "T_base_cam" not in data


@pytest.mark.parametrize("setup", ["eye-to-hand", "eye-in-hand"])
def test_within_the_stated_bound_with_half_a_pixel_of_noise(setup: str, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    ds = eye_to_hand(20, seed=5) if setup == "eye-to-hand" else eye_in_hand(20, seed=5)
    folder = write_dataset(ds, tmp_path / "noisy", corner_noise_px=0.5, blur_sigma=0.7, grey_noise=2.0, seed=1)
    out = tmp_path / "noisy.yaml"
    rc, stdout, _ = solve(capsys, str(folder), "--setup", setup, "--out", str(out))
    assert rc == 0, stdout
    mm, deg = error_mm_deg(load_result(out).X, ds.X)
    assert mm < NOISY_MM and deg < NOISY_DEG, (mm, deg)


def test_a_swapped_tcp_pose_is_flagged_and_left_out(e2h_dir: Path, e2h: Dataset, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "swapped")
    a, b = folder / "samples" / "004.json", folder / "samples" / "013.json"
    ta, tb = a.read_text(), b.read_text()
    a.write_text(tb)
    b.write_text(ta)
    out = tmp_path / "swapped.yaml"
    rc, stdout, _ = solve(capsys, str(folder), "--out", str(out))
    assert rc == 0
    assert "left out: sample 004: outlier" in stdout and "left out: sample 013: outlier" in stdout
    res = load_result(out)
    assert error_mm_deg(res.X, e2h.X)[0] < EXACT_MM
    import yaml

    data = yaml.safe_load(out.read_text())
    assert sorted(r["sample"] for r in data["samples_rejected"]) == [4, 13]


def test_residuals_flag_a_corrupted_sample_without_rejection(e2h_dir: Path, tmp_path: Path) -> None:
    folder = copy_folder(e2h_dir, tmp_path / "shifted")
    p = folder / "samples" / "007.json"
    pose = json.loads(p.read_text())["tcp_pose"]
    pose[0] += 0.02  # a 2 cm error in one robot pose
    p.write_text(json.dumps({"tcp_pose": pose}))
    f = load_folder(folder)
    cfg = CalibrationConfig(max_outlier_fraction=0.0)
    sol = solve_detections(detect_folder(f, cfg), f, "eye-to-hand", "tsai", cfg)
    worst = max(sol.quality.samples, key=lambda r: r.position_mm)
    assert worst.stem == "007" and worst.position_mm > 10.0
    assert any("still exceed" in w for w in sol.warnings)


def test_weak_rotations_are_warned(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ds = eye_to_hand(12, seed=3, max_rot_deg=3.0)
    folder = write_dataset(ds, tmp_path / "weak")
    rc, _, err = solve(capsys, str(folder), "--out", str(tmp_path / "weak.yaml"))
    assert rc == 0
    assert "warning: the poses span only" in err and "warning: the poses rotate mainly about one axis" in err


def test_the_wrong_setup_is_warned(eih_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = solve(capsys, str(eih_dir), "--setup", "eye-to-hand", "--no-refine", "--out", str(tmp_path / "wrong.yaml"))
    assert rc == 0 and "check --setup" in err
