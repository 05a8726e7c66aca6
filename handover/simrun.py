"""``handover sim`` and ``handover bench``: closed-loop handovers in the MuJoCo cell.

The simulated cell is a real backend: the same runtime, state machine, reconstruction, grasp
planner, safety envelope and control thread run in it as on the robot; only the cameras, the arm's
joints, the gripper and the person are simulated, and perception before the reconstruction is the
simulator's ground truth (masks from the segmentation render, the true wrist pose).
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import os
import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from handover.app import Runtime
from handover.cell import TrialSpec, build_cell
from control.config import SimGripperConfig, SimRobotConfig
from handover.config import HandoverConfig
from core.configbase import retype
from core.errors import ExitCode, HardwareError, InputError
from handover.records import RunRecords
from perception.config import SimCamerasConfig

log = logging.getLogger(__name__)

CONTAINERS = ("small_white_cup", "red_cup", "beer_cup", "wine_glass")
HOUSEHOLD = ("tea_box", "cracker_box", "screwdriver", "bottle")
BENCH_STYLES = ("hold", "sway")


def protocol(objects: tuple[str, ...] = CONTAINERS + HOUSEHOLD, styles: tuple[str, ...] = BENCH_STYLES,
             locations: tuple[int, ...] = (1, 2, 3)) -> list[TrialSpec]:
    """The benchmark: containers empty and filled, household objects as they are, x locations x styles."""
    specs = []
    for obj in objects:
        fillings = (False, True) if obj in CONTAINERS else (False,)
        for filled, loc, style in itertools.product(fillings, locations, styles):
            specs.append(TrialSpec(obj, filled, loc, style))
    return specs


def trial_config(cfg: HandoverConfig, spec: TrialSpec | None, seed: int) -> HandoverConfig:
    """``cfg`` with the MuJoCo world set up for ``spec`` (its object, filling, 1-based location and
    style go into ``sim``; a spec's None location keeps ``sim.location``) and ``seed``."""
    update: dict[str, Any] = {}
    if spec is not None:
        update = {"object": spec.object, "filled": spec.filled, "style": spec.style}
        if spec.location is not None:
            update["location"] = spec.location - 1
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update=update),
                                  "run": cfg.run.model_copy(update={"seed": seed})})


def _sim_cfg(cfg: HandoverConfig) -> HandoverConfig:
    """The same config with the simulated camera and perception backends selected."""
    return cfg.model_copy(update={
        "cameras": retype(cfg.cameras, SimCamerasConfig),
        "perception": cfg.perception.model_copy(update={"type": "sim"}),
        "robot": retype(cfg.robot, SimRobotConfig),
        "gripper": retype(cfg.gripper, SimGripperConfig),
    })


def run_trials(cfg: HandoverConfig, records: RunRecords, specs: Iterator[tuple[TrialSpec | None, int]],
               *, trials_each: int, video_dir: Path | None = None, continue_on_fault: bool = False) -> ExitCode:
    """Run ``trials_each`` trials of every (spec, seed), a fresh world per spec. Blocks.

    ``continue_on_fault`` (the benchmark): a simulated device fault fails that configuration's
    trial, is recorded, and the benchmark goes on with the next; otherwise it is raised (exit 3).
    """
    cfg = _sim_cfg(cfg)
    if video_dir is None and cfg.sim.render_rgb:
        # Nothing reads the colour images without a video (the simulated perception works on the
        # segmentation render): not drawing them halves the render time, which on a busy machine
        # is the larger part of a frame's age when perception gets it.
        cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"render_rgb": False})})
    worst = ExitCode.OK
    index = 0
    for spec, seed in specs:
        run_cfg = trial_config(cfg, spec, seed)
        run_cfg = run_cfg.model_copy(update={"run": run_cfg.run.model_copy(update={"trials": trials_each})})
        cell = build_cell(run_cfg, clock=time.monotonic)
        runtime = Runtime(run_cfg, cell, records, first_trial=index)
        if video_dir is not None:
            from handover.video import attach_video

            attach_video(runtime, video_dir / f"trial_{index:03d}.mp4")
        try:
            code = asyncio.run(runtime.run())
        except HardwareError as exc:
            if not continue_on_fault:
                raise
            log.error("%s: %s; going on with the next configuration", spec, exc)
            records.event("configuration_failed", object=spec.object if spec else "", error=str(exc))
            code = ExitCode.TASK_FAILED
        finally:
            cell.close()
        _record_runtime_figures(records, spec, list(range(index, index + trials_each)),
                                target_max_age_s=cfg.task.target_max_age_s)
        index += trials_each
        worst = max(worst, code)
        if runtime.stop_reason.startswith("signal"):
            break
    return ExitCode(worst)


# A configuration counts as degraded by the machine when the physics ran below this real-time
# factor, or control cycles overran more often than this fraction.
DEGRADED_REALTIME_FACTOR = 0.95
DEGRADED_OVERRUN_FRACTION = 0.01


def degraded_reasons(entry: dict[str, Any], target_max_age_s: float) -> list[str]:
    """Why a configuration's figures say the machine, not the method, limited it (empty: it did not)."""
    out = []
    sim = entry.get("sim") or {}
    rtf = sim.get("realtime_factor")
    if isinstance(rtf, (int, float)) and math.isfinite(rtf) and rtf < DEGRADED_REALTIME_FACTOR:
        out.append(f"the physics ran at {rtf:.2f} of real time")
    render_ms = max([v for v in (sim.get("render_ms") or {}).values() if isinstance(v, (int, float))
                     and math.isfinite(v)], default=0.0)
    p95 = (entry.get("perception") or {}).get("latency_p95_ms")
    if isinstance(p95, (int, float)) and render_ms + p95 > target_max_age_s * 1e3:
        out.append(f"frames were {render_ms + p95:.0f} ms old when perceived (render {render_ms:.0f} ms + perception "
                   f"p95 {p95:.0f} ms), past task.target_max_age_s ({target_max_age_s * 1e3:.0f} ms)")
    ctl = entry.get("control") or {}
    cycles, overruns = ctl.get("cycles") or 0, ctl.get("overruns") or 0
    if cycles and overruns / cycles > DEGRADED_OVERRUN_FRACTION:
        out.append(f"{overruns / cycles:.0%} of control cycles overran")
    return out


def _record_runtime_figures(records: RunRecords, spec: TrialSpec | None, trials: list[int], *,
                            target_max_age_s: float = 0.3) -> None:
    """Keep each configuration's simulator, camera, perception and control figures (each runtime
    overwrites the run-wide ones) and summarise them in ``summary.json``'s ``runtime``, so a run
    degraded by a busy machine shows it: the physics fell behind the wall clock (real-time factor
    below 1), perception results came late, control cycles overran."""
    ex = records.extra
    entry: dict[str, Any] = {"trials": trials, "object": spec.object if spec else "",
                             "load_avg_1min": os.getloadavg()[0]}
    for key in ("sim", "cameras", "perception", "control"):
        if key in ex:
            entry[key] = ex[key]
    entry["degraded"] = degraded_reasons(entry, target_max_age_s)
    configs = ex.setdefault("configurations", [])
    configs.append(entry)
    ex["runtime"] = runtime_summary(configs)
    records.write_summary()


def runtime_summary(configs: list[dict[str, Any]]) -> dict[str, Any]:
    """The worst and the median of the per-configuration figures."""
    def values(section: str, key: str) -> list[float]:
        out = []
        for c in configs:
            v = (c.get(section) or {}).get(key)
            if isinstance(v, (int, float)) and math.isfinite(v):
                out.append(float(v))
        return out

    def spread(vals: list[float], worst: str) -> dict[str, float] | None:
        if not vals:
            return None
        return {"median": float(statistics.median(vals)), "worst": float(min(vals) if worst == "min" else max(vals))}

    cams = [c.get("cameras") or {} for c in configs]
    frames = sum(sum((c.get("frames_per_camera") or {}).values()) for c in cams)
    return {
        "configurations": len(configs),
        "load_avg_1min": spread([float(c["load_avg_1min"]) for c in configs], "max"),
        "sim_realtime_factor": spread(values("sim", "realtime_factor"), "min"),
        "sim_physics_speedup": spread(values("sim", "physics_speedup"), "min"),
        "sim_skipped_s": float(sum(values("sim", "skipped_s"))),
        "perception_latency_p50_ms": spread(values("perception", "latency_p50_ms"), "max"),
        "perception_latency_p95_ms": spread(values("perception", "latency_p95_ms"), "max"),
        "control_period_p99_ms": spread(values("control", "period_p99_ms"), "max"),
        "control_period_max_ms": spread(values("control", "period_max_ms"), "max"),
        "control_overruns": int(sum(values("control", "overruns"))),
        "control_cycles": int(sum(values("control", "cycles"))),
        "stereo_frames": int(sum(c.get("stereo_frames") or 0 for c in cams)),
        "unmatched_frames": int(sum(c.get("unmatched_frames") or 0 for c in cams)),
        "camera_frames": int(frames),
        "sync_problems": [c.get("sync_problem") for c in cams if c.get("sync_problem")],
        "degraded_configurations": sum(1 for c in configs if c.get("degraded")),
    }


def validate_object(name: str | None) -> None:
    if name is not None and name not in CONTAINERS + HOUSEHOLD:
        raise InputError(f"--object {name!r}: not one of {', '.join(CONTAINERS + HOUSEHOLD)}")
