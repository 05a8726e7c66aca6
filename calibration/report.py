"""Text the CLI prints: per-sample residual tables, the transform, methods side by side."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.check import CrossRow
from calibration.config import CalibrationConfig
from calibration.pipeline import Solution
from calibration.quality import Quality
from calibration.result import KEYS
from core.geometry import rotation_angle
from core.types import Mat4


def transform_lines(name: str, T: Mat4) -> list[str]:
    rv = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    lines = [f"{name}: t = [{T[0, 3]:+.4f}, {T[1, 3]:+.4f}, {T[2, 3]:+.4f}] m, rotation {np.rad2deg(np.linalg.norm(rv)):.3f} deg "
             f"(rotvec [{rv[0]:+.5f}, {rv[1]:+.5f}, {rv[2]:+.5f}] rad; rpy xyz [{rpy[0]:+.2f}, {rpy[1]:+.2f}, {rpy[2]:+.2f}] deg)"]
    lines += ["    " + "  ".join(f"{v:+.6f}" for v in row) for row in T]
    return lines


def residual_table(q: Quality, cfg: CalibrationConfig, *, flag_with: str = "outlier") -> list[str]:
    lines = [f"{'sample':>8} {'pos mm':>8} {'rot deg':>8} {'reproj px':>9}"]
    for r in q.samples:
        bad = (r.position_mm > cfg.outlier_position_mm or r.rotation_deg > cfg.outlier_rotation_deg
               or r.reprojection_px > cfg.outlier_reprojection_px)
        lines.append(f"{r.stem:>8} {r.position_mm:8.3f} {r.rotation_deg:8.4f} {r.reprojection_px:9.3f}"
                     + (f"  <- {flag_with}" if bad else ""))
    lines.append(summary_line(q))
    return lines


def summary_line(q: Quality) -> str:
    p, r, px = q.position, q.rotation, q.reprojection
    return (f"residuals: position {p.mean:.3f} mm mean, {p.max:.3f} max; rotation {r.mean:.4f} deg mean, {r.max:.4f} max; "
            f"reprojection {px.mean:.3f} px mean, {px.max:.3f} max")


def uncertainty_lines(sol: Solution) -> list[str]:
    u = sol.uncertainty
    if u is None:
        return []
    p, r = u.position_mm, u.rotation_deg
    src = f"the reprojection Jacobian at {u.sigma_px:.2f} px corner noise" if u.source.startswith("reprojection") \
        else u.source
    return [f"uncertainty (1 sd, camera axes x right / y down / z optical axis, from {src}): "
            f"position {p[0]:.2f} / {p[1]:.2f} / {p[2]:.2f} mm, rotation {r[0]:.3f} / {r[1]:.3f} / {r[2]:.3f} deg; "
            f"weakest direction {u.weakest_position_mm:.2f} mm"]


def solution_lines(sol: Solution, cfg: CalibrationConfig, total: int) -> list[str]:
    x_key, z_key = KEYS[sol.setup]
    how = f"{sol.method} + reprojection refinement" if sol.refined else sol.method
    if sol.refinement_run and not sol.refined:
        how += " (closed form kept: the refinement predicts left-out images worse)"
    lines = [f"{how} ({sol.setup}): {len(sol.used)} of {total} samples used"]
    lines += residual_table(sol.quality, cfg)
    if sol.refinement_run and sol.X_refined is not None and sol.X_linear is not None and sol.linear_quality is not None:
        dp = 1000 * float(np.linalg.norm(sol.X_refined[:3, 3] - sol.X_linear[:3, 3]))
        dr = np.rad2deg(rotation_angle(sol.X_refined[:3, :3], sol.X_linear[:3, :3]))
        other = sol.linear_quality if sol.refined else sol.refined_quality
        name = f"{sol.method} alone (closed form)" if sol.refined else "refined (not kept)"
        if other is not None:
            lines.append(f"{name}: {summary_line(other)}; the refinement moved {x_key} by {dp:.2f} mm, {dr:.3f} deg")
    if sol.held_out is not None:
        h = sol.held_out
        ref = "" if h.refined_px is None else f", refined {h.refined_px:.3f} px"
        failed = f", {h.failed_folds} folds unsolvable" if h.failed_folds else ""
        lines.append(f"held-out corner error ({h.folds}-fold{failed}, images left out of the solve): closed form "
                     f"{h.closed_form_px:.3f} px{ref}; written: {'refined' if sol.refined else 'closed form'}")
    lines += uncertainty_lines(sol)
    for stem, why in sol.rejected:
        lines.append(f"left out: sample {stem}: {why}")
    d = sol.diversity
    lines.append(f"motion: {d.span_deg:.1f} deg rotation span; spread about the principal axes "
                 f"{d.axis_spread_deg[0]:.1f} / {d.axis_spread_deg[1]:.1f} / {d.axis_spread_deg[2]:.1f} deg")
    lines += transform_lines(x_key, sol.X)
    lines += transform_lines(z_key, sol.quality.Z)
    return lines


def _row(name: str, X: Mat4, q: Quality, ref: Mat4, used: int, held_px: float | None) -> str:
    t = X[:3, 3]
    ang = np.rad2deg(rotation_angle(X[:3, :3], np.eye(3)))
    dp = 1000 * float(np.linalg.norm(X[:3, 3] - ref[:3, 3]))
    dr = np.rad2deg(rotation_angle(X[:3, :3], ref[:3, :3]))
    held = "-" if held_px is None else f"{held_px:.3f}"
    return (f"{name:<22} {t[0]:+8.4f} {t[1]:+8.4f} {t[2]:+8.4f} {ang:8.3f} {dp:10.3f} {dr:8.4f} "
            f"{q.position.mean:8.3f} /{q.position.max:8.3f} {q.rotation.mean:7.4f} /{q.rotation.max:7.4f} "
            f"{q.reprojection.mean:8.3f} /{q.reprojection.max:8.3f} {held:>9} {used:5d}")


def methods_table(solutions: Sequence[Solution], chosen: Solution,
                  raw_tsai: tuple[Mat4, Quality] | None = None) -> list[str]:
    """Every method side by side: its closed-form answer and (when refined) the refined one, with
    their held-out corner errors; ``*`` marks the answer each method keeps; distances are to the
    written result."""
    x_key = KEYS[chosen.setup][0]
    head = (f"{'method':<22} {'x m':>8} {'y m':>8} {'z m':>8} {'rot deg':>8} {'d mm':>10} {'d deg':>8} "
            f"{'pos mm mean/max':>17} {'rot deg mean/max':>16} {'reproj px mean/max':>18} {'held-out':>9} {'used':>5}")
    lines = [f"{x_key} by every method (d: distance to the written result; held-out: RMS px of the corners "
             f"of images left out of the solve, k-fold; *: the answer the method keeps)", head]
    for s in solutions:
        h = s.held_out
        if s.X_linear is not None and s.linear_quality is not None:
            mark = "" if s.refined else " *"
            lines.append(_row(f"{s.method}{mark}", s.X_linear, s.linear_quality, chosen.X, len(s.used),
                              None if h is None else h.closed_form_px))
        if s.refinement_run and s.X_refined is not None and s.refined_quality is not None:
            mark = " *" if s.refined else ""
            lines.append(_row(f"{s.method} + refined{mark}", s.X_refined, s.refined_quality, chosen.X, len(s.used),
                              None if h is None else h.refined_px))
    if raw_tsai is not None:
        lines.append(_row("tsai raw OpenCV", raw_tsai[0], raw_tsai[1], chosen.X, len(raw_tsai[1].samples), None))
    return lines


def cross_lines(rows: Sequence[CrossRow], names: Sequence[str], limit_mm: float) -> list[str]:
    lines = [f"board placed in the base by {names[0]} and by {names[1]}, per sample seen by both:",
             f"{'sample':>8} {'mm':>8} {'deg':>8}"]
    for r in rows:
        lines.append(f"{r.stem:>8} {r.distance_mm:8.2f} {r.rotation_deg:8.3f}" + ("  <- over limit" if r.distance_mm > limit_mm else ""))
    d = np.array([r.distance_mm for r in rows])
    a = np.array([r.rotation_deg for r in rows])
    lines.append(f"disagreement: {d.mean():.2f} mm mean, {d.max():.2f} mm max; {a.mean():.3f} deg mean, {a.max():.3f} deg max "
                 f"({len(rows)} samples; limit {limit_mm} mm mean)")
    return lines
