"""``handover eval-perception``: the RGB observer on a lab's own recording, frame by frame, with figures.

    handover eval-perception --recording DIR [--reference FILE] [--masks DIR] [--out DIR] [--config FILE]

Every stereo frame of the recording (image folders, videos, RealSense files; read in lockstep, all
frames) goes through the configured ``RGBObserver``. Per frame and view: hand found, object found,
the mask's IoU against a ground-truth mask (``--masks DIR``: ``DIR/<camera>/<frame>.png``, frame
numbered from 0 in any zero padding, non-zero = object); per frame: valid (a pair in every view and
the triangulation check passed), the worst reprojection error, where the wrist came from, the
spread of the views' own (PnP) wrists and their largest distance from the triangulated one, the
object centroid and its error against a reference (``--reference FILE``: a JSON list of
``{"frame": i, "centroid_base": [x, y, z]}``, base frame, metres), the height of the object
(upright: its masks' top and bottom points triangulated) from the chain's masks and, with
``--masks``, from the ground-truth masks. Written to ``--out`` (default
``<recording>/perception_eval``): ``frames.csv``, ``summary.json``, ``plots.png``; the summary
table is printed.

Raises ``InputError`` (exit 2) naming the file for a missing or malformed reference, mask or recording.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.errors import InputError
from core.types import CameraCalibration, StereoFrame
from perception.triangulation import triangulate_points

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- inputs
def load_reference(path: str | Path) -> dict[int, NDArray[np.float64]]:
    """``{frame: centroid_base}`` from a JSON list of ``{"frame", "centroid_base"}``."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"--reference {p}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"--reference {p}: not readable JSON ({exc.__class__.__name__})") from None
    if not isinstance(data, list):
        raise InputError(f"--reference {p}: must be a JSON list of {{\"frame\", \"centroid_base\"}}")
    out: dict[int, NDArray[np.float64]] = {}
    for k, item in enumerate(data):
        try:
            frame = int(item["frame"])
            c = np.asarray(item["centroid_base"], dtype=np.float64)
        except (TypeError, KeyError, ValueError):
            raise InputError(f"--reference {p}: entry {k} needs an integer frame and a centroid_base [x, y, z]") from None
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputError(f"--reference {p}: entry {k}: centroid_base must be 3 finite numbers (m)")
        out[frame] = c
    return out


def index_masks(root: str | Path, names: Sequence[str]) -> dict[str, dict[int, Path]]:
    """``{camera: {frame: path}}`` of a ground-truth mask folder."""
    r = Path(root)
    if not r.is_dir():
        raise InputError(f"--masks {r}: no such folder (it holds <camera>/<frame>.png)")
    out: dict[str, dict[int, Path]] = {}
    for n in names:
        files: dict[int, Path] = {}
        for f in sorted((r / n).glob("*.png")) if (r / n).is_dir() else []:
            if f.stem.isdigit():
                files[int(f.stem)] = f
        out[n] = files
    if not any(out.values()):
        raise InputError(f"--masks {r}: no <camera>/<frame>.png for the cameras {list(names)}")
    return out


def read_mask(path: Path, calib: CameraCalibration) -> NDArray[np.bool_]:
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise InputError(f"--masks: {path} is not a readable image")
    if m.ndim == 3:
        m = m.max(axis=2)
    if m.shape != (calib.height, calib.width):
        raise InputError(f"--masks: {path} is {m.shape[1]}x{m.shape[0]}, camera {calib.name} is "
                         f"{calib.width}x{calib.height}")
    return m > 0


# ----------------------------------------------------------------------------- geometry
def iou(a: NDArray[np.bool_] | None, b: NDArray[np.bool_]) -> float:
    """Intersection over union; NaN where both are empty (nothing to find, nothing found)."""
    if a is None:
        return 0.0 if np.any(b) else float("nan")
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b)) / union if union else float("nan")


def height_m(calibs: Sequence[CameraCalibration], masks: Sequence[NDArray[np.bool_] | None],
             rows: int = 2) -> float | None:
    """The height of an upright object: the masks' top and bottom points (the mean pixel of their top
    and bottom ``rows`` rows) triangulated, and their distance; None without two masks. (A two-view
    visual hull is no measure of height: its cones' intersection reaches far above and below.)"""
    pairs = [(c, m) for c, m in zip(calibs, masks) if m is not None and np.any(m)]
    if len(pairs) < 2:
        return None
    px = np.full((len(pairs), 2, 2), np.nan)
    for i, (_, m) in enumerate(pairs):
        ys, xs = np.nonzero(m)
        top, bottom = ys <= ys.min() + rows - 1, ys >= ys.max() - rows + 1
        px[i, 0] = xs[top].mean(), ys[top].mean()
        px[i, 1] = xs[bottom].mean(), ys[bottom].mean()
    points, _ = triangulate_points([c for c, _ in pairs], px)
    if not np.all(np.isfinite(points)):
        return None
    return float(np.linalg.norm(points[0] - points[1]))


# ----------------------------------------------------------------------------- the run
@dataclass
class EvalResult:
    rows: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    out_dir: Path | None = None


def recording_frames(recording: Path, max_frames: int | None):  # noqa: ANN202 - a generator of StereoFrame
    """The stereo frames of a recording folder in lockstep (every frame, as fast as read)."""
    from perception.cameras.base import EndOfStream
    from perception.cameras.recording import make_recording_cameras

    cams = make_recording_cameras(recording, speed=0.0)
    for c in cams:
        c.open()
    try:
        i = 0
        while max_frames is None or i < max_frames:
            try:
                frames = tuple(c.read(timeout_s=10.0) for c in cams)
            except EndOfStream:
                return
            yield StereoFrame(i, frames[0].t_s, frames, tuple(c.calibration for c in cams))
            i += 1
    finally:
        for c in cams:
            c.close()


def _frame_row(frame: StereoFrame, obs: Any, details: Sequence[Any], gt: dict[str, NDArray[np.bool_]],
               ref: NDArray[np.float64] | None, heights: bool) -> dict[str, Any]:
    row: dict[str, Any] = {"frame": frame.index}
    for v in obs.views:
        row[f"{v.camera}_hand"] = int(v.hand_box is not None)
        row[f"{v.camera}_object"] = int(v.object_box is not None)
        if v.camera in gt:
            row[f"{v.camera}_iou"] = round(iou(v.object_mask, gt[v.camera]), 4)
    row["hand_all_views"] = int(all(v.hand_box is not None for v in obs.views))
    row["valid"] = int(obs.valid)
    rep = [e for e in obs.reprojection_px if math.isfinite(e)]
    row["reprojection_px"] = round(max(rep), 3) if rep else None
    row["wrist_source"] = obs.wrist_source
    # The views' own PnP wrists, also those the observer dropped for disagreeing with the triangulation.
    wr = [d.wrist_pnp[:3, 3] for d in details if d.wrist_pnp is not None]
    row["wrist_spread_m"] = round(max(float(np.linalg.norm(a - b)) for a in wr for b in wr), 4) if len(wr) >= 2 else None
    dis = [v.wrist_disagreement_m for v in obs.views if v.wrist_disagreement_m is not None]
    row["wrist_disagreement_m"] = round(max(dis), 4) if dis else None
    c = obs.object_centroid_base
    row.update({"centroid_x": None, "centroid_y": None, "centroid_z": None})
    if c is not None:
        row.update({"centroid_x": round(float(c[0]), 4), "centroid_y": round(float(c[1]), 4),
                    "centroid_z": round(float(c[2]), 4)})
    row["centroid_error_m"] = round(float(np.linalg.norm(c - ref)), 4) if (c is not None and ref is not None
                                                                          and obs.valid) else None
    calibs = frame.calibrations
    if heights:
        h = height_m(calibs, [v.object_mask for v in obs.views]) if obs.valid else None
        row["height_m"] = round(h, 4) if h is not None else None
        if gt:
            hr = height_m(calibs, [gt.get(cal.name) for cal in calibs])
            row["ref_height_m"] = round(hr, 4) if hr is not None else None
    return row


def evaluate(cfg: Any, recording: str | Path, reference: str | Path | None = None, masks: str | Path | None = None,
             out_dir: str | Path | None = None, *, max_frames: int | None = None, heights: bool = True,
             write: bool = True) -> EvalResult:
    """Run the observer over the recording and write the figures. ``cfg``: a ``HandoverConfig``."""
    from perception.cameras.recording import load_recording
    from perception.rgb import RGBObserver

    rec = Path(recording)
    info = load_recording(rec)
    ref = load_reference(reference) if reference else {}
    mask_index = index_masks(masks, info.names) if masks else {}
    calib_by_name = {c.calibration.name: c.calibration for c in info.cameras}
    observer = RGBObserver(cfg.perception, [v for v in cfg.cameras.views if v.name in calib_by_name], recording=rec)
    result = EvalResult()
    times: list[float] = []
    try:
        for frame in recording_frames(rec, max_frames):
            gt = {n: read_mask(files[frame.index], calib_by_name[n]) for n, files in mask_index.items()
                  if frame.index in files}
            t0 = time.perf_counter()
            obs = observer.observe(frame)
            times.append(time.perf_counter() - t0)
            result.rows.append(_frame_row(frame, obs, observer.details, gt, ref.get(frame.index), heights))
    finally:
        observer.close()
    result.summary = summarise(result.rows, info.names, times, bool(ref), bool(mask_index))
    if write:
        result.out_dir = write_outputs(result, Path(out_dir) if out_dir else rec / "perception_eval", info.names)
    return result


def _median(xs: Sequence[float | None]) -> float | None:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else None


def summarise(rows: list[dict[str, Any]], names: Sequence[str], times_s: Sequence[float], has_ref: bool,
              has_masks: bool) -> dict[str, Any]:
    n = len(rows)
    s: dict[str, Any] = {"frames": n}
    if not n:
        return s
    s["hand_all_views_rate"] = sum(r["hand_all_views"] for r in rows) / n
    for name in names:
        s[f"{name}_hand_rate"] = sum(r.get(f"{name}_hand", 0) for r in rows) / n
        s[f"{name}_object_rate"] = sum(r.get(f"{name}_object", 0) for r in rows) / n
        if has_masks:
            s[f"{name}_iou_mean"] = _mean([r.get(f"{name}_iou") for r in rows])
    s["valid_rate"] = sum(r["valid"] for r in rows) / n
    s["reprojection_px_median"] = _median([r["reprojection_px"] for r in rows if r["valid"]])
    s["wrist_spread_m_median"] = _median([r["wrist_spread_m"] for r in rows])
    s["wrist_triangulated_rate"] = sum(r["wrist_source"] == "triangulated" for r in rows) / n
    if has_ref:
        s["centroid_error_m_median"] = _median([r["centroid_error_m"] for r in rows])
    s["height_m_median"] = _median([r.get("height_m") for r in rows])
    if has_masks:
        s["ref_height_m_median"] = _median([r.get("ref_height_m") for r in rows])
    s["observe_ms_p50"] = float(np.percentile(np.asarray(times_s) * 1e3, 50)) if times_s else None
    return s


def _mean(xs: Sequence[float | None]) -> float | None:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def write_outputs(result: EvalResult, out: Path, names: Sequence[str]) -> Path:
    """``frames.csv``, ``summary.json`` and ``plots.png`` under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in result.rows:
        keys += [k for k in r if k not in keys]
    with open(out / "frames.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in result.rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    (out / "summary.json").write_text(json.dumps(result.summary, indent=1), encoding="utf-8")
    _plots(result.rows, names, out / "plots.png")
    return out


def _plots(rows: list[dict[str, Any]], names: Sequence[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = [r["frame"] for r in rows]
    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for k, name in enumerate(names):
        ax[0].step(f, [r.get(f"{name}_hand", 0) + 2.2 * k for r in rows], where="mid", label=f"{name} hand")
        ax[0].step(f, [r.get(f"{name}_object", 0) + 2.2 * k + 1.1 for r in rows], where="mid", label=f"{name} object")
    ax[0].step(f, [r["valid"] - 1.5 for r in rows], where="mid", label="valid", color="k")
    ax[0].set_yticks([])
    ax[0].legend(fontsize=7, ncol=3)
    ax[1].plot(f, [_nan(r["reprojection_px"]) for r in rows], ".-")
    ax[1].set_ylabel("reprojection px")
    ax[2].plot(f, [_nan(r.get("centroid_error_m")) for r in rows], ".-", label="centroid error")
    ax[2].plot(f, [_nan(r.get("wrist_disagreement_m")) for r in rows], "x", label="PnP wrist off (max)")
    ax[2].set_ylabel("m")
    ax[2].legend(fontsize=7)
    for name in names:
        ax[3].plot(f, [_nan(r.get(f"{name}_iou")) for r in rows], ".-", label=f"{name} IoU")
    ax[3].set_ylabel("mask IoU")
    ax[3].set_xlabel("frame")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _nan(x: float | None) -> float:
    return float("nan") if x is None else float(x)


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as an aligned two-column table."""
    lines = []
    for k, v in summary.items():
        val = "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))
        lines.append(f"  {k:<28} {val}")
    return "\n".join(lines)
