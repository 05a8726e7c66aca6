"""A scripted handover scene: the dry run of the whole application without a physics simulator.

A scripted person brings an object from a start line to a handover location, holds it still or
sways, lets go once the gripper holds it, and the object then moves with the gripper until it is
released. The cameras of this scene produce blank images on their own threads at the configured
rate, and its perceiver reports the person's ground truth for each frame's capture time, so the
camera threads, stereo sync, perception worker, state machine and control thread all run for real.
It has no contact physics: ``hand_contacts`` stays unknown (``None``) in its records.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from control.backends.base import RobotBackend
from control.config import ControlConfig, SimGripperConfig, SimRobotConfig
from control.interface import Gripper
from core.geometry import standoff_pose
from core.scene import TrialMetrics, TrialSetup
from core.types import CameraCalibration, CameraFrame, HandoverTarget, Mat4, StereoFrame
from perception.cameras.base import Camera
from perception.config import CamerasConfig
from perception.pipeline import Perceiver
from sim.config import ScriptedConfig

log = logging.getLogger(__name__)

# The gripper has closed on the object when its opening is within this of the object's width.
CLOSED_ON_OBJECT_TOL_M = 0.004
# The TCP must be this close to the object centre for the fingers to close on it.
GRASP_CAPTURE_RADIUS_M = 0.025
# The person's hand: a blob of points behind the object as seen from the robot.
HAND_OFFSET_M = 0.07
HAND_RADIUS_M = 0.04
HAND_POINTS = 60
WITHDRAW_SPEED_MPS = 0.8


class ScriptedPerson:
    """The person and the object of one trial. Thread-safe: read by the worker, the gripper probe."""

    def __init__(self, cfg: ScriptedConfig, *, seed: int, delivery_xy_m: tuple[float, float] = (0.0, 0.0),
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.seed = seed
        self.delivery_xy_m = np.asarray(delivery_xy_m, dtype=np.float64)
        self._clock = clock
        self._lock = threading.Lock()
        self._rng = np.random.default_rng(seed)
        self._hand_local = self._rng.normal(size=(HAND_POINTS, 3)) * HAND_RADIUS_M / 2
        self.reset()

    def reset(self) -> None:
        with self._lock:
            self._t0 = self._clock()
            self.attached = False
            self.released_at: np.ndarray | None = None
            self._attach_offset: np.ndarray | None = None
            self._closed_on: tuple[Mat4, np.ndarray] | None = None
            self._approach_seen_s: float | None = None
            self.min_clearance_m = float("inf")
            self._last_tcp: Mat4 | None = None

    def begin_trial(self, index: int) -> TrialSetup:
        self.reset()
        return TrialSetup(object="scripted_object", filled=False, location=None, style=self.cfg.behaviour,
                          seed=self.seed + index)

    def trial_metrics(self) -> TrialMetrics:
        """Delivery error and hand clearance; contacts are unknown without contact physics."""
        with self._lock:
            d_mm = None
            if self.released_at is not None:
                d_mm = float(np.linalg.norm(self.released_at[:2] - self.delivery_xy_m) * 1000.0)
            clearance = self.min_clearance_m if np.isfinite(self.min_clearance_m) else None
        return TrialMetrics(d_mm=d_mm, hand_contacts=None, min_hand_clearance_m=clearance)

    def _scripted_position(self, t: float) -> np.ndarray:
        start = np.asarray(self.cfg.start_m)
        goal = np.asarray(self.cfg.handover_m)
        travel_s = float(np.linalg.norm(goal - start)) / self.cfg.speed_mps
        tm = t - self.cfg.delay_s
        if tm <= 0:
            return start.copy()
        if tm < travel_s:
            return start + (goal - start) * (tm / travel_s)
        p = goal.copy()
        if self.cfg.behaviour == "sway":
            p[1] += self.cfg.sway_m * np.sin(2 * np.pi * self.cfg.sway_hz * (tm - travel_s))
        if self.cfg.behaviour == "withdraw":
            tw = tm - travel_s - self.cfg.withdraw_after_s
            if tw > 0:
                back = start - goal
                p = goal + back / np.linalg.norm(back) * min(WITHDRAW_SPEED_MPS * tw, 1.0)
        return p

    def object_position(self, t_s: float, T_base_tcp: Mat4 | None = None) -> np.ndarray:
        with self._lock:
            if self.released_at is not None:
                return self.released_at.copy()
            if self.attached and T_base_tcp is not None and self._attach_offset is not None:
                return T_base_tcp[:3, :3] @ self._attach_offset + T_base_tcp[:3, 3]
        return self._scripted_position(t_s - self._t0)

    def visible(self, t_s: float) -> bool:
        """The robot may act once the person has moved the object beyond the start line."""
        return self.cfg.behaviour != "never" and (t_s - self._t0) > self.cfg.delay_s

    def hand_points(self, p_obj: np.ndarray) -> np.ndarray:
        away = p_obj.copy()
        away[2] = 0.0
        n = float(np.linalg.norm(away))
        direction = away / n if n > 0 else np.array([1.0, 0.0, 0.0])
        return p_obj + direction * HAND_OFFSET_M + self._hand_local

    def update(self, T_base_tcp: Mat4, gripper_width_m: float) -> None:
        """Attach the object to closed fingers, release it when they open; track hand clearance."""
        now = self._clock()
        p = self.object_position(now, T_base_tcp)
        with self._lock:
            self._last_tcp = T_base_tcp
            if not self.attached and self.released_at is None:
                clearance = float(np.min(np.linalg.norm(self.hand_points(p) - T_base_tcp[:3, 3], axis=1)))
                self.min_clearance_m = min(self.min_clearance_m, clearance)
                if self._closed_on is not None and gripper_width_m <= self.cfg.object_width_m + CLOSED_ON_OBJECT_TOL_M:
                    # The fingers closed on the object where the probe found it: the person feels
                    # the pull and lets go.
                    T_tcp, p_then = self._closed_on
                    self.attached = True
                    self._attach_offset = T_tcp[:3, :3].T @ (p_then - T_tcp[:3, 3])
                    log.info("the person let go: the gripper holds the object")
            elif self.attached and gripper_width_m > self.cfg.object_width_m + 2 * CLOSED_ON_OBJECT_TOL_M:
                self.attached = False
                self.released_at = p.copy()
                self.released_at[2] = 0.0  # put down on the table
                log.info("object released at %s", np.round(p, 3).tolist())

    def probe(self) -> float | None:
        """The gripper's question: is an object between the fingers? Its width, else None."""
        with self._lock:
            tcp = self._last_tcp
        if tcp is None:
            return None
        p = self.object_position(self._clock(), tcp)
        if self.released_at is None and float(np.linalg.norm(tcp[:3, 3] - p)) <= GRASP_CAPTURE_RADIUS_M:
            with self._lock:
                self._closed_on = (tcp.copy(), p.copy())
            return self.cfg.object_width_m
        return None


class ScriptedCamera(Camera):
    """Blank frames at ``fps`` from the camera's own thread, stamped on the process clock."""

    def __init__(self, calibration: CameraCalibration, fps: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(calibration)
        self._period_s = 1.0 / fps
        self._clock = clock
        self._next_s = 0.0
        self._index = 0
        self._image = np.full((calibration.height, calibration.width, 3), 127, np.uint8)

    def open(self) -> None:
        self._next_s = self._clock()

    def read(self, timeout_s: float) -> CameraFrame:
        delay = self._next_s - self._clock()
        if delay > timeout_s:
            raise TimeoutError(f"{self!r}: no frame within {timeout_s} s")
        if delay > 0:
            time.sleep(delay)
        self._next_s += self._period_s
        frame = CameraFrame(camera=self.name, index=self._index, t_s=self._clock(), image=self._image)
        self._index += 1
        return frame

    def close(self) -> None:
        pass


class ScriptedWorld:
    """The scripted cell (``cameras.type: scripted``): the person is the scene, the cameras draw
    blank frames, the ``type: sim`` gripper feels the object the person holds and the arm is the
    kinematic simulator. Nothing here runs a thread of its own; ``close()`` has nothing to stop.
    ``cfg``: the ``handover.config.HandoverConfig`` (its scripted, run and task sections)."""

    def __init__(self, cfg: Any, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.person = ScriptedPerson(cfg.scripted, seed=cfg.run.seed,
                                     delivery_xy_m=(cfg.task.delivery_pose[0], cfg.task.delivery_pose[1]), clock=clock)
        self.scene = self.person

    def cameras(self, cfg: CamerasConfig, *, clock: Callable[[], float]) -> list[Camera]:
        from sim.cell import view_calibration

        return [ScriptedCamera(view_calibration(v), v.fps, clock=clock) for v in cfg.views]

    def robot_backend(self, cfg: SimRobotConfig, control_cfg: ControlConfig, *,
                      clock: Callable[[], float]) -> RobotBackend:
        from control.factory import kinematic_backend

        return kinematic_backend(cfg, control_cfg, clock=clock)

    def gripper(self, cfg: SimGripperConfig, *, clock: Callable[[], float], sleep: Callable[[float], None]) -> Gripper:
        from control.gripper.sim import SimGripper

        return SimGripper(cfg, object_probe=self.person.probe, clock=clock, sleep=sleep)

    def stats(self) -> dict[str, float]:
        return {}  # no physics, no renders

    def close(self) -> None:
        pass


def side_grasp(p_obj: np.ndarray) -> Mat4:
    """A horizontal grasp of an upright object from the robot's side, closing sideways."""
    a = p_obj.copy()
    a[2] = 0.0
    n = float(np.linalg.norm(a))
    z = a / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, p_obj
    return T


class _Task(Protocol):
    """What the scripted perceiver reads of the task section (``handover.config.TaskConfig``)."""

    standoff_m: float


class ScriptedPerceiver(Perceiver):
    """Reports the scripted person's object and hand at each frame's capture time."""

    def __init__(self, person: ScriptedPerson, task: _Task, gripper: Gripper) -> None:
        self.person = person
        self.task = task
        self.gripper = gripper

    def process(self, frame: StereoFrame, T_base_tcp: Mat4) -> HandoverTarget:
        self.person.update(T_base_tcp, self.gripper.width_m())
        if not self.person.visible(frame.t_s):
            return HandoverTarget(t_s=frame.t_s, frame_index=frame.index, valid=False,
                                  reason="no hand-object pair in view")
        p = self.person.object_position(frame.t_s, T_base_tcp)
        T_grasp = side_grasp(p)
        return HandoverTarget(
            t_s=frame.t_s, frame_index=frame.index, valid=True, T_base_grasp=T_grasp,
            T_base_standoff=standoff_pose(T_grasp, self.task.standoff_m), width_m=self.person.cfg.object_width_m,
            object_centroid_base=p, hand_points_base=None if self.person.attached else self.person.hand_points(p),
            quality=None, centroid_checked=True,
        )

    def reset(self) -> None:
        self.person.reset()
