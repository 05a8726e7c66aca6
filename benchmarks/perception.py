"""Perception benchmarks: latency per stage on synthetic data, printed as p50 / p95 in ms.

    python benchmarks/perception.py --stages geometry,rgb [--repeats 100] [--threads 2]

Sections (``--stages``, comma-separated):
  geometry  visual hull carve, mask outlier removal, quality, grasp sampling (200), hand filter,
            on one stereo pair of 640x480 masks (a hand holding a cup), 0.52 m cube, 1 cm voxels.
  rgb       (total: wall and the process's CPU time per stereo frame, all threads; CPU is the figure
            to compare on a shared machine, with the load average printed) the RGB observer on the
            composite handover footage at 1280x720 (benchmarks/footage.py:
            the real hand-held glass of ../shared/real/choc_handheld in the real lode_bottle stereo
            pair, hand ~70-90 px): MediaPipe hand (its landmark model on the tracked region) +
            silhouette, wrist pose (PnP per view + two-view triangulation), the person cue (selfie
            segmentation), the robot cue, the cue-based object candidates (background plate, skin,
            ring), the stereo choice, the triangulation check; per stage p50 / p95; the default
            config, then each cue of ``--cues-off`` off (its cost: the difference of the CPU p50s),
            and a summary: the whole chain's CPU and wall p50 against the 60 ms target, each cue's
            cost. ``--parallel-views 0/1`` sets ``hand.parallel_views`` (default: the config's).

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
    from benchmarks.scenes import box_object, cylinder_object, make_scene

    return {
        f"geometry, {name}{', depth' if depth else ''}": _geometry_scene(make_scene(obj, with_depth=depth), repeats,
                                                                        warmup)
        for depth in (False, True)
        for name, obj in (("cup 6x10 cm", cylinder_object()), ("box 5x7x12 cm", box_object()))
    }


def _geometry_scene(scene: object, repeats: int, warmup: int) -> SectionResult:
    import numpy as np

    from perception.config import GraspConfig, VisualHullConfig
    from perception.grasps import AntipodalPlanner
    from perception.reconstruction import gather_views, mask_quality, remove_mask_outliers
    from perception.reconstruction.visual_hull import DepthCarving, VoxelGrid, carve, surface_points

    rcfg, gcfg = VisualHullConfig(), GraspConfig()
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


PARALLEL_VIEWS: bool | None = None  # --parallel-views
CUES_OFF = ("cue_person", "cue_background", "cue_robot", "cue_stereo", "cue_tracking", "cue_skin", "cue_ring")


def _footage_frames(n: int, out: Path) -> list:
    """The composite handover footage (benchmarks/footage.py: the real choc hand-held glass in the
    real lode_bottle stereo pair, 1280x720, with its background plates), read into memory."""
    from benchmarks.footage import REAL, write_footage
    from perception.evaluation import recording_frames

    if not (REAL / "lode_bottle").is_dir():
        raise SystemExit(f"error: the rgb section needs the real data in {REAL}")
    return list(recording_frames(write_footage(out, frames=n, empty_frames=0), None))


CUES: tuple[str, ...] = CUES_OFF  # --cues-off
TARGET_MS = 60.0  # issue 12: the whole RGB chain, p50 per stereo frame on 2 cores
# The cues with a stage of their own in the observer's timings (their direct cost).
CUE_STAGE = {"cue_person": "person", "cue_robot": "robot", "cue_stereo": "stereo choice"}


def bench_rgb(repeats: int, warmup: int) -> dict[str, SectionResult]:
    """The RGB observer with the default cues, then with each cue off (its cost is the difference)."""
    import tempfile

    import numpy as np

    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "rec"
        frames = _footage_frames(40, rec)
        default = _rgb_run(frames, rec, {}, repeats, warmup)
        out = {"rgb 1280x720 stereo, composite footage, all cues on": default}
        cpu_p50 = float(np.percentile(default.timings["total CPU"], 50))
        for key in CUES:
            off = _rgb_run(frames, rec, {key: False}, repeats, warmup)
            # The cue's cost: the default's CPU p50 less this run's (CPU time: less sensitive to the load).
            off.counts["cue cost, CPU p50 ms"] = round(1e3 * (cpu_p50 - float(np.percentile(off.timings["total CPU"], 50))),
                                                       1)
            out[f"rgb, {key} off"] = off
    return out


def _rgb_run(frames: list, rec: Path, change: dict[str, bool], repeats: int, warmup: int) -> SectionResult:
    import numpy as np

    from perception.config import PerceptionConfig
    from perception.rgb import STAGES, RGBObserver

    cfg = PerceptionConfig()
    cfg = cfg.model_copy(update={"object": cfg.object.model_copy(update=change)})
    if PARALLEL_VIEWS is not None:
        cfg = cfg.model_copy(update={"hand": cfg.hand.model_copy(update={"parallel_views": PARALLEL_VIEWS})})
    # The robot cue runs on live cameras only; here it is on, with the gripper parked away from the hand.
    observer = RGBObserver(cfg, recording=rec, robot_in_view=True)  # rec/background/<camera>.png: the plates
    T_base_tcp = np.eye(4)
    T_base_tcp[:3, 3] = [0.5, -0.3, 0.4]
    observer.set_robot_pose(T_base_tcp)
    timings: Timings = {}
    found = valid = 0
    load_before = os.getloadavg()[0]
    for k in range(max(warmup, 5)):
        observer.observe(frames[k % len(frames)])
    calls0 = sum(h.calls for h in observer._hands.values())  # type: ignore[attr-defined]
    for k in range(repeats):
        frame = frames[(k + warmup) % len(frames)]
        n0 = sum(h.calls for h in observer._hands.values())  # type: ignore[attr-defined]
        t0, c0 = time.perf_counter(), time.process_time()
        obs = observer.observe(frame)
        total, cpu = time.perf_counter() - t0, time.process_time() - c0
        if sum(h.calls for h in observer._hands.values()) - n0 == len(frame.frames):  # type: ignore[attr-defined]
            # the steady state: one MediaPipe call per view (both tracked, none dropped)
            timings.setdefault("CPU, 1 call/view", []).append(cpu)
        for stage in STAGES:
            timings.setdefault(stage, []).append(observer.timings_s[stage])
        timings.setdefault("total", []).append(total)
        # CPU time of the whole process (all threads) per frame: on a machine shared with other
        # work the wall time above includes waiting for a core; this does not.
        timings.setdefault("total CPU", []).append(cpu)
        found += sum(v.hand_box is not None for v in obs.views)
        valid += int(obs.valid)
    calls = sum(h.calls for h in observer._hands.values()) - calls0  # type: ignore[attr-defined]
    observer.close()
    return SectionResult(timings, {"hands found (views x runs)": found, "valid": valid,  # type: ignore[dict-item]
                                   "mediapipe hand calls / frame": round(calls / repeats, 2),
                                   "frames with 1 call/view": len(timings.get("CPU, 1 call/view", [])),
                                   "parallel views": cfg.hand.parallel_views,
                                   "load average (1 min) before / after": f"{load_before:.1f} / {os.getloadavg()[0]:.1f}"})


SECTIONS: dict[str, Callable[[int, int], dict[str, SectionResult]]] = {"geometry": bench_geometry, "rgb": bench_rgb}


def report(section: str, result: SectionResult) -> None:
    import os

    import numpy as np

    print(f"\n(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)", end="")
    timings = result.timings
    print(f"\n[{section}] latency, ms ({len(timings['total'])} runs)")
    print("  " + ", ".join(f"{k}: {v}" for k, v in result.counts.items()))
    if ", " in section and section.endswith(" off"):  # a cue-off run: its total only
        for key in ("total", "total CPU"):
            ms = np.asarray(timings[key]) * 1e3
            print(f"  {key:<18} {np.percentile(ms, 50):8.2f} {np.percentile(ms, 95):8.2f}")
        return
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
    parser.add_argument("--parallel-views", type=int, choices=(0, 1), default=None,
                        help="rgb: perception.hand.parallel_views (default: the config's)")
    parser.add_argument("--cues-off", default=",".join(CUES_OFF),
                        help="rgb: the cues switched off one at a time after the default run (comma-separated, "
                             "or 'none')")
    args = parser.parse_args(argv)
    stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    unknown = [s for s in stages if s not in SECTIONS]
    cues = tuple(c.strip() for c in args.cues_off.split(",") if c.strip() and c.strip() != "none")
    bad_cues = [c for c in cues if c not in CUES_OFF]
    if unknown or bad_cues or args.repeats < 1 or args.warmup < 0:
        parser.print_usage(sys.stderr)
        print(f"error: unknown stages {unknown} (allowed: {list(SECTIONS)})" if unknown
              else f"error: unknown cues {bad_cues} (allowed: {list(CUES_OFF)} or none)" if bad_cues
              else "error: --repeats must be >= 1 and --warmup >= 0", file=sys.stderr)
        return 2
    global CUES
    CUES = cues
    # Thread counts must be set before numpy loads its BLAS.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, str(args.threads))
    import cv2

    cv2.setNumThreads(args.threads)
    global PARALLEL_VIEWS
    PARALLEL_VIEWS = None if args.parallel_views is None else bool(args.parallel_views)
    logging.basicConfig(level=logging.WARNING)
    for section in stages:
        results = SECTIONS[section](args.repeats, args.warmup)
        for label, result in results.items():
            report(label, result)
        if section == "rgb":
            summary_rgb(results)
    return 0


def summary_rgb(results: dict[str, SectionResult]) -> None:
    """The whole chain against the target, and each cue's cost (its own stage where it has one, and
    the default's CPU p50 less the CPU p50 with the cue off)."""
    import numpy as np

    label, default = next(iter(results.items()))

    def p(key: str, q: float, res: SectionResult = default) -> float:
        return float(np.percentile(np.asarray(res.timings[key]) * 1e3, q))

    cpu, wall = p("total CPU", 50), p("total", 50)
    print(f"\n[rgb summary] whole RGB chain, all cues on ({label}), load average "
          f"{default.counts['load average (1 min) before / after']}:")
    print(f"  CPU  p50 {cpu:.1f} ms, p95 {p('total CPU', 95):.1f} ms  (target p50 <= {TARGET_MS:.0f} ms: "
          f"{'met' if cpu <= TARGET_MS else 'NOT met'})")
    print(f"  wall p50 {wall:.1f} ms, p95 {p('total', 95):.1f} ms  (target p50 <= {TARGET_MS:.0f} ms: "
          f"{'met' if wall <= TARGET_MS else 'NOT met'}; on a shared machine wall includes waiting for a core)")
    print(f"  {'cue':<16} {'own stage p50 / p95 ms':>24} {'CPU p50 with it off, ms':>25} {'cost (CPU p50 diff) ms':>23}")
    for key in CUES_OFF:
        stage = CUE_STAGE.get(key)
        own = f"{p(stage, 50):.2f} / {p(stage, 95):.2f}" if stage else "-"
        off = results.get(f"rgb, {key} off")
        off_cpu = f"{p('total CPU', 50, off):.1f}" if off else "(not run)"
        cost = f"{off.counts['cue cost, CPU p50 ms']:.1f}" if off else "-"
        print(f"  {key:<16} {own:>24} {off_cpu:>25} {cost:>23}")


if __name__ == "__main__":
    sys.exit(main())
