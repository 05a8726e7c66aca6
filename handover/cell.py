"""The cell of a run (``Cell``) assembled from config: its world (simulated, or none for a real cell),
devices and perceiver; and the benchmark's ``TrialSpec``.

One path for every cell. The devices come from the library factories by their sections' ``type:``
keys - ``perception.cameras.factory.make_cameras``, ``control.factory.make_arm`` and
``make_gripper`` - for the real cell and the simulated ones alike. A simulated cell first builds
its world, which the factories' ``type: sim`` / ``scripted`` backends share:

==================  ===========================  ==================================================
cameras.type        world                        what it provides
==================  ===========================  ==================================================
sim                 ``sim.build.SimWorld``       MuJoCo physics, camera rig, arm, gripper, scene
scripted            ``sim.scripted.ScriptedWorld``  the scripted person, blank cameras, a gripper
                                                 that feels the person's object
realsense, recording  none                       (``robot.type: sim`` is the kinematic simulator)
==================  ===========================  ==================================================

This application package is the only one that imports ``sim``; the libraries see the world
through the protocols their factories declare.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Iterator, Protocol

from control.factory import SimulatedArmWorld
from control.interface import Arm, Gripper
from handover.config import HandoverConfig
from core.errors import NotAvailableError
from core.scene import Scene
from core.types import Mat4
from perception.cameras.base import Camera
from perception.cameras.factory import SimulatedCameraWorld
from perception.pipeline import Perceiver

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrialSpec:
    """One configuration of the protocol. ``location`` is 1-based as on the command line; None
    lets the seed choose."""

    object: str
    filled: bool
    location: int | None
    style: str


class World(SimulatedArmWorld, SimulatedCameraWorld, Protocol):
    """A simulated cell's world: the scene of its trials, the devices' sim backends, one ``close()``."""

    scene: Scene

    def stats(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


@dataclass
class Cell:
    """The devices of one run, built from config, not yet started. ``close()`` stops the world
    after the runtime has closed the devices."""

    arm: Arm
    gripper: Gripper
    cameras: list[Camera]
    perceiver: Perceiver
    scene: Scene | None = None  # the scripted or simulated scene; a real cell has none
    world: World | None = None  # the simulated world the devices live in; a real cell has none

    def close(self) -> None:
        """Stop the simulated world (idempotent; never raises)."""
        if self.world is not None:
            try:
                self.world.close()
            except Exception:
                log.exception("stopping the simulated world failed")


def check_backends(cfg: HandoverConfig) -> None:
    """The sections' backends fit together. Raises ``NotAvailableError`` naming the keys."""
    cams, perception = cfg.cameras.type, cfg.perception.type
    if (cams == "sim") != (perception == "sim"):
        raise NotAvailableError("the MuJoCo cell needs cameras.type sim and perception.type sim together")
    if perception == "scripted" and cams != "scripted":
        raise NotAvailableError("perception.type scripted needs cameras.type scripted")
    if cams == "sim" and (cfg.robot.type != "sim" or cfg.gripper.type != "sim"):
        raise NotAvailableError(f"cameras.type sim renders the MuJoCo cell, whose arm and gripper are simulated: set "
                                f"robot.type sim and gripper.type sim (not {cfg.robot.type} and {cfg.gripper.type})")


def make_world(cfg: HandoverConfig, *, clock: Callable[[], float] = time.monotonic) -> World | None:
    """The simulated world ``cameras.type`` asks for, not started; None for a real cell."""
    if cfg.cameras.type == "sim":
        from sim.build import SimWorld

        return SimWorld(cfg, clock=clock)
    if cfg.cameras.type == "scripted":
        from sim.scripted import ScriptedWorld

        return ScriptedWorld(cfg, clock=clock)
    return None


@contextmanager
def opened_world(cfg: HandoverConfig, *, clock: Callable[[], float] = time.monotonic) -> Iterator[World | None]:
    """``make_world`` for a ``with`` block that closes it (``handover record``, ``handover doctor``)."""
    world = make_world(cfg, clock=clock)
    try:
        yield world
    finally:
        if world is not None:
            world.close()


def reachable_check(cfg: HandoverConfig) -> Callable[[Mat4], bool]:
    """An IK check for the grasp selector: a pose the arm has any solution for."""
    from control.kinematics import ik_all

    model, tcp = cfg.robot.model, cfg.robot.tcp_offset_m
    return lambda T: len(ik_all(T, model, tcp)) > 0


def build_cell(cfg: HandoverConfig, *, clock: Callable[[], float] = time.monotonic) -> Cell:
    """Build (not start) the world and every device. Raises ConfigError/InputError/NotAvailableError/
    HardwareError; a world already built is closed before the error goes on."""
    from control.factory import make_arm, make_gripper
    from perception.cameras.factory import make_cameras

    check_backends(cfg)
    world = make_world(cfg, clock=clock)
    try:
        cameras = make_cameras(cfg.cameras, clock=clock, world=world)
        arm = make_arm(cfg.robot, cfg.control, cfg.safety, clock=clock, world=world)
        gripper = make_gripper(cfg.gripper, clock=clock, world=world)
        perceiver = make_perceiver(cfg, cameras, gripper, world)
    except BaseException:
        if world is not None:
            world.close()
        raise
    return Cell(arm=arm, gripper=gripper, cameras=cameras, perceiver=perceiver,
                scene=world.scene if world is not None else None, world=world)


def make_perceiver(cfg: HandoverConfig, cameras: list[Camera], gripper: Gripper, world: World | None) -> Perceiver:
    """The perceiver for ``perception.type``: the scripted person's truth, the MuJoCo cell's ground
    truth into the real reconstruction and grasp chain, or the RGB chain."""
    from perception.chain import ChainPerceiver

    if cfg.perception.type == "scripted":
        from sim.scripted import ScriptedPerceiver, ScriptedWorld

        assert isinstance(world, ScriptedWorld)  # check_backends: scripted perception, scripted cameras
        return ScriptedPerceiver(world.person, cfg.task, gripper)
    if cfg.perception.type == "sim":
        from sim.build import SimWorld
        from sim.recon_truth import ReconstructionScorer

        assert isinstance(world, SimWorld)  # check_backends: sim perception, sim cameras
        perceiver = ChainPerceiver.from_config(cfg, world.observer, reachable=reachable_check(cfg))
        # Every reconstruction is also scored against the world's truth; the trial records its p50.
        perceiver.reconstructor = world.scene.reconstruction_scorer = ReconstructionScorer(
            perceiver.reconstructor, world.world.spec)
        return perceiver
    from perception.rgb import RGBObserver

    observer = RGBObserver.from_config(cfg)
    observer.warm_up([c.name for c in cameras])  # a missing model fails now, not mid-handover
    return ChainPerceiver.from_config(cfg, observer, reachable=reachable_check(cfg))
