"""Perception benchmarks: latency per stage on synthetic data, printed as p50 / p95 in ms.

    python benchmarks/perception.py --stages geometry,rgb [--repeats 100] [--threads 2]

Sections (``--stages``, comma-separated):
  geometry  visual hull carve, mask outlier removal, quality, grasp sampling (200), hand filter,
            on one stereo pair of 640x480 masks (a hand holding a cup), 0.52 m cube, 1 cm voxels.
  rgb       the RGB observer on a stereo pair at 1280x720: MediaPipe hand (tracked in its crop) +
            silhouette, wrist pose (PnP per view + two-view triangulation), object mask (GrabCut),
            the triangulation check; a drawn hand ~60-110 px tall holding a red ball.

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
# Run as a script: the project root first, and not this folder (its perception.py would shadow the package).
sys.path[:] = [str(_ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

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
    """Visual hull + outlier removal + quality + 200 grasps + hand filter, for a cup and a box,
    from masks only and with aligned depth (the hull's depth carving)."""
    from tests.perception.synthetic import box_object, cylinder_object, make_scene

    return {
        f"geometry, {name}{', depth' if depth else ''}": _geometry_scene(make_scene(obj, with_depth=depth), repeats,
                                                                        warmup)
        for depth in (False, True)
        for name, obj in (("cup 6x10 cm", cylinder_object()), ("box 5x7x12 cm", box_object()))
    }


def _geometry_scene(scene: object, repeats: int, warmup: int) -> SectionResult:
    import numpy as np

    from perception.config import GraspConfig, ReconstructionConfig
    from perception.grasps import AntipodalPlanner
    from perception.reconstruction import gather_views, mask_quality, remove_mask_outliers
    from perception.reconstruction.visual_hull import DepthCarving, VoxelGrid, carve, surface_points

    rcfg, gcfg = ReconstructionConfig(), GraspConfig()
    grid = VoxelGrid(rcfg.cube_m, rcfg.voxel_m)
    planner = AntipodalPlanner(gcfg)
    timings: Timings = {}
    counts: dict[str, int] = {}
    for run in range(warmup + repeats):
        t: Timings = {}
        t_start = time.perf_counter()
        views, _ = _timed(t, "inputs", lambda: gather_views(scene.frame, scene.obs))
        occ = _timed(t, "hull carve", lambda: carve(grid, views, scene.T_base_wrist, occlusion_aware=rcfg.occlusion_aware,
                                                    depth=DepthCarving.from_config(rcfg)))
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


def _rgb_frame(palm_px: float):
    """A stereo pair at 1280x720: a drawn hand (upright) at a 3-D wrist position, a red ball in its grip."""
    import cv2
    import numpy as np

    from handover.types import CameraFrame, StereoFrame
    from perception.triangulation import project_base_points
    from tests.perception_rgb.conftest import make_calib
    from tests.perception_rgb.synthetic_hand import draw_hand

    calibs = (make_calib("left", [0.2, 0.9, 0.6]), make_calib("right", [0.2, -0.9, 0.6]))
    wrist = np.array([0.6, 0.0, 0.30])
    ball = wrist + np.array([0.0, 0.0, 0.09])
    frames = []
    rng = np.random.default_rng(0)
    for c in calibs:
        noise = cv2.resize(rng.normal(0, 6, (90, 160, 3)), (c.width, c.height))
        img = np.clip(np.array([70.0, 80.0, 95.0]) + noise, 0, 255).astype(np.uint8)
        u, v = project_base_points(c, wrist[None])[0][0]
        bu, bv = project_base_points(c, ball[None])[0][0]
        cv2.circle(img, (int(bu), int(bv)), int(0.55 * palm_px), (200, 30, 30), -1, cv2.LINE_AA)
        draw_hand(img, (u, v), palm_px)
        frames.append(CameraFrame(c.name, 0, 0.0, img))
    return StereoFrame(0, 0.0, tuple(frames), calibs)


def bench_rgb(repeats: int, warmup: int) -> dict[str, SectionResult]:
    """The RGB observer, steady state (hand tracked in both views), at two hand sizes."""
    return {f"rgb 1280x720 stereo, hand ~{int(2.1 * palm)} px tall": _rgb_scene(palm, repeats, warmup)
            for palm in (30.0, 50.0)}


def _rgb_scene(palm_px: float, repeats: int, warmup: int) -> SectionResult:
    from perception.config import PerceptionConfig
    from perception.rgb import STAGES, RGBObserver

    frame = _rgb_frame(palm_px)
    observer = RGBObserver(PerceptionConfig())
    timings: Timings = {}
    found = valid = 0
    for _ in range(max(warmup, 15)):  # the search sweeps the tiles until both views track the hand
        observer.observe(frame)
    calls0 = sum(h.calls for h in observer._hands.values())  # type: ignore[attr-defined]
    for _ in range(repeats):
        t0 = time.perf_counter()
        obs = observer.observe(frame)
        total = time.perf_counter() - t0
        for stage in STAGES:
            timings.setdefault(stage, []).append(observer.timings_s[stage])
        timings.setdefault("total", []).append(total)
        found += sum(v.hand_box is not None for v in obs.views)
        valid += int(obs.valid)
    calls = sum(h.calls for h in observer._hands.values()) - calls0  # type: ignore[attr-defined]
    observer.close()
    return SectionResult(timings, {"hands found (views x runs)": found, "valid": valid,
                                   "mediapipe calls / frame": round(calls / repeats, 2)})  # type: ignore[dict-item]


SECTIONS: dict[str, Callable[[int, int], dict[str, SectionResult]]] = {"geometry": bench_geometry, "rgb": bench_rgb}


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
