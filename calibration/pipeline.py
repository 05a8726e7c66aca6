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
from calibration.solver import Setup, SolveError, opencv_inputs, refine, solve_handeye
from handover.errors import InputError
from handover.types import Mat4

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
    X: Mat4  # T_base_cam (eye-to-hand) or T_tcp_cam (eye-in-hand): the final result
    quality: Quality  # of X over the samples used; quality.Z is T_tcp_board or T_base_board
    used: tuple[str, ...]
    rejected: tuple[tuple[str, str], ...]  # outliers and samples without the board, with why
    diversity: Diversity
    warnings: tuple[str, ...] = field(default_factory=tuple)
    refined: bool = False
    X_linear: Mat4 | None = None  # the closed-form method's own answer (before the refinement)
    linear_quality: Quality | None = None  # its residuals: they expose a closed-form solve gone wrong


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


def _excess(r: SampleResidual, limits: tuple[float, float, float]) -> float:
    """How far a sample exceeds the outlier limits (> 1: an outlier)."""
    return max(r.position_mm / limits[0], r.rotation_deg / limits[1], r.reprojection_px / limits[2])


def solve_detections(det: Detections, folder: SampleFolder, setup: Setup, method: str,
                     cfg: CalibrationConfig, *, refine_result: bool = True) -> Solution:
    """Closed-form solve by ``method``, then (``refine_result``) the joint reprojection refinement
    of X and the board pose; then leave out the worst outlier and solve again while any sample
    exceeds the limits. Raises ``InputError`` for too few samples or degenerate motions."""
    items = list(det.found)
    n_total = len(folder.samples)
    if len(items) < cfg.min_samples:
        raise InputError(f"only {len(items)} of the {n_total} samples in {folder.root} show the board with at least "
                         f"{cfg.min_corners} corners; hand-eye calibration needs at least {cfg.min_samples} "
                         f"(15 to 25 give a good result): capture more")
    div, warnings = check_diversity([d.sample.T_base_tcp for d in items], cfg)
    intr = folder.intrinsics
    centre = folder.board.centre_m()
    max_reject = int(np.floor(cfg.max_outlier_fraction * len(items)))
    rejected: list[tuple[str, str]] = []
    while True:
        poses = [d.sample.T_base_tcp for d in items]
        views = [d.view for d in items]
        stems = [d.sample.stem for d in items]
        G = opencv_inputs(poses, setup)
        try:
            X_lin = solve_handeye(poses, [v.T_cam_board for v in views], setup, method)
            q_lin = evaluate(X_lin, G, views, stems, intr.K, intr.dist, centre)
            X, q = X_lin, q_lin
            if refine_result:
                X, Z = refine(X_lin, q_lin.Z, G, [v.object_points for v in views], [v.image_points for v in views],
                              intr.K, intr.dist)
                q = evaluate(X, G, views, stems, intr.K, intr.dist, centre, Z=Z)
        except SolveError as exc:
            raise InputError(f"{folder.root}: {exc}") from None
        limits = _limits(q, cfg)
        excess = [_excess(r, limits) for r in q.samples]
        worst = int(np.argmax(excess))
        if excess[worst] <= 1.0:
            break
        if len(rejected) >= max_reject or len(items) - 1 < cfg.min_samples:
            warnings.append(f"{sum(e > 1.0 for e in excess)} samples still exceed the outlier limits but no more may "
                            f"be left out (max_outlier_fraction {cfg.max_outlier_fraction}, min_samples "
                            f"{cfg.min_samples}): the result is suspect")
            break
        r = q.samples[worst]
        why = f"outlier ({r.position_mm:.1f} mm, {r.rotation_deg:.2f} deg, {r.reprojection_px:.1f} px)"
        logger.info("%s: sample %s left out: %s", method, r.stem, why)
        rejected.append((r.stem, why))
        del items[worst]
    if q.reprojection.mean > SUSPECT_REPROJECTION_FACTOR * cfg.outlier_reprojection_px:
        warnings.append(f"every sample reprojects badly ({q.reprojection.mean:.1f} px on average), so the result is "
                        f"wrong: check --setup "
                        f"(eye-to-hand: board on the gripper; eye-in-hand: camera on the wrist), that tcp_pose is in "
                        f"metres and radians, and camera.yaml")
    if refine_result:
        shift_mm = 1000.0 * float(np.linalg.norm(X[:3, 3] - X_lin[:3, 3]))
        if q_lin.reprojection.mean > LINEAR_SUSPECT_FACTOR * max(q.reprojection.mean, 0.1):
            warnings.append(f"{method}'s closed-form answer reprojects {q_lin.reprojection.mean:.1f} px on average "
                            f"against {q.reprojection.mean:.2f} px after the refinement ({shift_mm:.1f} mm apart): "
                            f"{method} alone would have been wrong here")
    return Solution(setup, method, X, q, tuple(stems), tuple(rejected) + det.dropped, div, tuple(warnings),
                    refine_result, X_lin, q_lin)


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
