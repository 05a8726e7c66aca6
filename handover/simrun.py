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
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from handover.app import Cell, Runtime
from handover.config import HandoverConfig
from control.errors import HardwareError
from handover.errors import ExitCode, InputError
from handover.records import RunRecords
from handover.types import Mat4

log = logging.getLogger(__name__)

CONTAINERS = ("small_white_cup", "red_cup", "beer_cup", "wine_glass")
HOUSEHOLD = ("tea_box", "cracker_box", "screwdriver", "bottle")
BENCH_STYLES = ("hold", "sway")


@dataclass(frozen=True)
class TrialSpec:
    """One configuration of the protocol. ``location`` is 1-based as on the command line; None
    lets the seed choose."""

    object: str
    filled: bool
    location: int | None
    style: str


def protocol(objects: tuple[str, ...] = CONTAINERS + HOUSEHOLD, styles: tuple[str, ...] = BENCH_STYLES,
             locations: tuple[int, ...] = (1, 2, 3)) -> list[TrialSpec]:
    """The benchmark: containers empty and filled, household objects as they are, x locations x styles."""
    specs = []
    for obj in objects:
        fillings = (False, True) if obj in CONTAINERS else (False,)
        for filled, loc, style in itertools.product(fillings, locations, styles):
            specs.append(TrialSpec(obj, filled, loc, style))
    return specs


def reachable_check(cfg: HandoverConfig) -> Callable[[Mat4], bool]:
    """An IK check for the grasp selector: a pose the arm has any solution for."""
    from control.kinematics import ik_all

    model, tcp = cfg.robot.model, cfg.robot.tcp_offset_m
    return lambda T: len(ik_all(T, model, tcp)) > 0


def build_mujoco_cell(cfg: HandoverConfig, spec: TrialSpec | None, *, seed: int,
                      clock: Callable[[], float] = time.monotonic) -> tuple[Cell, Callable[[], None]]:
    """The runtime's ``Cell`` for the MuJoCo world, and the function that stops the world."""
    from perception.chain import ChainPerceiver
    from sim.build import build_sim_cell

    kw = {}
    if spec is not None:
        kw = dict(object_name=spec.object, filled=spec.filled,
                  location=None if spec.location is None else spec.location - 1, style=spec.style)
    sc = build_sim_cell(cfg, seed=seed, clock=clock, **kw)
    perceiver = ChainPerceiver.from_config(cfg, sc.observer, reachable=reachable_check(cfg))
    from sim.recon_truth import ReconstructionScorer

    # Every reconstruction is also scored against the world's truth; the trial records its p50.
    perceiver.reconstructor = sc.scene.reconstruction_scorer = ReconstructionScorer(perceiver.reconstructor, sc.world.spec)
    cell = Cell(arm=sc.arm, gripper=sc.gripper, cameras=list(sc.cameras), perceiver=perceiver, scene=sc.scene)
    cell.extra["sim"] = sc  # type: ignore[attr-defined]
    return cell, sc.close


def _sim_cfg(cfg: HandoverConfig) -> HandoverConfig:
    """The same config with the simulated camera and perception backends selected."""
    return cfg.model_copy(update={
        "cameras": cfg.cameras.model_copy(update={"type": "sim"}),
        "perception": cfg.perception.model_copy(update={"type": "sim"}),
        "robot": cfg.robot.model_copy(update={"type": "sim"}),
        "gripper": cfg.gripper.model_copy(update={"type": "sim"}),
    })


def run_trials(cfg: HandoverConfig, records: RunRecords, specs: Iterator[tuple[TrialSpec | None, int]],
               *, trials_each: int, video_dir: Path | None = None, continue_on_fault: bool = False) -> ExitCode:
    """Run ``trials_each`` trials of every (spec, seed), a fresh world per spec. Blocks.

    ``continue_on_fault`` (the benchmark): a simulated device fault fails that configuration's
    trial, is recorded, and the benchmark goes on with the next; otherwise it is raised (exit 3).
    """
    cfg = _sim_cfg(cfg)
    worst = ExitCode.OK
    index = 0
    for spec, seed in specs:
        cell, stop_world = build_mujoco_cell(cfg, spec, seed=seed)
        run_cfg = cfg.model_copy(update={"run": cfg.run.model_copy(update={"trials": trials_each, "seed": seed})})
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
            stop_world()
        index += trials_each
        worst = max(worst, code)
        if runtime.stop_reason.startswith("signal"):
            break
    return ExitCode(worst)


def validate_object(name: str | None) -> None:
    if name is not None and name not in CONTAINERS + HOUSEHOLD:
        raise InputError(f"--object {name!r}: not one of {', '.join(CONTAINERS + HOUSEHOLD)}")
