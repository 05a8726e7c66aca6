"""Sample folder to hand-eye result: detect, PnP, check the motions, solve, reject outliers."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from calibration.board import BoardDetector, BoardView
from calibration.config import CalibrationConfig
from calibration.dataset import Sample, SampleFolder
from calibration.quality import Diversity, Quality, SampleResidual, evaluate, motion_diversity
from calibration.holdout import HeldOut, kfold
from calibration.solver import Setup, SolveError, opencv_inputs, refine, solve_handeye
from calibration.uncertainty import Candidate, Uncertainty, advice, auto_advice, bootstrap, estimate
from core.errors import InputError
from core.types import Mat4, invert

logger = logging.getLogger(__name__)

# The closed-form answer is reported as wrong when it reprojects this many times worse than the refined one.
LINEAR_SUSPECT_FACTOR = 10.0
# The whole result is suspect when the mean reprojection error exceeds this many outlier limits.
SUSPECT_REPROJECTION_FACTOR = 3.0


@dataclass(frozen=True)
class Detected:
    sample: Sample
    view: BoardView


@dataclass(frozen=True)
class Detections:
    found: tuple[Detected, ...]
    dropped: tuple[tuple[str, str], ...]  # (stem, why)


def detect_folder(folder: SampleFolder, cfg: CalibrationConfig) -> Detections:
    """Find the board and its PnP pose in every image. Raises ``InputError`` for an unreadable
    image, or when no image shows the board."""
    detector = BoardDetector(folder.board)
    intr = folder.intrinsics
    found: list[Detected] = []
    dropped: list[tuple[str, str]] = []
    markers_seen = 0
    for s in folder.samples:
        img = folder.load_image(s)
        view = detector.detect(img, intr.K, intr.dist, cfg.min_corners)
        markers_seen += detector.last_markers
        if view is None:
            n = detector.find_corners(img)[0].shape[0] if detector.last_markers else 0
            why = (f"{n} board corners (< {cfg.min_corners})" if detector.last_markers else "board not found")
            dropped.append((s.stem, why))
            logger.info("sample %s dropped: %s", s.stem, why)
            continue
        found.append(Detected(s, view))
    if not found:
        b = folder.board
        what = f"{b.type} {b.squares_x}x{b.squares_y}" + (f" {b.dictionary}" if b.type == "charuco" else "")
        hint = (" (markers were seen, so squares_x/squares_y, marker_m or legacy_pattern do not match the print)"
                if markers_seen else "")
        raise InputError(f"the board of {folder.root / 'board.yaml'} ({what}) was found in none of the "
                         f"{len(folder.samples)} images of {folder.root / 'samples'}{hint}; check board.yaml "
                         f"against the printed board")
    return Detections(tuple(found), tuple(dropped))


@dataclass(frozen=True)
class Solution:
    setup: Setup
    method: str
    X: Mat4  # T_base_cam (eye-to-hand) or T_tcp_cam (eye-in-hand): the written result
    quality: Quality  # of X over the samples used; quality.Z is T_tcp_board or T_base_board
    used: tuple[str, ...]
    rejected: tuple[tuple[str, str], ...]  # outliers and samples without the board, with why
    diversity: Diversity
    warnings: tuple[str, ...] = field(default_factory=tuple)
    refined: bool = False  # X is the refined answer (the refinement ran and predicts held-out images better)
    X_linear: Mat4 | None = None  # the closed-form method's own answer (before the refinement)
    linear_quality: Quality | None = None  # its residuals: they expose a closed-form solve gone wrong
    refinement_run: bool = False
    X_refined: Mat4 | None = None  # the refinement's answer, written or not
    refined_quality: Quality | None = None
    held_out: HeldOut | None = None
    uncertainty: Uncertainty | None = None
    advice: tuple[Candidate, ...] = field(default_factory=tuple)

    @property
    def held_out_px(self) -> float:
        """The held-out corner error of the written answer (inf when unknown)."""
        if self.held_out is None:
            return float("inf")
        if self.refined and self.held_out.refined_px is not None:
            return self.held_out.refined_px
        return self.held_out.closed_form_px


def check_diversity(T_base_tcp: Sequence[Mat4], cfg: CalibrationConfig) -> tuple[Diversity, list[str]]:
    """The motion check: raises ``InputError`` for rotations about one axis only, else warnings."""
    div = motion_diversity(T_base_tcp)
    second = div.axis_spread_deg[1]
    if second < cfg.min_axis_spread_deg:
        raise InputError(f"the robot poses rotate about one axis only (RMS spread {second:.2f} deg about the "
                         f"second axis, at least {cfg.min_axis_spread_deg} deg needed), so the hand-eye transform is "
                         f"undetermined; capture poses tilted about two or three axes")
    warnings = []
    if second < cfg.warn_axis_spread_deg:
        warnings.append(f"the poses rotate mainly about one axis (spread {second:.1f} deg about the second, "
                        f"{div.axis_spread_deg[2]:.1f} deg about the third); tilt about more axes for a sound result")
    if div.span_deg < cfg.warn_span_deg:
        warnings.append(f"the poses span only {div.span_deg:.1f} deg of rotation (want {cfg.warn_span_deg} deg or more)")
    return div, warnings


def _limits(q: Quality, cfg: CalibrationConfig) -> tuple[float, float, float]:
    """Outlier limits: the configured thresholds, raised to ``outlier_median_factor`` times the
    median where every sample is that noisy (then the whole set is suspect, not one sample)."""
    f = cfg.outlier_median_factor
    med = [float(np.median([getattr(r, k) for r in q.samples])) for k in ("position_mm", "rotation_deg", "reprojection_px")]
    return (max(cfg.outlier_position_mm, f * med[0]), max(cfg.outlier_rotation_deg, f * med[1]),
            max(cfg.outlier_reprojection_px, f * med[2]))


def _excess(r: SampleResidual, limits: tuple[float, float, float], refined: bool) -> float:
    """How far a sample exceeds the outlier limits (> 1: an outlier). A refined answer is judged
    by the reprojection through the chain alone: the position and rotation residuals go through the
    sample's own PnP pose, whose depth and tilt are noisy for a small board far away (about 2 mm and
    0.5 deg at 1.2 m), so they would reject good samples; a wrong robot pose or a moved board shows
    in the reprojection as well."""
    if refined:
        return r.reprojection_px / limits[2]
    return max(r.position_mm / limits[0], r.rotation_deg / limits[1], r.reprojection_px / limits[2])


@dataclass(frozen=True)
class _Fit:
    X_lin: Mat4
    q_lin: Quality
    X: Mat4  # the refined answer (the closed form when not refined)
    q: Quality


def _fit(items: Sequence[Detected], folder: SampleFolder, setup: Setup, method: str, refine_result: bool) -> _Fit:
    """Closed form, then (``refine_result``) the reprojection refinement. Raises ``InputError``."""
    poses = [d.sample.T_base_tcp for d in items]
    views = [d.view for d in items]
    stems = [d.sample.stem for d in items]
    intr = folder.intrinsics
    centre = folder.board.centre_m()
    G = opencv_inputs(poses, setup)
    try:
        X_lin = solve_handeye(poses, [v.T_cam_board for v in views], setup, method)
        q_lin = evaluate(X_lin, G, views, stems, intr.K, intr.dist, centre)
        if not refine_result:
            return _Fit(X_lin, q_lin, X_lin, q_lin)
        X, Z = refine(X_lin, q_lin.Z, G, [v.object_points for v in views], [v.image_points for v in views],
                      intr.K, intr.dist)
    except SolveError as exc:
        raise InputError(f"{folder.root}: {exc}") from None
    return _Fit(X_lin, q_lin, X, evaluate(X, G, views, stems, intr.K, intr.dist, centre, Z=Z))


def _reject_outliers(items: list[Detected], folder: SampleFolder, setup: Setup, method: str, cfg: CalibrationConfig,
                     refine_result: bool, warnings: list[str]) -> tuple[_Fit, list[tuple[str, str]]]:
    """Solve, leave out the worst outlier, solve again while any sample exceeds the limits
    (``items`` keeps the samples used). Judged on the refined answer when refining."""
    max_reject = int(np.floor(cfg.max_outlier_fraction * len(items)))
    rejected: list[tuple[str, str]] = []
    while True:
        fit = _fit(items, folder, setup, method, refine_result)
        limits = _limits(fit.q, cfg)
        excess = [_excess(r, limits, refine_result) for r in fit.q.samples]
        worst = int(np.argmax(excess))
        if excess[worst] <= 1.0:
            return fit, rejected
        if len(rejected) >= max_reject or len(items) - 1 < cfg.min_samples:
            warnings.append(f"{sum(e > 1.0 for e in excess)} samples still exceed the outlier limits but no more may "
                            f"be left out (max_outlier_fraction {cfg.max_outlier_fraction}, min_samples "
                            f"{cfg.min_samples}): the result is suspect")
            return fit, rejected
        r = fit.q.samples[worst]
        why = f"outlier ({r.position_mm:.1f} mm, {r.rotation_deg:.2f} deg, {r.reprojection_px:.1f} px)"
        logger.info("%s: sample %s left out: %s", method, r.stem, why)
        rejected.append((r.stem, why))
        del items[worst]


def _weak_warning(u: Uncertainty, tips: Sequence[Candidate], cfg: CalibrationConfig, setup: Setup) -> str | None:
    """A warning with advice when the camera's pose is weakly determined in some direction, else None."""
    axes = ("x (right)", "y (down)", "z (optical axis)")
    weak_p = [f"{axes[k]} {v:.2f} mm" for k, v in enumerate(u.position_mm) if v > cfg.warn_position_sd_mm]
    weak_r = [f"about {axes[k]} {v:.3f} deg" for k, v in enumerate(u.rotation_deg) if v > cfg.warn_rotation_sd_deg]
    if not weak_p and not weak_r:
        return None
    what = "; ".join(weak_p + weak_r)
    d = u.weakest_direction
    orbit = (" - the camera shifting sideways while turning back onto the board (an orbit about it), which a "
             "far, small board barely shows" if u.correlation > 0.9 else "")
    tip = "; or ".join(f"{c.what} (predicted weakest sd {c.weakest_position_mm:.2f} mm, {c.max_rotation_deg:.3f} deg)"
                       for c in tips)
    return (f"the camera's pose is weakly determined (one standard deviation along the camera axes, by "
            f"{u.source}: {what}; "
            f"limits calibration.warn_position_sd_mm {cfg.warn_position_sd_mm}, warn_rotation_sd_deg "
            f"{cfg.warn_rotation_sd_deg}); the weakest direction is [{d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}] in the "
            f"camera frame at {u.weakest_position_mm:.2f} mm{orbit}. To pin it down: "
            f"{tip or 'spread the poses further'}")


def solve_detections(det: Detections, folder: SampleFolder, setup: Setup, method: str,
                     cfg: CalibrationConfig, *, refine_result: bool = True) -> Solution:
    """Closed-form solve by ``method``, then (``refine_result``) the joint reprojection refinement
    of X and the board pose; leave out outliers one by one; then the k-fold held-out test: the
    refined answer is written only when it predicts left-out images better than the closed form.
    Raises ``InputError`` for too few samples or degenerate motions."""
    items = list(det.found)
    n_total = len(folder.samples)
    if len(items) < cfg.min_samples:
        raise InputError(f"only {len(items)} of the {n_total} samples in {folder.root} show the board with at least "
                         f"{cfg.min_corners} corners; hand-eye calibration needs at least {cfg.min_samples} "
                         f"(15 to 25 give a good result): capture more")
    div, warnings = check_diversity([d.sample.T_base_tcp for d in items], cfg)
    fit, rejected = _reject_outliers(items, folder, setup, method, cfg, refine_result, warnings)
    intr = folder.intrinsics
    poses = [d.sample.T_base_tcp for d in items]
    views = [d.view for d in items]
    held = kfold(poses, views, setup, method, intr.K, intr.dist, folder.board.centre_m(), cfg.holdout_folds,
                 refine_result)
    use_refined = refine_result and held.refined_better
    X, q = (fit.X, fit.q) if use_refined else (fit.X_lin, fit.q_lin)
    if refine_result and not use_refined:
        warnings.append(f"the reprojection refinement was not kept: it predicts left-out images worse than {method}'s "
                        f"closed form ({held.refined_px:.3f} px against {held.closed_form_px:.3f} px, "
                        f"{held.folds}-fold)")
    G = opencv_inputs(poses, setup)
    u, info = estimate(X, q.Z, G, [v.object_points for v in views], [v.image_points for v in views], intr.K, intr.dist)
    if not use_refined:  # the Jacobian describes the least-squares fit, not a closed-form answer
        # Each resample is solved near the full data's answer (one Tsai solve instead of its frame search).
        u = bootstrap(X, lambda idx: solve_handeye([poses[i] for i in idx], [views[i].T_cam_board for i in idx],
                                                   setup, method, near=X), len(items), u.sigma_px)
    tips: tuple[Candidate, ...] = ()
    if max(u.position_mm) > cfg.warn_position_sd_mm or max(u.rotation_deg) > cfg.warn_rotation_sd_deg:
        Vs = [invert(X) @ invert(g) @ q.Z for g in G]
        size = (intr.width, intr.height)
        tips = tuple(advice(u, info, X, q.Z, Vs, setup, folder.board, intr.K, intr.dist, size, cfg.warn_position_sd_mm))
        again = auto_advice(X, q.Z, poses, setup, folder.board, intr.K, intr.dist, size, u.sigma_px, cfg,
                            cfg.warn_position_sd_mm)
        tips += (again,) if again else ()
        w = _weak_warning(u, tips, cfg, setup)
        if w:
            warnings.append(w)
    if q.reprojection.mean > SUSPECT_REPROJECTION_FACTOR * cfg.outlier_reprojection_px:
        warnings.append(f"every sample reprojects badly ({q.reprojection.mean:.1f} px on average), so the result is "
                        f"wrong: check --setup "
                        f"(eye-to-hand: board on the gripper; eye-in-hand: camera on the wrist), that tcp_pose is in "
                        f"metres and radians, and camera.yaml")
    if use_refined and fit.q_lin.reprojection.mean > LINEAR_SUSPECT_FACTOR * max(q.reprojection.mean, 0.1):
        shift_mm = 1000.0 * float(np.linalg.norm(X[:3, 3] - fit.X_lin[:3, 3]))
        warnings.append(f"{method}'s closed-form answer reprojects {fit.q_lin.reprojection.mean:.1f} px on average "
                        f"against {q.reprojection.mean:.2f} px after the refinement ({shift_mm:.1f} mm apart): "
                        f"{method} alone would have been wrong here")
    stems = tuple(d.sample.stem for d in items)
    return Solution(setup, method, X, q, stems, tuple(rejected) + det.dropped, div, tuple(warnings), use_refined,
                    fit.X_lin, fit.q_lin, refine_result, fit.X if refine_result else None,
                    fit.q if refine_result else None, held, u, tips)


def raw_opencv_tsai(det: Detections, folder: SampleFolder, setup: Setup, stems: Sequence[str]) -> tuple[Mat4, Quality] | None:
    """OpenCV's Tsai without the auxiliary frame on the samples ``stems``, with its residuals
    (shown beside the guarded one); None when OpenCV fails outright."""
    from calibration.solver import raw_opencv

    items = [d for d in det.found if d.sample.stem in set(stems)]
    G = opencv_inputs([d.sample.T_base_tcp for d in items], setup)
    try:
        X = raw_opencv(G, [d.view.T_cam_board for d in items], "tsai")
    except SolveError:
        return None
    intr = folder.intrinsics
    return X, evaluate(X, G, [d.view for d in items], [d.sample.stem for d in items], intr.K, intr.dist,
                       folder.board.centre_m())
