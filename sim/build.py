"""The MuJoCo cell's world as one resource: ``SimWorld``, built once per cell from the config.

The devices of the cell come from the same factories as a real cell's, by the same ``type:`` keys
(``cameras.type: sim``, ``robot.type: sim``, ``gripper.type: sim``): ``handover.cell`` builds
the ``SimWorld`` and hands it to ``perception.cameras.factory.make_cameras`` and
``control.factory.make_arm`` / ``make_gripper``, whose sim backends it provides (the camera rig,
the MuJoCo arm, the force-limited gripper). The world also holds the scene (trial set-up and
measurements) and the ground-truth observer of ``perception.type: sim``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from sim.world import World  # noqa: I001  (first: sets MUJOCO_GL before mujoco is imported)

from control.config import ControlConfig, SimGripperConfig, SimRobotConfig
from control.factory import sim_rate_hz
from core.errors import InputError
from perception.config import CamerasConfig
from sim.backends import MujocoGripper, MujocoRobotBackend
from sim.cell import default_calibration
from sim.config import SimConfig
from sim.observer import GroundTruthObserver
from sim.rig import MujocoRig, RigCamera
from sim.scene import SimScene

log = logging.getLogger(__name__)


def sim_config_of(cfg: Any) -> SimConfig:
    """The ``sim`` section of a root config, or the defaults where the root has none (yet)."""
    sc = getattr(cfg, "sim", None)
    return sc if isinstance(sc, SimConfig) else SimConfig()


class SimWorld:
    """The MuJoCo world of one cell (``cfg`` a ``HandoverConfig``): physics, the person, the object.

    The trial comes from ``cfg.sim`` (object, filled, location as a 0-based index, style) and
    ``cfg.run.seed``; trial ``i`` (``scene.begin_trial(i)``) uses ``seed + i``. Nothing runs yet:
    the world thread starts with the first of the arm's ``start()``, the gripper's ``activate()``
    or a camera's ``open()``. ``close()`` stops the rig and the world thread, after the devices
    were closed; it is idempotent and never raises.
    """

    def __init__(self, cfg: Any, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.sim = sc = sim_config_of(cfg)
        seed = cfg.run.seed
        robot = cfg.robot
        self.calibrations = [default_calibration(v.name, v.width, v.height) for v in cfg.cameras.views]
        for v in cfg.cameras.views:
            if v.calibration:
                log.warning("camera %s: calibration file %s ignored in the MuJoCo cell (built-in poses)", v.name,
                            v.calibration)
        self.world = World(sc, calibrations=self.calibrations, object_name=sc.object, filled=sc.filled,
                           robot_model=robot.model, tcp_offset_m=robot.tcp_offset_m,
                           start_joints_rad=robot.sim_start_joints_rad,
                           max_joint_speed_rps=robot.sim_max_joint_speed_rps, stroke_m=cfg.gripper.stroke_m,
                           stroke_time_s=cfg.gripper.sim_stroke_time_s, delivery_xy_m=cfg.task.delivery_pose[:2],
                           clock=clock, style=sc.style, location=sc.location, seed=seed)
        self.scene = SimScene(self.world, seed=seed, object_name=sc.object, filled=sc.filled, location=sc.location,
                              style=sc.style)
        self.observer = GroundTruthObserver(cfg.perception.triangulation.max_reprojection_px)
        self.rig: MujocoRig | None = None
        self.backend: MujocoRobotBackend | None = None

    # ------------------------------------------------------------------ the factories' sim backends
    def cameras(self, cfg: CamerasConfig, *, clock: Callable[[], float]) -> list[RigCamera]:
        """The views as one synchronised rig: every view exposed at the same instant (at the fps of
        the first view unless ``sim.camera_fps`` sets it). Built once; later calls return the same."""
        names = [v.name for v in cfg.views]
        if names != [c.name for c in self.calibrations]:
            raise InputError(f"cameras.views {names} are not the views the MuJoCo world was built with "
                             f"({[c.name for c in self.calibrations]})")
        if self.rig is None:
            sc = self.sim
            self.rig = MujocoRig(self.world, self.calibrations, sc.camera_fps or cfg.views[0].fps,
                                 render_rgb=sc.render_rgb, render_depth=sc.render_depth,
                                 mask_min_pixels=sc.mask_min_pixels, clock=clock)
        return list(self.rig.cameras)

    def robot_backend(self, cfg: SimRobotConfig, control_cfg: ControlConfig, *,
                      clock: Callable[[], float]) -> MujocoRobotBackend:
        """The MuJoCo UR at the servo rate of the controller it mimics."""
        self.backend = MujocoRobotBackend(self.world, model=cfg.model, tcp_offset_m=cfg.tcp_offset_m,
                                          rate_hz=sim_rate_hz(cfg), clock=clock, spin_s=control_cfg.spin_s)
        return self.backend

    def gripper(self, cfg: SimGripperConfig, *, clock: Callable[[], float],
                sleep: Callable[[float], None]) -> MujocoGripper:
        return MujocoGripper(self.world, cfg, detect_force_n=self.sim.grasp_detect_force_n, clock=clock, sleep=sleep)

    # ------------------------------------------------------------------ the resource
    def close(self) -> None:
        if self.rig is not None:
            self.rig.close()
        self.world.stop()

    def stats(self) -> dict[str, Any]:
        """The world's real-time statistics and the cameras' mean render time (ms)."""
        out: dict[str, Any] = dict(self.world.realtime_stats())
        if self.rig is not None:
            out["render_ms"] = {c.name: c.mean_render_ms() for c in self.rig.cameras}
            out["rig"] = self.rig.stats()
        return out
