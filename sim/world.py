"""The MuJoCo handover cell: the model (generated MJCF) and the world thread that steps it.

Rendering: offscreen through EGL by default (``MUJOCO_GL`` is set to ``egl`` here unless the
environment already names one; ``osmesa`` also works, ~30 % slower on this CPU-only machine).
It must be set before ``mujoco`` is first imported, so import ``sim.world`` (or any ``sim``
MuJoCo module) before anything else imports ``mujoco``, or export ``MUJOCO_GL`` yourself.

The world: a table (top at z = 0, the base frame: the UR base at the origin, x towards the
person, z up) with the delivery target marked, a UR5 built from its DH parameters (capsule links;
its TCP agrees with ``control.kinematics.fk``), a Robotiq 2F-85-like parallel gripper (85 mm
stroke, force-limited fingers with friction pads), the cameras of ``sim.cell.default_calibration``
on tripods, a mocap-driven human hand and the object it holds (an equality weld, switched off when
the person lets go).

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

from control.kinematics import UR_DH, DHParams  # noqa: E402
from core.types import CameraCalibration, Mat4  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.objects import ObjectSpec, get_object  # noqa: E402
from sim.person import PALM_CENTRE_W, PALM_HALF_M, Person, PersonPlan, draw_plan  # noqa: E402

log = logging.getLogger(__name__)

# Collision bits: static world 1, robot 2, object 4, hand 8. The object meets the table and the
# robot; the hand meets the robot only (it holds the object through the weld); the robot never
# meets itself or the table.
_STATIC = 'contype="1" conaffinity="0"'
_ROBOT = 'contype="2" conaffinity="8"'
_OBJECT = 'contype="4" conaffinity="3"'
_HAND = 'contype="8" conaffinity="2"'
_VISUAL = 'contype="0" conaffinity="0"'

TABLE_X_M = (-0.40, 0.75)
TABLE_Y_M = (-0.75, 0.75)
TABLE_THICKNESS_M = 0.04
FLOOR_Z_M = -0.75
TARGET_RADIUS_M = 0.04
# Gripper geometry along the flange z axis, relative to the TCP (the point between the pads).
PALM_TO_TCP_M = 0.05  # the palm face lies this far behind the TCP
PAD_HALF_M = (0.003, 0.011, 0.02)  # thickness, width (y), length (z): the 2F-85's 22 mm pads
# The gripper body's half thickness across the closing direction (perception.grasps.palm_width_m / 2).
PALM_HALF_THICKNESS_M = 0.02
FINGER_MASS_KG = 0.1
FINGER_KP = 5000.0  # N/m: the finger servo; force limited to the grip force
# The fingers close this far past each other's pad, so the servo presses with the full force.
FINGER_OVERTRAVEL_M = 0.02
ARM_ARMATURE = 10.0  # kg m^2: makes the kinematic arm immovable by contacts between overwrites
# The 2F-85's fingers are not back-drivable: a large reflected inertia on the finger joints.
FINGER_ARMATURE = 0.2
# Grasp contacts (pads and objects): stiff, so a 6 g cup squeezed with 40 N is not crushed into
# the pads. MuJoCo's soft contacts scale with the effective mass; the penetration at force f is
# about f (1 - d) / d / (m_eff k), with d the impedance and k = 1 / timeconst^2: d -> 0.999 and
# the smallest safe time constant (2 steps) keep it at ~0.1 mm for the lightest object.
GRASP_SOLREF = "0.01 1"
GRASP_SOLIMP = "0.999 0.9999 0.001"
# Pads pressing with at least this fraction of the grip force have clamped the object: the grip
# lock (static friction) engages, and a person's hold can feel the arm pull.
CLAMP_FRACTION = 0.75
# A new minimum robot-hand clearance below this (m) goes into the log, with the two geoms.
CLEARANCE_NOTE_M = 0.01
# Checks run every this many physics steps (contacts, grip, release) / clearance.
CONTACT_EVERY = 5
CLEARANCE_EVERY = 10
CLEARANCE_MAX_M = 1.0


def _f(v: float) -> str:
    return f"{v:.6g}"


def _vec(v: Sequence[float]) -> str:
    return " ".join(_f(float(x)) for x in v)


def _quat_from_R(R: NDArray[np.float64]) -> NDArray[np.float64]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def mujoco_camera_pose(calib: CameraCalibration) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """pos, quat and fovy (deg) of the MuJoCo camera matching an OpenCV calibration.

    MuJoCo cameras look along -z with y up; OpenCV's look along +z with y down: flip y and z.
    The principal point must be the image centre (true of the built-in calibration).
    """
    T = np.asarray(calib.T_base_cam, dtype=np.float64)
    R = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    fy = float(calib.K[1, 1])
    fovy = math.degrees(2.0 * math.atan(calib.height / 2.0 / fy))
    return T[:3, 3].copy(), _quat_from_R(R), fovy


def _arm_xml(dh: DHParams, tcp_offset_m: float, stroke_m: float, grip_force_n: float, pad_friction: float,
             joint_range: Sequence[tuple[float, float]]) -> tuple[str, str]:
    """The arm bodies (nested in the world body) and the finger actuators."""
    radii = (0.06, 0.054, 0.045, 0.04, 0.04, 0.04)
    housing = (0.06, 0.06, 0.05, 0.045, 0.045, 0.04)
    parts: list[str] = []
    pos, quat = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    for j in range(6):
        # Body j+1 is DH frame j turned by joint j+1 about its z axis; the next body sits at
        # Tz(d) Tx(a) Rx(alpha) in it (standard DH), so the chain's flange frame is fk's.
        d, a, alpha = dh.d[j], dh.a[j], dh.alpha[j]
        lo, hi = joint_range[j]
        r = radii[j]
        parts.append(f'<body name="link{j + 1}" pos="{_vec(pos)}" quat="{_vec(quat)}" gravcomp="1">')
        parts.append(f'<joint name="j{j + 1}" type="hinge" axis="0 0 1" range="{_f(lo)} {_f(hi)}" '
                     f'armature="{_f(ARM_ARMATURE)}" damping="0"/>')
        # The joint housing, along the joint axis.
        parts.append(f'<geom name="arm_h{j + 1}" type="cylinder" size="{_f(housing[j])} 0.06" {_ROBOT} '
                     f'rgba="0.35 0.55 0.75 1" mass="1.5"/>')
        if abs(d) > 1e-9:
            parts.append(f'<geom name="arm_d{j + 1}" type="capsule" fromto="0 0 0 0 0 {_f(d)}" size="{_f(r)}" '
                         f'{_ROBOT} rgba="0.75 0.77 0.8 1" mass="1"/>')
        if abs(a) > 1e-9:
            parts.append(f'<geom name="arm_a{j + 1}" type="capsule" fromto="0 0 {_f(d)} {_f(a)} 0 {_f(d)}" '
                         f'size="{_f(r)}" {_ROBOT} rgba="0.75 0.77 0.8 1" mass="3"/>')
        pos, quat = (a, 0.0, d), (math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0)
    # The flange frame (DH frame 6) and the gripper on it.
    parts.append(f'<body name="flange" pos="{_vec(pos)}" quat="{_vec(quat)}" gravcomp="1">')
    parts.append(_gripper_xml(tcp_offset_m, stroke_m, pad_friction))
    parts.append("</body>")
    closes = ["</body>"] * 6
    body = "\n".join(parts) + "\n" + "\n".join(closes)
    half = stroke_m / 2.0
    act = []
    for side in ("l", "r"):
        act.append(f'<position name="finger_{side}" joint="finger_{side}" kp="{_f(FINGER_KP)}" dampratio="1" '
                   f'ctrlrange="0 {_f(half + FINGER_OVERTRAVEL_M)}" forcerange="{_f(-grip_force_n)} {_f(grip_force_n)}"/>')
    return body, "\n".join(act)


def _gripper_xml(tcp: float, stroke_m: float, pad_friction: float) -> str:
    half = stroke_m / 2.0
    palm_z = tcp - PALM_TO_TCP_M  # palm face
    pt, pw, pl = PAD_HALF_M
    link_t = 0.005
    link_x = half + 2 * pt + link_t
    link_z0, link_z1 = palm_z, tcp + pl
    out = [
        f'<site name="tcp" pos="0 0 {_f(tcp)}" size="0.004" rgba="1 0 0 1"/>',
        f'<geom name="grip_coupling" type="cylinder" pos="0 0 0.01" size="0.037 0.01" {_ROBOT} rgba="0.2 0.2 0.2 1" mass="0.1"/>',
        f'<geom name="grip_palm" type="box" pos="0 0 {_f((0.02 + palm_z) / 2)}" '
        f'size="0.045 {_f(PALM_HALF_THICKNESS_M)} {_f((palm_z - 0.02) / 2)}" {_ROBOT} rgba="0.15 0.15 0.15 1" mass="0.7"/>',
    ]
    for side, sign in (("l", 1.0), ("r", -1.0)):
        out.append(f'<body name="finger_{side}">')
        out.append(f'<joint name="finger_{side}" type="slide" axis="{_f(-sign)} 0 0" range="0 {_f(half - 0.0005)}" '
                   f'damping="2" armature="{_f(FINGER_ARMATURE)}"/>')
        out.append(f'<geom name="grip_link_{side}" type="box" pos="{_f(sign * link_x)} 0 {_f((link_z0 + link_z1) / 2)}" '
                   f'size="{_f(link_t)} {_f(pw)} {_f((link_z1 - link_z0) / 2)}" {_ROBOT} rgba="0.25 0.25 0.25 1" '
                   f'mass="{_f(FINGER_MASS_KG * 0.8)}"/>')
        out.append(f'<geom name="pad_{side}" type="box" pos="{_f(sign * (half + pt))} 0 {_f(tcp)}" '
                   f'size="{_f(pt)} {_f(pw)} {_f(pl)}" {_ROBOT} condim="4" friction="{_f(pad_friction)} 0.02 0.0001" '
                   f'solref="{GRASP_SOLREF}" solimp="{GRASP_SOLIMP}" '
                   f'rgba="0.1 0.1 0.1 1" mass="{_f(FINGER_MASS_KG * 0.2)}"/>')
        out.append("</body>")
    return "\n".join(out)


def _hand_xml(wrist: Mat4, object_half_width_m: float) -> str:
    """The person's hand on a mocap body at the wrist: palm box, finger capsules, forearm.

    The object stands on the palm; two fingers each side curl up round the back half of its foot
    (up to ~2 cm above its base), so a side grasp from the robot meets the hand only low down.
    """
    pos, quat = wrist[:3, 3], _quat_from_R(wrist[:3, :3])
    skin = 'rgba="0.87 0.68 0.55 1"'
    px, py, pz = PALM_HALF_M
    r = 0.0085
    out = [f'<body name="hand" mocap="true" pos="{_vec(pos)}" quat="{_vec(quat)}">',
           f'<geom name="hand_palm" type="box" pos="{_vec(PALM_CENTRE_W)}" size="{_f(px)} {_f(py)} {_f(pz)}" {_HAND} {skin}/>']
    y = object_half_width_m + r + 0.001
    for k, (x0, x1) in enumerate(((0.012, 0.03), (0.032, 0.048))):
        for side in (-1.0, 1.0):
            out.append(f'<geom name="hand_finger{k}{"lr"[side > 0]}" type="capsule" '
                       f'fromto="{_f(x0)} {_f(side * y)} {_f(pz)} {_f(x1)} {_f(side * y)} {_f(pz + 0.018)}" '
                       f'size="{_f(r)}" {_HAND} {skin}/>')
    out.append(f'<geom name="forearm" type="capsule" fromto="-0.01 0 -0.005 -0.26 0 -0.09" size="0.03" {_HAND} '
               f'rgba="0.3 0.35 0.55 1"/>')
    out.append("</body>")
    return "\n".join(out)


def _object_xml(spec: ObjectSpec, T_base_obj: Mat4, fill_kg: float, fill_ratio: float = 0.9) -> str:
    pos, quat = T_base_obj[:3, 3], _quat_from_R(T_base_obj[:3, :3])
    out = [f'<body name="object" pos="{_vec(pos)}" quat="{_vec(quat)}">', '<freejoint name="object"/>']
    rgba = _vec(spec.rgba)
    for k, part in enumerate(spec.parts):
        out.append(f'<geom name="obj_{k}" type="{part.type}" size="{_vec(part.size)}" pos="{_vec(part.pos)}" '
                   f'mass="{_f(part.mass_kg)}" {_OBJECT} condim="4" friction="0.8 0.02 0.0001" solref="{GRASP_SOLREF}" '
                   f'solimp="{GRASP_SOLIMP}" rgba="{rgba}"/>')
    if fill_kg > 0:
        h = spec.inner_height_m * fill_ratio
        z = spec.inner_bottom_m + h / 2
        out.append(f'<geom name="content" type="cylinder" size="{_f(spec.inner_radius_m * 0.98)} {_f(h / 2 * 0.98)}" '
                   f'pos="0 0 {_f(z)}" mass="{_f(fill_kg)}" {_VISUAL} group="3" rgba="0.95 0.93 0.85 1"/>')
    out.append("</body>")
    return "\n".join(out)


def build_mjcf(*, spec: ObjectSpec, fill_kg: float, calibrations: Sequence[CameraCalibration],
               delivery_xy_m: Sequence[float], robot_model: str = "ur5", tcp_offset_m: float = 0.174,
               stroke_m: float = 0.085, grip_force_n: float = 40.0, pad_friction: float = 1.2,
               dt_s: float = 0.002, wrist0: Mat4 | None = None, T_wrist_obj: Mat4 | None = None,
               fill_ratio: float = 0.9) -> str:
    """The cell's MJCF as a string (one object; the hand at ``wrist0`` holding it at ``T_wrist_obj``)."""
    dh = UR_DH[robot_model]
    two_pi = 2 * math.pi
    ranges = [(-two_pi, two_pi)] * 6
    ranges[2] = (-math.pi, math.pi)  # the elbow
    arm, actuators = _arm_xml(dh, tcp_offset_m, stroke_m, grip_force_n, pad_friction, ranges)
    wrist0 = np.eye(4) if wrist0 is None else wrist0
    T_wrist_obj = np.eye(4) if T_wrist_obj is None else T_wrist_obj
    w = max([c.width for c in calibrations] + [640])
    h = max([c.height for c in calibrations] + [480])
    cams = []
    tripods = []
    for c in calibrations:
        pos, quat, fovy = mujoco_camera_pose(c)
        cams.append(f'<camera name="{c.name}" pos="{_vec(pos)}" quat="{_vec(quat)}" fovy="{_f(fovy)}"/>')
        # A tripod under the camera: a pole to the floor and the camera body behind the lens.
        back = pos - 0.03 * np.asarray(c.T_base_cam)[:3, 2]
        tripods.append(f'<geom name="tripod_{c.name}" type="cylinder" fromto="{_vec(back)} {_f(back[0])} {_f(back[1])} '
                       f'{_f(FLOOR_Z_M)}" size="0.012" {_VISUAL} rgba="0.1 0.1 0.1 1"/>')
        tripods.append(f'<geom name="cambody_{c.name}" type="box" pos="{_vec(back)}" quat="{_vec(quat)}" '
                       f'size="0.045 0.012 0.012" {_VISUAL} rgba="0.2 0.2 0.25 1"/>')
    tx = (TABLE_X_M[0] + TABLE_X_M[1]) / 2
    hx = (TABLE_X_M[1] - TABLE_X_M[0]) / 2
    hy = (TABLE_Y_M[1] - TABLE_Y_M[0]) / 2
    dx, dy = float(delivery_xy_m[0]), float(delivery_xy_m[1])
    return f"""<mujoco model="handover_cell">
<compiler angle="radian" autolimits="true"/>
<option timestep="{_f(dt_s)}" integrator="implicitfast" cone="elliptic" impratio="10"/>
<visual>
  <global offwidth="{w}" offheight="{h}"/>
  <quality shadowsize="0" offsamples="0"/>
  <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
  <map znear="0.02" zfar="30"/>
</visual>
<worldbody>
<light name="top" directional="true" pos="0.3 0 3" dir="-0.2 0 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>
<geom name="floor" type="plane" pos="0 0 {_f(FLOOR_Z_M)}" size="4 4 0.1" {_STATIC} rgba="0.45 0.45 0.42 1"/>
<geom name="table" type="box" pos="{_f(tx)} 0 {_f(-TABLE_THICKNESS_M / 2)}" size="{_f(hx)} {_f(hy)} {_f(TABLE_THICKNESS_M / 2)}" {_STATIC} friction="0.8 0.02 0.0001" rgba="0.62 0.5 0.38 1"/>
<geom name="target" type="cylinder" pos="{_f(dx)} {_f(dy)} 0.0004" size="{_f(TARGET_RADIUS_M)} 0.0004" {_VISUAL} rgba="0.1 0.7 0.2 1"/>
<geom name="target_dot" type="cylinder" pos="{_f(dx)} {_f(dy)} 0.0006" size="0.006 0.0006" {_VISUAL} rgba="0.95 0.95 0.95 1"/>
<geom name="ur_base" type="cylinder" pos="0 0 0.01" size="0.075 0.01" {_VISUAL} rgba="0.3 0.3 0.3 1"/>
{chr(10).join(tripods)}
{chr(10).join(cams)}
{arm}
{_hand_xml(wrist0, spec.size_m[1] / 2)}
{_object_xml(spec, wrist0 @ T_wrist_obj, fill_kg, fill_ratio)}
</worldbody>
<contact><exclude body1="hand" body2="object"/></contact>
<equality><weld name="hold" body1="hand" body2="object" solref="{GRASP_SOLREF}" solimp="{GRASP_SOLIMP}"/>
<weld name="grip" body1="flange" body2="object" active="false" solref="{GRASP_SOLREF}" solimp="{GRASP_SOLIMP}"/></equality>
<actuator>
{actuators}
</actuator>
</mujoco>
"""


@dataclass
class GripState:
    """What the fingers feel: pad contact and normal force on the object (N), per side."""

    touch_l: bool
    touch_r: bool
    force_l_n: float
    force_r_n: float
    width_m: float

    @property
    def min_force_n(self) -> float:
        return min(self.force_l_n, self.force_r_n)


@dataclass
class Truth:
    """Ground truth at one instant (copied under the lock)."""

    t_s: float  # the process clock
    t_sim_s: float
    T_base_wrist: Mat4
    T_base_object: Mat4
    object_centre_base: NDArray[np.float64]
    hand_visible: bool  # False for the person who never comes (hidden)


class World:
    """The cell's model and data, the world thread, the person and the trial's measurements."""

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
        self._fing_qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"finger_{s}")] for s in "lr"])
        self._fing_dadr = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"finger_{s}")] for s in "lr"])
        self._act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"finger_{s}") for s in "lr"])
        self._obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self._obj_qadr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")]
        self._obj_dadr = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")]
        self._hand_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self._hand_mocap = m.body_mocapid[self._hand_body]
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
            d.qpos[self._obj_qadr + 3:self._obj_qadr + 7] = _quat_from_R(T_o[:3, :3])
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
        self.data.mocap_quat[self._hand_mocap] = _quat_from_R(T[:3, :3])

    def _write_arm(self, q: NDArray[np.float64], qd: NDArray[np.float64]) -> None:
        self.data.qpos[self._arm_qadr] = q
        self.data.qvel[self._arm_dadr] = qd

    def _step_locked(self) -> None:
        m, d = self.model, self.data
        t = float(d.time) - self._trial_t0
        # The arm: toward the commanded joints at the joint speed limit (whole step scaled).
        dq = self._q_target - self._q
        big = float(np.max(np.abs(dq)))
        if big > self._max_step:
            dq *= self._max_step / big
        self._write_arm(self._q, dq / self.dt)
        self._q = self._q + dq
        # The fingers: the servo setpoint ramps at the stroke speed toward open or closed.
        goal = self._finger_goal
        step = self._finger_speed * self.dt
        for a in self._act:
            c = d.ctrl[a]
            d.ctrl[a] = min(c + step, goal) if goal > c else max(c - step, goal)
        # The person.
        self._set_mocap(self.person.wrist_pose(t))
        mujoco.mj_step(m, d)
        # Remove the integrator's drift of the kinematic arm.
        d.qpos[self._arm_qadr] = self._q
        self._steps += 1
        if self._steps % CONTACT_EVERY == 0:
            self._check_contacts(t)
        if not self._released and self._steps % CLEARANCE_EVERY == 0:
            self._check_clearance()

    def _contact_pairs(self) -> NDArray[np.int64]:
        n = self.data.ncon
        if n == 0:
            return np.zeros((0, 2), np.int64)
        return np.asarray(self.data.contact.geom[:n], dtype=np.int64)

    def _grip_locked(self) -> GripState:
        pairs = self._contact_pairs()
        forces = [0.0, 0.0]
        touch = [False, False]
        if pairs.shape[0]:
            for side, pad in enumerate(self._pad):
                hit = np.nonzero(((pairs[:, 0] == pad) & self._is_obj[pairs[:, 1]])
                                 | ((pairs[:, 1] == pad) & self._is_obj[pairs[:, 0]]))[0]
                for i in hit:
                    touch[side] = True
                    mujoco.mj_contactForce(self.model, self.data, int(i), self._f6)
                    forces[side] += abs(float(self._f6[0]))
        if self._gripped:
            # Held by static friction (the grip lock): the stalled fingers squeeze with the set force;
            # the pad contacts' own forces jitter while the weld shares the object with them.
            f = self.cfg.grip_force_n
            return GripState(True, True, max(forces[0], f), max(forces[1], f), self._width_locked())
        return GripState(touch[0], touch[1], forces[0], forces[1], self._width_locked())

    def _weld_force_locked(self) -> float:
        """Force (N) the person's hold (the weld) exerts on the object now: its translational rows."""
        d = self.data
        rows = np.flatnonzero((d.efc_type[:d.nefc] == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY))
                              & (d.efc_id[:d.nefc] == self._weld))
        if rows.size < 3:
            return 0.0
        return float(np.linalg.norm(d.efc_force[rows[:3]]))

    def _width_locked(self) -> float:
        q = self.data.qpos[self._fing_qadr]
        return float(max(0.0, self.stroke_m - q[0] - q[1]))

    def _set_grip_lock(self, on: bool) -> None:
        """Static friction of the pads as a weld of the object to the flange at its current pose."""
        m, d = self.model, self.data
        if on:
            R1 = d.xmat[self._flange_body].reshape(3, 3)
            p1 = d.xpos[self._flange_body]
            R2 = d.xmat[self._obj_body].reshape(3, 3)
            p2 = d.xpos[self._obj_body]
            # eq_data of a weld: anchor (3), body2's pose in body1's frame (pos 3, quat 4), torquescale.
            m.eq_data[self._grip_weld, 0:3] = 0.0
            m.eq_data[self._grip_weld, 3:6] = R1.T @ (p2 - p1)
            m.eq_data[self._grip_weld, 6:10] = _quat_from_R(R1.T @ R2)
            m.eq_data[self._grip_weld, 10] = 1.0
        if on != self._gripped:
            log.debug("grip lock %s at t=%.3f", "on" if on else "off", float(d.time))
        d.eq_active[self._grip_weld] = 1 if on else 0
        self._gripped = on

    def _update_grip_lock(self, grip: GripState) -> None:
        """Pads pressing with (nearly) the full grip force hold the object by static friction.

        MuJoCo gives a box pad on a curved object one contact point, about which the object creeps
        and turns under its own weight (~1 cm/s with a filled cup at 40 N, measured), which a real
        pad's contact patch does not do. So while both pads press with at least CLAMP_FRACTION of the
        grip force the object is welded to the gripper, and the weld lets go as Coulomb friction would:
        when the load the grasp must carry (the object's weight and inertia and what the table or
        anything else pushes on it) exceeds mu * (the pads' normal force), or its torque about the
        pads exceeds that times the pad's half width, or the gripper opens. The weld's own constraint
        force is not that load: it shares the object with the pad contacts, and the solver splits
        the two arbitrarily.
        """
        d = self.data
        closing = self._finger_goal > 0.0
        v = d.qvel[self._obj_dadr:self._obj_dadr + 3].copy()
        t = float(d.time)
        prev = self._grip_prev
        self._grip_prev = (t, v)
        if not self._gripped:
            if closing and grip.touch_l and grip.touch_r and grip.min_force_n >= CLAMP_FRACTION * self.cfg.grip_force_n:
                self._set_grip_lock(True)
            return
        # The stalled 2F-85 squeezes with its set force; the contact forces of the welded object
        # jitter (the weld and the pads share it), so the nominal force is the normal force here.
        normal_n = 2.0 * self.cfg.grip_force_n
        a = (v - prev[1]) / (t - prev[0]) if prev is not None and t > prev[0] else np.zeros(3)
        mass = float(self.model.body_subtreemass[self._obj_body])
        load = mass * (a - self.model.opt.gravity) + self._external_force_locked()
        lever = d.xipos[self._obj_body] - d.site_xpos[self._tcp_site]
        f_n = float(np.linalg.norm(load))
        tau_nm = float(np.linalg.norm(np.cross(lever, mass * (a - self.model.opt.gravity))))
        mu = self.cfg.finger_friction
        if not closing or f_n > mu * normal_n or tau_nm > mu * normal_n * PAD_HALF_M[1]:
            log.debug("grip lock lets go: load %.1f N, %.3f N m on %.1f N of pad force (%s)", f_n, tau_nm, normal_n,
                      "closing" if closing else "opening")
            self._set_grip_lock(False)

    def _contact_force_locked(self, on: NDArray[np.bool_],
                              ignore: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """Sum (N, world frame) of the contact forces on the geoms in ``on`` from the geoms not in
        it (and, with ``ignore``, not in that either). Call with ``lock`` held."""
        m, d = self.model, self.data
        total = np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if on[g1] == on[g2] or (ignore is not None and ignore[g2 if on[g1] else g1]):
                continue
            mujoco.mj_contactForce(m, d, i, self._f6)
            f_world = c.frame.reshape(3, 3).T @ self._f6[:3]  # the force geom1 exerts on geom2
            total += f_world if on[g2] else -f_world
        return total

    def _external_force_locked(self) -> NDArray[np.float64]:
        """Sum (N, world frame) of the contact forces on the object from anything but the robot."""
        return self._contact_force_locked(self._is_obj, ignore=self._is_robot)

    def tcp_contact_force_n(self) -> NDArray[np.float64]:
        """The force (N, base frame) the surroundings exert on the gripper and the object it holds.

        What a tared wrist force sensor (or the UR's TCP force estimate) reads: contacts on robot
        geoms from anything that is not the robot, plus, while the pads hold the object, the
        contacts on the object from anything but the robot (the table under a set-down cup).
        """
        with self.lock:
            held = self._gripped
            if not held:
                grip = self._grip_locked()
                held = grip.touch_l and grip.touch_r
            return self._contact_force_locked(self._is_robot_or_obj if held else self._is_robot)

    def _check_contacts(self, t: float) -> None:
        d = self.data
        self._update_grip_lock(self._grip_locked())
        pairs = self._contact_pairs()
        # Robot-hand contact events: a geom pair that starts touching.
        now: set[tuple[int, int]] = set()
        if pairs.shape[0]:
            rh = (self._is_robot[pairs[:, 0]] & self._is_hand[pairs[:, 1]]) | (self._is_hand[pairs[:, 0]] & self._is_robot[pairs[:, 1]])
            for g1, g2 in pairs[rh]:
                now.add((min(int(g1), int(g2)), max(int(g1), int(g2))))
        new = now - self._hand_pairs
        if new:
            self.hand_contact_events += len(new)
            log.info("robot-hand contact: %s", ", ".join(f"{self.geom_names[a]}/{self.geom_names[b]}" for a, b in sorted(new)))
        self._hand_pairs = now
        if now:
            self.min_clearance_m = 0.0
        # The person: stops swaying when touched; lets go when held for long enough.
        person = self.person
        if not self._released:
            grip = self._grip_locked()
            if (grip.touch_l or grip.touch_r) and person.t_touched is None:
                person.t_touched = t
            held = grip.touch_l and grip.touch_r and grip.min_force_n >= self.cfg.release_force_n
            if held:
                if self._held_since is None:
                    self._held_since = t
                # A person yields at once to a pull: holding on against the arm's retract would
                # tear the object out of the fingers (the weld is far stronger than a hand).
                # Only once the fingers clamp at (nearly) full force: the pads' first push while
                # they close is not a pull, and letting go then leaves the object loose in them.
                clamped = grip.min_force_n >= CLAMP_FRACTION * self.cfg.grip_force_n
                pulled = clamped and self._weld_force_locked() >= self.cfg.release_pull_n
                if pulled or t - self._held_since >= self.cfg.release_delay_s:
                    d.eq_active[self._weld] = 0
                    person.release(t)
                    self._released = True
                    log.info("the person let go (grip %.1f / %.1f N%s)", grip.force_l_n, grip.force_r_n,
                             ", pulled" if pulled else "")
            else:
                self._held_since = None
            if (person.plan.style == "withdraw" and person.t_withdraw is None and person.arrived(t)
                    and np.linalg.norm(d.site_xpos[self._tcp_site] - self._object_centre_locked()) < self.cfg.withdraw_trigger_m):
                person.t_withdraw = t
                log.info("the person pulls the object back")
        else:
            zz = float(d.xmat[self._obj_body][8])
            self.max_tilt_deg = max(self.max_tilt_deg, math.degrees(math.acos(max(-1.0, min(1.0, zz)))))

    def _check_clearance(self) -> None:
        m, d = self.model, self.data
        r, h = self.robot_geoms, self.hand_geoms
        cr, ch = d.geom_xpos[r], d.geom_xpos[h]
        lb = (np.linalg.norm(cr[:, None, :] - ch[None, :, :], axis=2) - m.geom_rbound[r][:, None] - m.geom_rbound[h][None, :])
        order = np.argsort(lb, axis=None)
        best = self.min_clearance_m
        flat = lb.ravel()
        for k in order[:12]:
            if flat[k] >= best:
                break
            i, j = divmod(int(k), h.size)
            dist = max(0.0, float(mujoco.mj_geomDistance(m, d, int(r[i]), int(h[j]), CLEARANCE_MAX_M, self._fromto)))
            if dist < best:
                best = dist
                self.min_clearance_where = (float(d.time), self.geom_names[int(r[i])], self.geom_names[int(h[j])])
        if best < self.min_clearance_m and best < CLEARANCE_NOTE_M:
            t_sim, robot_geom, hand_geom = self.min_clearance_where
            log.info("robot-hand clearance %.1f mm (%s to %s, sim time %.2f s)", best * 1000.0, robot_geom, hand_geom, t_sim)
        self.min_clearance_m = best

    def _object_centre_locked(self) -> NDArray[np.float64]:
        d = self.data
        R = d.xmat[self._obj_body].reshape(3, 3)
        return d.xpos[self._obj_body] + R @ np.array(self.spec.centre_m)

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
