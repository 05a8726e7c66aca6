"""Perception benchmarks: latency per stage on synthetic data, printed as p50 / p95 in ms.

    python benchmarks/perception.py --stages geometry [--repeats 100] [--threads 2]

Sections (``--stages``, comma-separated):
  geometry  visual hull carve, mask outlier removal, quality, grasp sampling (200), hand filter,
            on one stereo pair of 640x480 masks (a hand holding a cup), 0.52 m cube, 1 cm voxels.

Each section is a function returning {stage: [seconds per run]}; add new sections to ``SECTIONS``.
Not a timed test: the figures depend on the machine. Exit codes: 0 done, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # run as a script from anywhere: the synthetic scenes live in tests/
    sys.path.insert(0, str(_ROOT))

logger = logging.getLogger("benchmarks.perception")

Timings = dict[str, list[float]]


@dataclass(frozen=True)
class SectionResult:
    timings: Timings  # stage -> seconds per run
    counts: dict[str, int]  # sizes of what was processed, printed with the figures


def _timed(timings: Timings, stage: str, fn: Callable[[], object]) -> object:
    t0 = time.perf_counter()
    out = fn()
    timings.setdefault(stage, []).append(time.perf_counter() - t0)
    return out


def bench_geometry(repeats: int, warmup: int) -> dict[str, SectionResult]:
    """Visual hull + outlier removal + quality + 200 grasps + hand filter, for a cup and a box."""
    from tests.perception.synthetic import box_object, cylinder_object, make_scene

    return {
        f"geometry, {name}": _geometry_scene(make_scene(obj), repeats, warmup)
        for name, obj in (("cup 6x10 cm", cylinder_object()), ("box 5x7x12 cm", box_object()))
    }


def _geometry_scene(scene: object, repeats: int, warmup: int) -> SectionResult:
    import numpy as np

    from perception.config import GraspConfig, ReconstructionConfig
    from perception.grasps import AntipodalPlanner
    from perception.reconstruction import gather_views, mask_quality, remove_mask_outliers
    from perception.reconstruction.visual_hull import VoxelGrid, carve, surface_points

    rcfg, gcfg = ReconstructionConfig(), GraspConfig()
    grid = VoxelGrid(rcfg.cube_m, rcfg.voxel_m)
    planner = AntipodalPlanner(gcfg)
    timings: Timings = {}
    counts: dict[str, int] = {}
    for run in range(warmup + repeats):
        t: Timings = {}
        t_start = time.perf_counter()
        views, _ = _timed(t, "inputs", lambda: gather_views(scene.frame, scene.obs))
        occ = _timed(t, "hull carve", lambda: carve(grid, views, scene.T_base_wrist, occlusion_aware=rcfg.occlusion_aware))
        raw_h, raw_o = _timed(t, "surface", lambda: (surface_points(grid, occ.hand), surface_points(grid, occ.object)))
        hand, obj = _timed(t, "outlier removal", lambda: remove_mask_outliers(views, scene.T_base_wrist, raw_h, raw_o))
        _timed(t, "quality", lambda: mask_quality(views, scene.T_base_wrist, hand, obj))
        cand = _timed(t, "grasp sampling", lambda: planner.sample(obj))
        clear = _timed(t, "hand filter", lambda: planner.hand_clear(cand.T_wrist_grasp, hand))
        t["total"] = [time.perf_counter() - t_start]
        if run >= warmup:
            for k, v in t.items():
                timings.setdefault(k, []).extend(v)
        counts = {"hand points": len(hand), "object points": len(obj), "candidates": len(cand),
                  "hand-clear": int(np.count_nonzero(clear)), "voxels": grid.n**3}
    return SectionResult(timings, counts)


SECTIONS: dict[str, Callable[[int, int], dict[str, SectionResult]]] = {"geometry": bench_geometry}


def report(section: str, result: SectionResult) -> None:
    import numpy as np

    timings = result.timings
    print(f"\n[{section}] latency, ms ({len(timings['total'])} runs)")
    print("  " + ", ".join(f"{k}: {v}" for k, v in result.counts.items()))
    print(f"  {'stage':<18} {'p50':>8} {'p95':>8}")
    for stage, secs in timings.items():
        ms = np.asarray(secs) * 1e3
        print(f"  {stage:<18} {np.percentile(ms, 50):8.2f} {np.percentile(ms, 95):8.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--stages", default="geometry", help=f"comma-separated sections: {', '.join(SECTIONS)}")
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2, help="BLAS / OpenCV threads (the target machine: 2 cores)")
    args = parser.parse_args(argv)
    stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    unknown = [s for s in stages if s not in SECTIONS]
    if unknown or args.repeats < 1 or args.warmup < 0:
        parser.print_usage(sys.stderr)
        print(f"error: unknown stages {unknown} (allowed: {list(SECTIONS)})" if unknown
              else "error: --repeats must be >= 1 and --warmup >= 0", file=sys.stderr)
        return 2
    # Thread counts must be set before numpy loads its BLAS.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, str(args.threads))
    import cv2

    cv2.setNumThreads(args.threads)
    logging.basicConfig(level=logging.WARNING)
    for section in stages:
        for label, result in SECTIONS[section](args.repeats, args.warmup).items():
            report(label, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
