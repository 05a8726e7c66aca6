"""The MuJoCo handover cell: the world thread that steps the cell's model, and its API for the devices.

Rendering: offscreen through EGL by default (``MUJOCO_GL`` is set to ``egl`` here unless the
environment already names one; ``osmesa`` also works, ~30 % slower on this CPU-only machine).
It must be set before ``mujoco`` is first imported, so import ``sim.world`` (or any ``sim``
MuJoCo module) before anything else imports ``mujoco``, or export ``MUJOCO_GL`` yourself.

The cell's model (table, UR5, 2F-85-like gripper, cameras on tripods, the person's hand and the
object it holds) is generated in ``sim.mjcf``; the contact, grip and clearance checks are
``sim.contacts.ContactMonitor``, a base class of ``World``; the person's motion is ``sim.person``.

The arm is kinematic: each physics step moves its joints toward the commanded joints at the joint
speed limit (qpos and qvel set before ``mj_step``), so contacts with the hand and the object are
real contacts while the arm follows its commands exactly. The fingers are dynamic: position
servos with a force limit (the grip force), their setpoint ramped at the 2F-85's stroke speed.

Threading: ``World.lock`` guards ``model``/``data``. The world thread holds it for a few steps at
a time; cameras take it only to copy the scene (``mjv_updateScene``) and the ground truth, and
render outside it.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import logging  # noqa: E402
import math  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from core.types import CameraCalibration, Mat4  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.contacts import ContactMonitor, GripState  # noqa: E402
from sim.mjcf import FINGER_OVERTRAVEL_M, build_mjcf, quat_from_R  # noqa: E402
from sim.objects import get_object  # noqa: E402
from sim.person import Person, PersonPlan, draw_plan  # noqa: E402

log = logging.getLogger(__name__)

# Checks run every this many physics steps (contacts, grip, release) / clearance.
CONTACT_EVERY = 5
CLEARANCE_EVERY = 10


@dataclass
class Truth:
    """Ground truth at one instant (copied under the lock)."""

    t_s: float  # the process clock
    t_sim_s: float
    T_base_wrist: Mat4
    T_base_object: Mat4
    object_centre_base: NDArray[np.float64]
    hand_visible: bool  # False for the person who never comes (hidden)


def _as_slice(ix: NDArray[np.int64]) -> slice | NDArray[np.int64]:
    """``ix`` as the slice it spans when its indices are consecutive (a faster index), else itself."""
    lo = int(ix[0])
    return slice(lo, lo + len(ix)) if np.array_equal(ix, np.arange(lo, lo + len(ix))) else ix


class World(ContactMonitor):
    """The cell's model and data, the world thread, the person and the trial's measurements.

    Its contact, grip and clearance checks are its base class ``ContactMonitor`` (``sim.contacts``).
    """

    def __init__(self, cfg: SimConfig, *, calibrations: Sequence[CameraCalibration], object_name: str,
                 filled: bool = False, robot_model: str = "ur5", tcp_offset_m: float = 0.174,
                 start_joints_rad: Sequence[float] = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0),
                 max_joint_speed_rps: float = math.pi, stroke_m: float = 0.085, stroke_time_s: float = 0.6,
                 delivery_xy_m: Sequence[float] = (0.45, -0.45), clock: Callable[[], float] = time.monotonic,
                 style: str = "hold", location: int | None = None, seed: int = 0) -> None:
        self.cfg = cfg
        self.spec = get_object(object_name)
        if filled and not self.spec.is_container:
            raise ValueError(f"object {object_name!r} is not a container: it cannot be filled")
        self.filled = filled
        self.fill_kg = self.spec.fill_mass_kg(cfg.fill_ratio, cfg.fill_density_kg_m3) if filled else 0.0
        self.robot_model = robot_model
        self.tcp_offset_m = tcp_offset_m
        self.stroke_m = stroke_m
        self.delivery_xy_m = np.asarray(delivery_xy_m[:2], dtype=np.float64)
        self.calibrations = tuple(calibrations)
        self.clock = clock
        self.dt = cfg.physics_dt_s
        self._finger_speed = (stroke_m / 2.0) / stroke_time_s
        self._max_step = max_joint_speed_rps * self.dt
        self.style = style
        self.location = location
        self.seed = seed
        plan = draw_plan(cfg, style=style, location=location, seed=seed)
        self.person = Person(plan, self.spec, cfg)
        T_wrist_obj = np.eye(4)
        from sim.person import OBJECT_BASE_W

        T_wrist_obj[:3, 3] = OBJECT_BASE_W
        self.T_wrist_obj = T_wrist_obj
        self.xml = build_mjcf(spec=self.spec, fill_kg=self.fill_kg, calibrations=self.calibrations,
                              delivery_xy_m=self.delivery_xy_m, robot_model=robot_model, tcp_offset_m=tcp_offset_m,
                              stroke_m=stroke_m, grip_force_n=cfg.grip_force_n, pad_friction=cfg.finger_friction,
                              dt_s=self.dt, wrist0=self.person.wrist_pose(0.0), T_wrist_obj=T_wrist_obj,
                              fill_ratio=cfg.fill_ratio)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.lock = threading.Lock()
        self._index_model()
        self._q_lo = self.model.jnt_range[[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
                                           for k in range(1, 7)], 0].copy()
        self._q_hi = self.model.jnt_range[[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
                                           for k in range(1, 7)], 1].copy()
        self._q = self._clip(start_joints_rad)
        self._q_target = self._q.copy()
        self._finger_goal = 0.0  # 0 open, else closed (the ctrl ramps towards it)
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._steps = 0
        self.lag_events = 0
        self.skipped_s = 0.0
        self._wall0 = clock()
        self._sim0 = 0.0
        self._busy_s = 0.0
        self._started_wall_s, self._started_sim_s = self._wall0, 0.0
        self._stopped_wall_s: float | None = None
        self.reset_trial(seed=seed, style=style, location=location)

    # ------------------------------------------------------------------ model bookkeeping
    def _index_model(self) -> None:
        m = self.model
        name = lambda t, i: mujoco.mj_id2name(m, t, i) or ""  # noqa: E731
        self._arm_qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")] for k in range(1, 7)])
        self._arm_dadr = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")] for k in range(1, 7)])
        # As slices where the six are consecutive (they are in this model): written every step.
        self._arm_q_ix: slice | NDArray[np.int64] = _as_slice(self._arm_qadr)
        self._arm_d_ix: slice | NDArray[np.int64] = _as_slice(self._arm_dadr)
        self._fing_qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"finger_{s}")] for s in "lr"])
        self._fing_dadr = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"finger_{s}")] for s in "lr"])
        self._act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"finger_{s}") for s in "lr"])
        self._act_ids = tuple(int(a) for a in self._act)  # Python ints: scalar indexing every step
        self._obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self._obj_qadr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")]
        self._obj_dadr = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")]
        self._hand_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self._hand_mocap = m.body_mocapid[self._hand_body]
        self._mocap_R_key = b""  # the hand orientation last written to mocap_quat (its bytes)
        self._weld = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "hold")
        self._grip_weld = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "grip")
        self._flange_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "flange")
        self._gripped = False
        self._grip_prev: tuple[float, NDArray[np.float64]] | None = None
        self._tcp_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        names = [name(mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(m.ngeom)]
        self.geom_names = names
        self.robot_geoms = np.array([i for i, n in enumerate(names) if n.startswith(("arm_", "grip_", "pad_"))])
        self.hand_geoms = np.array([i for i, n in enumerate(names) if n.startswith(("hand_", "forearm"))])
        self.object_geoms = np.array([i for i, n in enumerate(names) if n.startswith("obj_")])
        self._pad = (names.index("pad_l"), names.index("pad_r"))
        self._is_robot = np.zeros(m.ngeom, bool)
        self._is_robot[self.robot_geoms] = True
        self._is_hand = np.zeros(m.ngeom, bool)
        self._is_hand[self.hand_geoms] = True
        self._is_obj = np.zeros(m.ngeom, bool)
        self._is_obj[self.object_geoms] = True
        self._is_robot_or_obj = self._is_robot | self._is_obj  # the tool with what it holds
        # Segmentation labels per geom: 1 hand (palm and fingers, not the forearm), 2 object.
        self.geom_label = np.zeros(m.ngeom, np.uint8)
        self.geom_label[[i for i, n in enumerate(names) if n.startswith("hand_")]] = 1
        self.geom_label[self.object_geoms] = 2
        self._f6 = np.zeros(6)
        self._fromto = np.zeros(6)

    # ------------------------------------------------------------------ trials
    def reset_trial(self, *, seed: int, style: str | None = None, location: int | None = None) -> PersonPlan:
        """A new person with the object in hand; the arm stays where it is (its control thread runs on)."""
        style = self.style if style is None else style
        plan = draw_plan(self.cfg, style=style, location=location if location is not None else self.location, seed=seed)
        with self.lock:
            m, d = self.model, self.data
            self.person = Person(plan, self.spec, self.cfg)
            self._trial_t0 = float(d.time)
            # The object back in the hand, at rest; the weld on again.
            T_w = self.person.wrist_pose(0.0)
            self._set_mocap(T_w)
            T_o = T_w @ self.T_wrist_obj
            d.qpos[self._obj_qadr:self._obj_qadr + 3] = T_o[:3, 3]
            d.qpos[self._obj_qadr + 3:self._obj_qadr + 7] = quat_from_R(T_o[:3, :3])
            d.qvel[self._obj_dadr:self._obj_dadr + 6] = 0.0
            d.eq_active[self._weld] = 1
            self._set_grip_lock(False)
            self._write_arm(self._q, np.zeros(6))
            mujoco.mj_forward(m, d)
            # Measurements of this trial.
            self._held_since: float | None = None
            self.hand_contact_events = 0
            self._hand_pairs: set[tuple[int, int]] = set()
            self.min_clearance_m = math.inf
            self.min_clearance_where: tuple[float, str, str] = (0.0, "", "")
            self.max_tilt_deg = 0.0
            self._released = False
        return plan

    def trial_time(self) -> float:
        return float(self.data.time) - self._trial_t0

    # ------------------------------------------------------------------ the thread
    def start(self) -> None:
        """Start the world thread (idempotent): physics paced to the wall clock."""
        if self._thread is not None:
            return
        self._running.set()
        self._wall0 = self.clock()
        self._sim0 = float(self.data.time)
        self._started_wall_s, self._started_sim_s = self._wall0, self._sim0
        self._thread = threading.Thread(target=self._run, name="mujoco-world", daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._running.is_set()

    def stop(self) -> None:
        """Stop the world thread. Idempotent."""
        self._running.clear()
        th, self._thread = self._thread, None
        if th is not None:
            self._stopped_wall_s = self.clock()
        if th is not None:
            th.join(timeout=2.0)

    def _run(self) -> None:
        chunk = 4
        last_warn = -math.inf
        while self._running.is_set():
            now = self.clock()
            due = int(((now - self._wall0) - (float(self.data.time) - self._sim0)) / self.dt)
            if due * self.dt > self.cfg.max_lag_s:
                lag = due * self.dt
                self.lag_events += 1
                self.skipped_s += lag
                if now - last_warn > 5.0:
                    log.warning("the MuJoCo world fell %.0f ms behind the wall clock; continuing from now", lag * 1e3)
                    last_warn = now
                self._wall0, self._sim0 = now, float(self.data.time)
                due = 1
            if due > 0:
                t0 = time.perf_counter()
                with self.lock:
                    for _ in range(min(due, chunk)):
                        self._step_locked()
                self._busy_s += time.perf_counter() - t0
                if due > chunk:
                    continue
            # Sleep until the next step is due.
            nxt = self._wall0 + (float(self.data.time) - self._sim0) + self.dt
            wait = nxt - self.clock()
            if wait > 0:
                time.sleep(wait)

    def step(self, n: int = 1) -> None:
        """Step ``n`` times now (tests and tools; not while the world thread runs)."""
        with self.lock:
            for _ in range(n):
                self._step_locked()

    def realtime_stats(self) -> dict[str, float]:
        """How well the world kept to the wall clock since ``start()``.

        ``realtime_factor``: sim seconds per wall second (1.0 when the physics kept up; below 1
        when the world fell behind and skipped, ``skipped_s`` in all, ``lag_events`` times);
        ``physics_speedup``: sim seconds per second the world thread spent stepping (the headroom
        of the physics alone; below 1 the machine cannot run the cell in real time).
        """
        sim_s = self._steps * self.dt
        end_s = self._stopped_wall_s if self._stopped_wall_s is not None else self.clock()
        wall_s = end_s - self._started_wall_s if self._steps else 0.0
        advanced_s = float(self.data.time) - self._started_sim_s
        return {"steps": float(self._steps), "busy_s": self._busy_s, "wall_s": wall_s,
                "realtime_factor": advanced_s / wall_s if wall_s > 0 else float("nan"),
                "physics_speedup": sim_s / self._busy_s if self._busy_s > 0 else float("nan"),
                "lag_events": float(self.lag_events), "skipped_s": self.skipped_s}

    # ------------------------------------------------------------------ one step (lock held)
    def _set_mocap(self, T: Mat4) -> None:
        self.data.mocap_pos[self._hand_mocap] = T[:3, 3]
        # The hand keeps one orientation for a whole trial: convert it once, not every step.
        R_key = T[:3, :3].tobytes()
        if R_key != self._mocap_R_key:
            self.data.mocap_quat[self._hand_mocap] = quat_from_R(T[:3, :3])
            self._mocap_R_key = R_key

    def _write_arm(self, q: NDArray[np.float64], qd: NDArray[np.float64]) -> None:
        self.data.qpos[self._arm_q_ix] = q
        self.data.qvel[self._arm_d_ix] = qd

    def _step_locked(self) -> None:
        m, d = self.model, self.data
        t = float(d.time) - self._trial_t0
        # The arm: toward the commanded joints at the joint speed limit (whole step scaled).
        dq = self._q_target - self._q
        big = float(np.abs(dq).max())
        if big > self._max_step:
            dq *= self._max_step / big
        self._write_arm(self._q, dq / self.dt)
        self._q = self._q + dq
        # The fingers: the servo setpoint ramps at the stroke speed toward open or closed.
        goal = self._finger_goal
        step = self._finger_speed * self.dt
        ctrl = d.ctrl
        for a in self._act_ids:
            c = float(ctrl[a])
            ctrl[a] = min(c + step, goal) if goal > c else max(c - step, goal)
        # The person.
        self._set_mocap(self.person.wrist_pose(t))
        mujoco.mj_step(m, d)
        # Remove the integrator's drift of the kinematic arm.
        d.qpos[self._arm_q_ix] = self._q
        self._steps += 1
        if self._steps % CONTACT_EVERY == 0:
            self._check_contacts(t)
        if not self._released and self._steps % CLEARANCE_EVERY == 0:
            self._check_clearance()

    # ------------------------------------------------------------------ API for the backends
    def _clip(self, q: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
        """Joints inside the model's limits (the elbow +-pi: an angle beyond is wrapped, the same pose)."""
        q = np.asarray(q, dtype=np.float64).reshape(6).copy()
        if q[2] > math.pi:
            q[2] -= 2 * math.pi
        elif q[2] < -math.pi:
            q[2] += 2 * math.pi
        return np.clip(q, self._q_lo, self._q_hi)

    def set_arm_target(self, q: NDArray[np.float64]) -> None:
        """Joints the arm moves to at the joint speed limit (clipped into the joint limits)."""
        q = self._clip(q)
        with self.lock:
            self._q_target = q

    def arm_joints(self) -> NDArray[np.float64]:
        with self.lock:
            return self._q.copy()

    def set_arm_joints(self, q: Sequence[float]) -> None:
        """Put the arm at ``q`` at once (before the control thread starts; tests)."""
        q = self._clip(q)
        with self.lock:
            self._q = q
            self._q_target = q.copy()
            self._write_arm(self._q, np.zeros(6))
            mujoco.mj_forward(self.model, self.data)

    def tcp_pose(self) -> Mat4:
        """The TCP site pose in MuJoCo (the check of the model against ``control.kinematics.fk``)."""
        with self.lock:
            T = np.eye(4)
            T[:3, :3] = self.data.site_xmat[self._tcp_site].reshape(3, 3)
            T[:3, 3] = self.data.site_xpos[self._tcp_site]
            return T

    def command_gripper(self, close: bool) -> None:
        with self.lock:
            self._finger_goal = (self.stroke_m / 2.0 + FINGER_OVERTRAVEL_M) if close else 0.0
            if not close:
                self._set_grip_lock(False)
                # The 2F-85 opens from where its fingers are: start the ramp there, not from the
                # closing setpoint that ran on past the object (which would cost ~0.9 s of travel
                # before the fingers move at all).
                q = self.data.qpos[self._fing_qadr]
                self.data.ctrl[self._act] = np.minimum(self.data.ctrl[self._act], q)

    def gripper_motion(self) -> tuple[float, float, bool, float]:
        """(width m, max finger speed m/s, setpoint still ramping, sim time s)."""
        with self.lock:
            d = self.data
            v = float(np.max(np.abs(d.qvel[self._fing_dadr])))
            ramping = bool(np.any(np.abs(d.ctrl[self._act] - self._finger_goal) > 1e-9))
            return self._width_locked(), v, ramping, float(d.time)

    @property
    def grip_locked(self) -> bool:
        """The object is held by the pads' static friction (see ``_update_grip_lock``)."""
        return self._gripped

    def grip_state(self) -> GripState:
        with self.lock:
            return self._grip_locked()

    def truth_locked(self) -> Truth:
        """Ground truth now; call with ``lock`` held (cameras copy their scene under the same lock)."""
        d = self.data
        Tw = np.eye(4)
        Tw[:3, :3] = d.xmat[self._hand_body].reshape(3, 3)
        Tw[:3, 3] = d.xpos[self._hand_body]
        To = np.eye(4)
        To[:3, :3] = d.xmat[self._obj_body].reshape(3, 3)
        To[:3, 3] = d.xpos[self._obj_body]
        return Truth(t_s=self.clock(), t_sim_s=float(d.time), T_base_wrist=Tw, T_base_object=To,
                     object_centre_base=self._object_centre_locked(), hand_visible=not self.person.hidden)

    def truth(self) -> Truth:
        with self.lock:
            return self.truth_locked()

    @property
    def released(self) -> bool:
        return self._released

    def object_state(self) -> dict[str, float | bool | NDArray[np.float64]]:
        """The object now: base centre, tilt (deg), speed, pad contact, on the table / floor."""
        with self.lock:
            d = self.data
            base = d.xpos[self._obj_body].copy()
            zz = float(d.xmat[self._obj_body][8])
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, zz))))
            v = float(np.linalg.norm(d.qvel[self._obj_dadr:self._obj_dadr + 3]))
            grip = self._grip_locked()
            pairs = self._contact_pairs()
            table = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
            floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
            def touching(g: int) -> bool:
                if not pairs.shape[0]:
                    return False
                return bool(np.any(((pairs[:, 0] == g) & self._is_obj[pairs[:, 1]]) | ((pairs[:, 1] == g) & self._is_obj[pairs[:, 0]])))
            return {"base": base, "tilt_deg": tilt, "speed_mps": v, "in_gripper": grip.touch_l or grip.touch_r,
                    "on_table": touching(table), "on_floor": touching(floor) or base[2] < -0.1,
                    "max_tilt_deg": self.max_tilt_deg, "released_by_person": self._released}
