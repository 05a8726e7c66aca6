"""Issue 17: a refinement that never makes a good answer worse, and a number that says how sure.

The side camera (``eye_to_hand_side``: 1280 x 720, 1.2 m from a 6 x 8 board of 30 mm squares,
137 deg) has one weak direction, an orbit about the board; these tests check that solve finds the
answer within the bound there, keeps the refinement only when it predicts left-out images better,
states an uncertainty that matches the errors it really makes, and gives advice that works.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

import calibration.pipeline
from calibration.board import project
from calibration.config import CalibrationConfig
from calibration.dataset import load_folder
from calibration.pipeline import detect_folder, solve_detections
from calibration.result import load_result
from calibration.solver import opencv_inputs, refine
from core.geometry import rotation_angle
from core.types import invert
from tests.calibration.helpers import error_mm_deg, solve
from tests.calibration.synthetic import Dataset, eye_to_hand_side, write_dataset

# Issue 17's bound, worst case (0.3 px corner noise, 20 samples).
BOUND_MM, BOUND_DEG = 1.5, 0.2


def test_the_side_layout_is_issue_17s_cell(side: Dataset) -> None:
    assert np.rad2deg(rotation_angle(side.X[:3, :3], np.eye(3))) == pytest.approx(137.0, abs=1e-6)
    centre = side.spec.centre_m()
    dist_m = [float(np.linalg.norm(V[:3, :3] @ centre + V[:3, 3])) for V in side.T_cam_board]
    assert 1.1 < np.median(dist_m) < 1.3
    assert side.size == (1280, 720) and side.K[0, 0] == 910.0
    assert (side.spec.squares_x, side.spec.squares_y, side.spec.square_m, side.spec.marker_m, side.spec.dictionary) == \
        (6, 8, 0.03, 0.022, "DICT_5X5_100")
    assert abs(side.Y[2, 3] + side.Y[:3, :3][2] @ centre - 0.05) < 1e-3  # the board centre 5 cm in front of the flange


def test_the_side_camera_says_how_sure_and_what_to_add(side_dir: Path, side: Dataset, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "side.yaml"
    rc, stdout, err = solve(capsys, str(side_dir), "--setup", "eye-to-hand", "--out", str(out))
    assert rc == 0, err
    mm, deg = error_mm_deg(load_result(out).X, side.X)
    data = yaml.safe_load(out.read_text())
    held = data["held_out"]
    assert held["folds"] == 6 and held["refined_px"] < held["closed_form_px"] and held["written"] == "refined"
    u = data["uncertainty"]
    assert u["source"] == "reprojection Jacobian" and len(u["position_mm"]) == 3 and len(u["rotation_deg"]) == 3
    # The stated sd is honest: the real error is within 3 of them (this seed errs by 2.6 sd along the weak direction).
    assert mm < 3.0 * u["weakest_position_mm"] and deg < 3.0 * float(np.linalg.norm(u["rotation_deg"])), (mm, deg, u)
    assert "held-out corner error (6-fold" in stdout and "uncertainty (1 sd" in stdout
    # Far from a small board the sideways shift is weak: warned, with what to add.
    assert u["weakest_position_mm"] > 0.5
    assert "weakly determined" in err and "orbit" in err and "towards the camera" in err
    assert "calibration.translation_m 0.15" in err


def test_the_side_camera_as_advised_is_within_the_bound(side: Dataset, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    # The same cell and seed captured as the warning says (--auto with translation_m 0.15).
    ds = eye_to_hand_side(20, seed=7, translation_m=0.15)
    folder = write_dataset(ds, tmp_path / "wide", corner_noise_px=0.3, blur_sigma=0.7, grey_noise=2.0, seed=7)
    out = tmp_path / "wide.yaml"
    rc, _, err = solve(capsys, str(folder), "--setup", "eye-to-hand", "--out", str(out))
    assert rc == 0, err
    mm, deg = error_mm_deg(load_result(out).X, ds.X)
    assert mm < BOUND_MM and deg < BOUND_DEG, (mm, deg)
    assert "weakly determined" not in err


def test_far_samples_are_not_rejected_for_their_pnp_depth_noise(side_dir: Path) -> None:
    # At 1.2 m a sample's own PnP depth scatters by about 2 mm, so its board position in the tool
    # frame deviates by 5 mm now and then: that is no outlier when its corners fit the chain.
    f = load_folder(side_dir)
    cfg = CalibrationConfig()
    sol = solve_detections(detect_folder(f, cfg), f, "eye-to-hand", "tsai", cfg)
    assert len(sol.used) == 20 and not sol.rejected
    assert max(r.position_mm for r in sol.quality.samples) > cfg.outlier_position_mm


def test_a_refinement_that_predicts_worse_is_not_written(e2h_dir: Path, e2h: Dataset, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    # A refinement that moves the answer the wrong way (here by 8 mm along the camera's x; its residuals
    # on the images it was fitted to say little): the closed form must be written instead.
    def wrong(X: np.ndarray, Z: np.ndarray, *args: object, **kwargs: object) -> tuple[np.ndarray, np.ndarray]:
        Xr, Zr = refine(X, Z, *args, **kwargs)  # type: ignore[arg-type]
        shift = np.eye(4)
        shift[0, 3] = 0.008
        return Xr @ shift, Zr

    monkeypatch.setattr(calibration.pipeline, "refine", wrong)
    try:  # the held-out folds refine too (the module is new with the guard)
        import calibration.holdout as holdout
    except ImportError:
        pass
    else:
        monkeypatch.setattr(holdout, "refine", wrong)
    out = tmp_path / "guarded.yaml"
    rc, stdout, err = solve(capsys, str(e2h_dir), "--out", str(out))
    assert rc == 0, err
    mm, _deg = error_mm_deg(load_result(out).X, e2h.X)
    assert mm < 2.0, mm  # the closed form's accuracy, not the 8 mm of the wrong refinement
    data = yaml.safe_load(out.read_text())
    assert data["held_out"]["written"] == "closed_form" and data["refined"] is False
    assert data["held_out"]["refined_px"] > data["held_out"]["closed_form_px"]
    assert "refinement was not kept" in err and "closed form kept" in stdout


def test_all_shows_both_held_out_errors_and_writes_the_better_predictor(e2h_dir: Path, tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "all.yaml"
    rc, stdout, _ = solve(capsys, str(e2h_dir), "--method", "all", "--out", str(out))
    assert rc == 0
    table = stdout[stdout.index("by every method"):]
    assert "held-out" in table
    for m in ("tsai", "park", "horaud", "andreff", "daniilidis"):
        closed = [line for line in table.splitlines()
                  if line.startswith(f"{m} ") and "refined" not in line and "raw" not in line]
        refined = [line for line in table.splitlines() if line.startswith(f"{m} + refined")]
        assert len(closed) == 1 and len(refined) == 1, m
        held = [float(line.split()[-2]) for line in (closed[0], refined[0])]  # the held-out column
        assert all(np.isfinite(held)), (m, held)
        assert ("*" in closed[0]) == (held[0] < held[1]), (m, held)  # each method keeps its better predictor
    data = yaml.safe_load(out.read_text())
    held = data["held_out"]
    best = min(held["closed_form_px"], held["refined_px"])
    assert held["refined_px" if data["refined"] else "closed_form_px"] == best


def _exact_views(ds: Dataset, grid: np.ndarray, rng: np.random.Generator, noise_px: float) -> list[np.ndarray]:
    return [project(V, grid, ds.K, np.zeros(5)) + rng.normal(0.0, noise_px, (len(grid), 2)) for V in ds.T_cam_board]


def test_the_stated_uncertainty_matches_the_spread_of_the_answers(side: Dataset) -> None:
    # Monte Carlo on exact corners plus 0.3 px noise: the refinement's errors, normalised by the
    # covariance solve states, have the spread of a 6-dof chi-square (mean 1 per dof).
    from calibration import uncertainty
    grid = uncertainty._grid(side.spec)
    G = opencv_inputs(side.T_base_tcp, "eye-to-hand")
    rng = np.random.default_rng(3)
    chi2 = []
    for _ in range(10):
        img = _exact_views(side, grid, rng, 0.3)
        X, Z = refine(side.X, side.Y, G, [grid] * len(G), img, side.K, np.zeros(5))
        _u, info = uncertainty.estimate(X, Z, G, [grid] * len(G), img, side.K, np.zeros(5))
        E = invert(X) @ side.X  # the truth as a right perturbation of the estimate
        e = np.concatenate([Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, 3]])
        C = np.linalg.inv(info)[:6, :6]
        chi2.append(float(e @ np.linalg.solve(C, e)) / 6.0)
    assert 0.5 < np.mean(chi2) < 1.8, chi2


def test_the_advice_shrinks_the_weak_direction_as_predicted(side: Dataset) -> None:
    from calibration import uncertainty
    grid = uncertainty._grid(side.spec)
    G = opencv_inputs(side.T_base_tcp, "eye-to-hand")
    img = _exact_views(side, grid, np.random.default_rng(4), 0.3)
    u, info = uncertainty.estimate(side.X, side.Y, G, [grid] * len(G), img, side.K, np.zeros(5))
    assert u.weakest_position_mm > CalibrationConfig().warn_position_sd_mm and u.correlation > 0.9
    tips = uncertainty.advice(u, info, side.X, side.Y, side.T_cam_board, "eye-to-hand", side.spec, side.K,
                              np.zeros(5), side.size, 0.5)
    first = tips[0]
    assert "towards the camera" in first.what and first.weakest_position_mm < 0.7 * u.weakest_position_mm
    # Do what it says: three more samples with the board 15 cm closer, as the robot would place it.
    dists = [float(np.linalg.norm(V[:3, :3] @ side.spec.centre_m() + V[:3, 3])) for V in side.T_cam_board]
    mid = side.T_cam_board[int(np.argsort(dists)[len(dists) // 2])]
    rng = np.random.default_rng(5)
    extra = []
    for _ in range(3):
        V = mid.copy()
        V[2, 3] -= 0.15
        V[:3, 3] += rng.normal(0.0, 0.005, 3)
        extra.append(V)
    poses = list(side.T_base_tcp) + [side.X @ V @ invert(side.Y) for V in extra]
    views = list(side.T_cam_board) + extra
    G2 = opencv_inputs(poses, "eye-to-hand")
    img2 = img + [project(V, grid, side.K, np.zeros(5)) + rng.normal(0.0, 0.3, (len(grid), 2)) for V in extra]
    u2, _ = uncertainty.estimate(side.X, side.Y, G2, [grid] * len(views), img2, side.K, np.zeros(5))
    assert u2.weakest_position_mm == pytest.approx(first.weakest_position_mm, rel=0.15)


def test_a_near_camera_is_not_warned(e2h_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = solve(capsys, str(e2h_dir), "--out", str(tmp_path / "near.yaml"))
    assert rc == 0 and "weakly determined" not in err
