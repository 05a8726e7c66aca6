"""The MuJoCo handover cell's model: the MJCF, generated from the DH parameters, object and cameras.

The model: a table (top at z = 0, the base frame: the UR base at the origin, x towards the
person, z up) with the delivery target marked, a UR5 built from its DH parameters (capsule links;
its TCP agrees with ``control.kinematics.fk``), a Robotiq 2F-85-like parallel gripper (85 mm
stroke, force-limited fingers with friction pads), the cameras of ``sim.cell.default_calibration``
on tripods, a mocap-driven human hand and the object it holds (an equality weld, switched off when
the person lets go). The fingers are position servos with a force limit (the grip force); the
world (``sim.world``) moves the arm kinematically and ramps the finger setpoints.

Sets ``MUJOCO_GL`` before ``mujoco`` is imported, as ``sim.world`` does (see there).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
from collections.abc import Sequence  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from control.kinematics import UR_DH, DHParams  # noqa: E402
from core.types import CameraCalibration, Mat4  # noqa: E402
from sim.objects import ObjectSpec  # noqa: E402
from sim.person import PALM_CENTRE_W, PALM_HALF_M  # noqa: E402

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


def _f(v: float) -> str:
    return f"{v:.6g}"


def _vec(v: Sequence[float]) -> str:
    return " ".join(_f(float(x)) for x in v)


def quat_from_R(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """The unit quaternion (w, x, y, z: MuJoCo's order) of the rotation matrix ``R``."""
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
    return T[:3, 3].copy(), quat_from_R(R), fovy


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
    pos, quat = wrist[:3, 3], quat_from_R(wrist[:3, :3])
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
    pos, quat = T_base_obj[:3, 3], quat_from_R(T_base_obj[:3, :3])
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

