"""Build the MuJoCo cell's devices for ``handover.app.Cell`` (``handover sim``, ``handover bench``)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sim.world import World  # noqa: I001  (first: sets MUJOCO_GL before mujoco is imported)

from control.factory import sim_rate_hz
from control.servo import ServoArm
from sim.backends import MujocoGripper, MujocoRobotBackend
from sim.cell import default_calibration
from sim.config import SimConfig
from sim.observer import GroundTruthObserver
from sim.rig import MujocoRig, RigCamera
from sim.scene import SimScene

log = logging.getLogger(__name__)


@dataclass
class SimCell:
    """The pieces of one simulated cell. ``close()`` stops the world thread (after the runtime's
    own shutdown has closed the arm, cameras and gripper); it is idempotent."""

    world: World
    arm: ServoArm
    backend: MujocoRobotBackend
    gripper: MujocoGripper
    cameras: list[RigCamera]
    rig: MujocoRig
    observer: GroundTruthObserver
    scene: SimScene
    extra: dict[str, Any] = field(default_factory=dict)

    def close(self) -> None:
        self.rig.close()
        self.world.stop()

    def stats(self) -> dict[str, Any]:
        """The world's real-time statistics and the cameras' mean render time (ms)."""
        out: dict[str, Any] = dict(self.world.realtime_stats())
        out["render_ms"] = {c.name: c.mean_render_ms() for c in self.cameras}
        out["rig"] = self.rig.stats()
        return out


def sim_config_of(cfg: Any) -> SimConfig:
    """The ``sim`` section of a root config, or the defaults where the root has none (yet)."""
    sc = getattr(cfg, "sim", None)
    return sc if isinstance(sc, SimConfig) else SimConfig()


def build_sim_cell(cfg: Any, *, object_name: str | None = None, filled: bool | None = None,
                   location: int | None = None, style: str | None = None, seed: int | None = None,
                   clock: Callable[[], float] = time.monotonic) -> SimCell:
    """The MuJoCo cell for ``cfg`` (a ``HandoverConfig``); keyword arguments override ``cfg.sim``.

    ``seed`` defaults to ``cfg.run.seed``; trial ``i`` (``scene.begin_trial(i)``) uses ``seed + i``.
    Nothing runs yet: the world thread starts with the first of ``arm.start()``,
    ``gripper.activate()`` or ``camera.open()``. Call ``close()`` at the end.
    """
    sc = sim_config_of(cfg)
    object_name = sc.object if object_name is None else object_name
    filled = sc.filled if filled is None else filled
    location = sc.location if location is None else location
    style = sc.style if style is None else style
    seed = cfg.run.seed if seed is None else seed
    robot = cfg.robot
    calibs = [default_calibration(v.name, v.width, v.height) for v in cfg.cameras.views]
    for v in cfg.cameras.views:
        if v.calibration:
            log.warning("camera %s: calibration file %s ignored in the MuJoCo cell (built-in poses)", v.name,
                        v.calibration)
    world = World(sc, calibrations=calibs, object_name=object_name, filled=filled, robot_model=robot.model,
                  tcp_offset_m=robot.tcp_offset_m, start_joints_rad=robot.sim_start_joints_rad,
                  max_joint_speed_rps=robot.sim_max_joint_speed_rps, stroke_m=cfg.gripper.stroke_m,
                  stroke_time_s=cfg.gripper.sim_stroke_time_s, delivery_xy_m=cfg.task.delivery_pose[:2],
                  clock=clock, style=style, location=location, seed=seed)
    rate = sim_rate_hz(robot)
    backend = MujocoRobotBackend(world, model=robot.model, tcp_offset_m=robot.tcp_offset_m, rate_hz=rate, clock=clock,
                                 spin_s=cfg.control.spin_s)
    arm = ServoArm(backend, cfg.control, cfg.safety, clock=clock, servo_reject_limit=robot.servo_reject_limit)
    gripper = MujocoGripper(world, cfg.gripper, detect_force_n=sc.grasp_detect_force_n, clock=clock)
    # One synchronised rig: every view exposed at the same instant (the fps of the first view
    # unless sim.camera_fps sets it).
    rig = MujocoRig(world, calibs, sc.camera_fps or cfg.cameras.views[0].fps, render_rgb=sc.render_rgb,
                    render_depth=sc.render_depth, mask_min_pixels=sc.mask_min_pixels, clock=clock)
    observer = GroundTruthObserver(cfg.perception.triangulation.max_reprojection_px)
    scene = SimScene(world, seed=seed, object_name=object_name, filled=filled, location=location, style=style)
    return SimCell(world=world, arm=arm, backend=backend, gripper=gripper, cameras=rig.cameras, rig=rig,
                   observer=observer, scene=scene)
