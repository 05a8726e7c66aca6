"""The devices of one run (``Cell``), the MuJoCo cell's assembly and the grasp selector's reach test.

``handover.app.build_cell`` builds a cell from config (the MuJoCo one through ``build_mujoco_cell``),
``handover.simrun`` builds one per benchmark configuration; both hand it to ``handover.app.Runtime``.
Its own module so that app and simrun do not import each other.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from control.interface import Arm, Gripper
from core.scene import Scene
from core.types import Mat4
from handover.config import HandoverConfig
from perception.cameras.base import Camera
from perception.pipeline import Perceiver


@dataclass
class Cell:
    """The devices of one run, built from config, not yet started."""

    arm: Arm
    gripper: Gripper
    cameras: list[Camera]
    perceiver: Perceiver
    scene: Scene | None = None  # the scripted or simulated scene; a real cell has none
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrialSpec:
    """One configuration of the protocol. ``location`` is 1-based as on the command line; None
    lets the seed choose."""

    object: str
    filled: bool
    location: int | None
    style: str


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
