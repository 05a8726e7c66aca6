"""Reconstruction against ground truth on held-out MuJoCo cell scenes: the baselines and StereoHO.

    python benchmarks/reconstruction.py                       # the shipped StereoHO weights
    python benchmarks/reconstruction.py --weights runs/sho/stereoho.pt --per-object 3 --out runs/bench_rec
    python benchmarks/reconstruction.py --no-stereoho         # the geometric baselines only

Scenes, backends and figures: ``sim.recon_eval``. Prints one table row per
(views, backend): object / hand Chamfer (p50 over the held-object scenes; cm^2, the paper's sum
over 2048-point sets and the mean form; a failed reconstruction counts as infinitely far), mean
F-scores at 5 / 10 mm, the mean fraction of the top-10 grasps antipodal on the true object with the
clearance box free of the true hand, the failure rate and the p50 latency of the call. Writes
``OUT/reconstruction_summary.csv``, ``OUT/reconstruction_scenes.csv`` and ``OUT/reconstruction.png``.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.training_scenes import CellRenderer  # noqa: E402,I001  (sets MUJOCO_GL before mujoco is imported)

from core.configbase import retype  # noqa: E402
from handover.config import load_config  # noqa: E402
from perception.config import StereoHOReconstructionConfig  # noqa: E402
from sim.recon_eval import bench_scenes, make_backends, run_benchmark, summarise  # noqa: E402

COLUMNS = [("views", "views", "{}"), ("backend", "backend", "{}"), ("object_cd_sum_cm2_p50", "obj CD sum", "{:.1f}"),
           ("object_cd_mean_cm2_p50", "obj CD mean", "{:.3f}"), ("object_f5mm", "obj F@5", "{:.2f}"),
           ("object_f10mm", "obj F@10", "{:.2f}"), ("hand_cd_sum_cm2_p50", "hand CD sum", "{:.1f}"),
           ("hand_cd_mean_cm2_p50", "hand CD mean", "{:.3f}"), ("hand_f10mm", "hand F@10", "{:.2f}"),
           ("grasp_ok_top10", "top-10 ok", "{:.2f}"), ("grasp_any_ok", "any ok", "{:.2f}"), ("failed", "failed", "{:.2f}"),
           ("latency_ms_p50", "p50 ms", "{:.0f}")]


def _table(summary: list[dict]) -> str:
    head = " | ".join(h for _, h, _ in COLUMNS)
    lines = ["| " + head + " |", "|" + "---|" * len(COLUMNS)]
    for s in summary:
        cells = []
        for k, _, fmt in COLUMNS:
            v = s.get(k, math.nan)
            cells.append("inf" if isinstance(v, float) and math.isinf(v) else fmt.format(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _csv(path: Path, rows: list[dict]) -> None:
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("scene", "object", "location", "backend", "views"), k))
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _read_csv(path: Path) -> list[dict]:
    out = []
    with path.open(newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            row: dict = {}
            for k, v in r.items():
                if v == "":
                    continue
                try:
                    row[k] = float(v) if k not in ("object", "backend", "views") else v
                except ValueError:
                    row[k] = v
            out.append(row)
    return out


def _plot(path: Path, summary: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    views = [v for v in ("stereo", "left", "right") if any(s["views"] == v for s in summary)]
    backends = list(dict.fromkeys(s["backend"] for s in summary))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (key, label, log) in zip(axes, (("object_cd_mean_cm2_p50", "object Chamfer, mean form (cm$^2$, p50)", True),
                                            ("object_f10mm", "object F-score @ 10 mm", False),
                                            ("grasp_ok_top10", "top-10 grasps ok on the true shapes", False))):
        width = 0.8 / max(1, len(backends))
        for j, b in enumerate(backends):
            vals = [next((s[key] for s in summary if s["backend"] == b and s["views"] == v), np.nan) for v in views]
            vals = [np.nan if isinstance(x, float) and math.isinf(x) else x for x in vals]
            ax.bar(np.arange(len(views)) + j * width, vals, width, label=b)
        ax.set_xticks(np.arange(len(views)) + 0.4 - width / 2, views)
        ax.set_title(label)
        if log and any(isinstance(s.get(key), float) and 0 < s[key] < math.inf for s in summary):
            ax.set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default="", help="StereoHO checkpoint (default: the shipped weights)")
    ap.add_argument("--config", type=Path, default=None, help="handover config YAML (reconstruction and grasp settings)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--per-object", type=int, default=3, help="held-out scenes per object (locations 1-3 in turn)")
    ap.add_argument("--empty", type=int, default=3, help="empty-hand scenes")
    ap.add_argument("--no-stereoho", action="store_true", help="the geometric baselines only")
    ap.add_argument("--backends", default="", help="comma-separated subset (visual_hull, visual_hull+depth, depth, "
                    "stereoho_raw, stereoho, ground_truth); default all")
    ap.add_argument("--merge", type=Path, action="append", default=[],
                    help="a reconstruction_scenes.csv of the same scenes whose other backends' rows join the table "
                         "(repeatable)")
    ap.add_argument("--rename", default="", help="suffix for this run's backend names, e.g. ' (untrained)'")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_reconstruction"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    cfg = load_config(args.config, args.overrides)
    rec = cfg.perception.reconstruction
    if args.weights:  # the stereoho backend's checkpoint, whichever backend the config runs
        rec = retype(rec, StereoHOReconstructionConfig, weights=args.weights)
    t0 = time.monotonic()
    renderer = CellRenderer(cfg.cameras.views[0].width, cfg.cameras.views[0].height)
    scenes = bench_scenes(renderer, per_object=args.per_object, empty=args.empty)
    wanted = {b for b in args.backends.split(",") if b}
    stereoho = not args.no_stereoho and (not wanted or bool(wanted & {"stereoho", "stereoho_raw"}))
    backends = {k: v for k, v in make_backends(rec, stereoho=stereoho).items() if not wanted or k in wanted}
    rows = run_benchmark(scenes, backends, cfg.perception.grasps, oracle=not wanted or "ground_truth" in wanted)
    for r in rows:
        r["backend"] += args.rename
    for path in args.merge:
        have = {r["backend"] for r in rows}
        rows = [r for r in _read_csv(path) if r["backend"] not in have] + rows
    summary = summarise(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    _csv(args.out / "reconstruction_scenes.csv", rows)
    _csv(args.out / "reconstruction_summary.csv", summary)
    _plot(args.out / "reconstruction.png", summary)
    held = sum(1 for s in scenes if s.object is not None)
    print(f"{len(scenes)} held-out cell scenes ({held} holding an object, {len(scenes) - held} empty hands), "
          f"{time.monotonic() - t0:.0f} s; weights: {backends and (args.weights or rec.weights or 'shipped')}")
    print(_table(summary))
    for s in summary:
        if s["backend"] == "stereoho_raw" and not math.isnan(s["empty_hand_object_points"]):
            print(f"empty hands, {s['views']}: StereoHO raw predicts {s['empty_hand_object_points']:.0f} object points on average")
    print(f"wrote {args.out}/reconstruction_summary.csv, reconstruction_scenes.csv, reconstruction.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
