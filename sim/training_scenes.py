"""Hand-object scenes of the MuJoCo cell for StereoHO training and the reconstruction benchmark.

The cell's own geometry (``sim.objects`` for the 8 objects, ``sim.person`` for the hand: palm box
and finger capsules, the forearm) is put in a small MJCF of its own (no arm, no physics) and
rendered by MuJoCo's renderer: RGB, per-geom segmentation (hand = palm and fingers, as the cell's
masks) and z-depth. Every scene varies the object (or none: an empty hand), its scale and pose on
the palm, the grip (finger height, spacing, lean), the wrist pose (around the 3 handover
locations, random wrist rotations), the lighting, the colours and, for training, the camera
placement around the cell's tripods. The ground truth is exact: each part is a union of
primitives, so its T-SDF and surface points come from ``perception.stereoho.synthetic``'s exact
SDFs of the very primitives that were rendered.

Scene ``i`` is a pure function of ``(seed, i)`` (``draw_plan``). ``CellRenderer`` holds one GL
context (EGL by default, see ``sim.world``); use it from the thread that made it.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import logging  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from core.types import CameraCalibration, CameraFrame, Mat4, Observation, StereoFrame, ViewObservation  # noqa: E402
from perception.stereoho.synthetic import Part, Primitive, capsule_between  # noqa: E402
from sim.cell import CAMERA_EYES_M, D435_FX_PX_AT_640, HANDOVER_ZONE_M, default_calibration, look_at  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.objects import OBJECTS  # noqa: E402
from sim.person import OBJECT_BASE_W, PALM_CENTRE_W, PALM_HALF_M, hand_rotation  # noqa: E402
from sim.mjcf import mujoco_camera_pose  # noqa: E402

logger = logging.getLogger(__name__)

OBJECT_NAMES = tuple(OBJECTS)
FINGERS = 4
FOREARM_FROM_TO_W = (np.array([-0.01, 0.0, -0.005]), np.array([-0.26, 0.0, -0.09]))
FOREARM_RADIUS_M = 0.03
PARKED_M = np.array([0.0, 0.0, -5.0])  # where the objects not in the scene wait (out of every view)
MIN_MASK_PX = 30  # every view must see this much of the hand and of the object


@dataclass(frozen=True)
class ScenePlan:
    """Everything one scene varies (wrist frame for the shapes, base frame for the cameras)."""

    object_name: str | None  # None: an empty hand
    scale_xy: float
    scale_z: float
    T_wrist_obj: Mat4  # the object's base frame on the palm
    fingers: tuple[tuple[NDArray[np.float64], NDArray[np.float64], float], ...]  # (from, to, radius)
    T_base_wrist: Mat4
    calibs: tuple[CameraCalibration, ...]
    object_rgba: tuple[float, float, float, float]
    skin_rgba: tuple[float, float, float, float]
    sleeve_rgba: tuple[float, float, float, float]
    light_dir: NDArray[np.float64]
    light_diffuse: float
    head_ambient: float
    head_diffuse: float
    location: int

    def object_primitives(self) -> tuple[Primitive, ...]:
        if self.object_name is None:
            return ()
        out = []
        for p in OBJECTS[self.object_name].parts:
            size, pos = _scaled(p.type, p.size, p.pos, self.scale_xy, self.scale_z)
            T = np.eye(4)
            T[:3, 3] = pos
            out.append(Primitive(p.type, size, self.T_wrist_obj @ T))
        return tuple(out)

    def hand_primitives(self) -> tuple[Primitive, ...]:
        """Palm and fingers: what the cell's hand mask covers (the forearm is not the hand)."""
        palm = np.eye(4)
        palm[:3, 3] = PALM_CENTRE_W
        return (Primitive("box", tuple(PALM_HALF_M), palm),) + tuple(capsule_between(a, b, r) for a, b, r in self.fingers)

    def object_part(self) -> Part | None:
        prims = self.object_primitives()
        return Part(prims, self.object_rgba[:3]) if prims else None

    def hand_part(self) -> Part:
        return Part(self.hand_primitives(), self.skin_rgba[:3])


def _scaled(kind: str, size: tuple[float, ...], pos: tuple[float, float, float], sxy: float, sz: float
            ) -> tuple[tuple[float, ...], NDArray[np.float64]]:
    if kind == "box":
        s: tuple[float, ...] = (size[0] * sxy, size[1] * sxy, size[2] * sz)
    else:  # cylinder / capsule: (radius, half length along z)
        s = (size[0] * sxy, size[1] * sz)
    return s, np.array([pos[0] * sxy, pos[1] * sxy, pos[2] * sz])


def _half_width_y(prim: Primitive) -> float:
    """The half extent along the wrist y axis of the object's base primitive (where the fingers are)."""
    R = prim.T[:3, :3]
    if prim.kind == "box":
        return float(np.abs(R[1]) @ np.asarray(prim.size))
    return float(prim.size[0])  # cylinder / capsule standing on the palm (tilted a few degrees at most)


def _fingers(rng: np.random.Generator, half_width_m: float, *, train: bool) -> tuple:
    """Two fingers each side of the object's foot, as the cell's hand; the grip varies their height,
    spacing, radius and inward lean (at most to the object's side)."""
    grip = str(rng.choice(("cell", "low", "wrap"))) if train else str(rng.choice(("cell", "wrap")))
    height = {"cell": 0.018, "low": 0.01, "wrap": 0.04}[grip] * rng.uniform(0.8, 1.25)
    out = []
    pz = PALM_HALF_M[2]
    for k, (x0, x1) in enumerate(((0.012, 0.03), (0.032, 0.048))):
        r = float(rng.uniform(0.0075, 0.0095))
        jx = rng.uniform(-0.005, 0.005)
        for side in (-1.0, 1.0):
            y = side * (half_width_m + r + rng.uniform(0.0005, 0.003))
            lean = side * rng.uniform(0.0, 0.3) * r if grip == "wrap" else 0.0
            a = np.array([x0 + jx, y, pz])
            b = np.array([x1 + jx + rng.uniform(-0.004, 0.004), y - lean, pz + height])
            out.append((a, b, r))
    return tuple(out)


def _camera(rng: np.random.Generator, name: str, width: int, height: int, *, jitter: bool) -> CameraCalibration:
    if not jitter:
        return default_calibration(name, width, height)
    eye = CAMERA_EYES_M[name] + rng.uniform(-0.12, 0.12, 3)
    aim = HANDOVER_ZONE_M + rng.uniform(-0.08, 0.08, 3)
    f = D435_FX_PX_AT_640 * width / 640.0 * rng.uniform(0.9, 1.1)
    K = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
    return CameraCalibration(name=name, K=K, dist=np.zeros(5), width=width, height=height, T_base_cam=look_at(eye, aim))


def _colour(rng: np.random.Generator, base: tuple[float, ...], p_random: float) -> tuple[float, float, float, float]:
    if rng.random() < p_random:
        rgb = rng.uniform(0.05, 0.95, 3)
    else:
        rgb = np.clip(np.asarray(base[:3]) + rng.normal(0.0, 0.05, 3), 0.0, 1.0)
    alpha = float(base[3]) if len(base) > 3 else 1.0
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]), alpha)


def draw_plan(rng: np.random.Generator, *, width: int = 640, height: int = 480, train: bool = True,
              object_name: str | None = "", empty_fraction: float = 0.08, views: tuple[str, ...] = ("left", "right"),
              sim_cfg: SimConfig | None = None, location: int | None = None) -> ScenePlan:
    """One random scene. ``train``: jittered cameras, scaled objects, more colour and grip variety;
    otherwise the cell's calibrated cameras and the objects at their true sizes (the benchmark).
    ``object_name``: "" draws one (or, with ``empty_fraction``, none), None forces an empty hand."""
    if object_name == "":
        object_name = None if rng.random() < empty_fraction else str(rng.choice(OBJECT_NAMES))
    sxy, sz = (float(rng.uniform(0.85, 1.15)), float(rng.uniform(0.85, 1.15))) if train and object_name else (1.0, 1.0)
    T_wrist_obj = np.eye(4)
    yaw = rng.uniform(-np.pi, np.pi)
    tilt = rng.normal(0.0, 0.06, 2) if train else np.zeros(2)
    T_wrist_obj[:3, :3] = Rotation.from_euler("zyx", [yaw, tilt[0], tilt[1]]).as_matrix()
    T_wrist_obj[:3, 3] = OBJECT_BASE_W + np.array([rng.uniform(-0.008, 0.008), rng.uniform(-0.004, 0.004), 0.0])
    plan_args = dict(object_name=object_name, scale_xy=sxy, scale_z=sz, T_wrist_obj=T_wrist_obj)
    if object_name is None:
        half_w, centre_w = float(rng.uniform(0.015, 0.04)), OBJECT_BASE_W + np.array([0.0, 0.0, 0.05])
    else:
        probe = ScenePlan(fingers=(), T_base_wrist=np.eye(4), calibs=(), object_rgba=(0, 0, 0, 1), skin_rgba=(0, 0, 0, 1),
                          sleeve_rgba=(0, 0, 0, 1), light_dir=np.zeros(3), light_diffuse=0.0, head_ambient=0.0,
                          head_diffuse=0.0, location=0, **plan_args)
        prims = probe.object_primitives()
        half_w = _half_width_y(prims[0])
        centre_w = T_wrist_obj[:3, 3] + np.array([0.0, 0.0, OBJECTS[object_name].height_m * sz / 2])
    fingers = _fingers(rng, half_w, train=train)
    sc = sim_cfg or SimConfig()
    loc = int(rng.integers(len(sc.locations_m))) if location is None else int(location)
    at = np.asarray(sc.locations_m[loc], dtype=np.float64) + rng.uniform(-1.0, 1.0, 3) * (0.05 if train else sc.jitter_m)
    spread = np.array([0.6, 0.35, 0.35]) if train else np.array([0.45, 0.25, 0.25])
    R = hand_rotation(at) @ Rotation.from_euler("zyx", rng.uniform(-1.0, 1.0, 3) * spread).as_matrix()
    T_base_wrist = np.eye(4)
    T_base_wrist[:3, :3] = R
    T_base_wrist[:3, 3] = at - R @ centre_w
    calibs = tuple(_camera(rng, v, width, height, jitter=train) for v in views)
    spec_rgba = OBJECTS[object_name].rgba if object_name else (0.5, 0.5, 0.5, 1.0)
    light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), -1.0])
    return ScenePlan(fingers=fingers, T_base_wrist=T_base_wrist, calibs=calibs,
                     object_rgba=_colour(rng, spec_rgba, 0.5 if train else 0.0),
                     skin_rgba=_colour(rng, (0.87, 0.68, 0.55, 1.0), 0.15 if train else 0.0),
                     sleeve_rgba=_colour(rng, (0.3, 0.35, 0.55, 1.0), 0.8 if train else 0.0),
                     light_dir=light / np.linalg.norm(light), light_diffuse=float(rng.uniform(0.15, 0.55)),
                     head_ambient=float(rng.uniform(0.3, 0.6)), head_diffuse=float(rng.uniform(0.3, 0.6)),
                     location=loc, **plan_args)


def _f(v: float) -> str:
    return f"{v:.6g}"


def _scene_xml(width: int, height: int) -> str:
    """Hand (palm, fingers, forearm) and every object on mocap bodies, one light, one camera."""
    px, py, pz = PALM_HALF_M
    hand = [f'<geom name="hand_palm" type="box" pos="{" ".join(map(_f, PALM_CENTRE_W))}" size="{_f(px)} {_f(py)} {_f(pz)}"/>']
    hand += [f'<geom name="hand_finger{k}" type="capsule" size="0.008 0.01"/>' for k in range(FINGERS)]
    a, b = FOREARM_FROM_TO_W
    hand.append(f'<geom name="forearm" type="capsule" fromto="{" ".join(map(_f, a))} {" ".join(map(_f, b))}" '
                f'size="{_f(FOREARM_RADIUS_M)}"/>')
    objects = []
    for name, spec in OBJECTS.items():
        geoms = [f'<geom name="obj_{name}_{k}" type="{p.type}" size="{" ".join(map(_f, p.size))}" '
                 f'pos="{" ".join(map(_f, p.pos))}"/>' for k, p in enumerate(spec.parts)]
        objects.append(f'<body name="obj_{name}" mocap="true" pos="{" ".join(map(_f, PARKED_M))}">{"".join(geoms)}</body>')
    return f"""<mujoco model="training_scene">
<visual><global offwidth="{width}" offheight="{height}"/><quality shadowsize="0" offsamples="0"/>
<headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/><map znear="0.01" zfar="10"/></visual>
<statistic extent="2" center="0.3 0 0.3"/>
<default><geom contype="0" conaffinity="0"/></default>
<worldbody>
<light name="top" directional="true" pos="0.3 0 3" dir="-0.2 0 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>
<camera name="cam" pos="0 0 1" quat="1 0 0 0" fovy="45"/>
<body name="hand" mocap="true">{"".join(hand)}</body>
{chr(10).join(objects)}
</worldbody>
</mujoco>"""


def _quat(R: NDArray[np.float64]) -> NDArray[np.float64]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


@dataclass(frozen=True)
class CellScene:
    """A rendered scene: the plan, its exact parts and what every view saw."""

    plan: ScenePlan
    hand: Part
    object: Part | None
    images: tuple[NDArray[np.uint8], ...]
    hand_masks: tuple[NDArray[np.bool_], ...]
    object_masks: tuple[NDArray[np.bool_], ...]
    depths: tuple[NDArray[np.float32], ...]

    @property
    def calibs(self) -> tuple[CameraCalibration, ...]:
        return self.plan.calibs

    @property
    def T_base_wrist(self) -> Mat4:
        return self.plan.T_base_wrist

    def frame(self, index: int = 0, t_s: float = 0.0, *, views: tuple[int, ...] | None = None,
              depth: bool = True) -> StereoFrame:
        keep = range(len(self.calibs)) if views is None else views
        frames = tuple(CameraFrame(camera=self.calibs[v].name, index=index, t_s=t_s, image=self.images[v],
                                   depth_m=self.depths[v] if depth and self.depths else None) for v in keep)
        return StereoFrame(index=index, t_s=t_s, frames=frames, calibrations=tuple(self.calibs[v] for v in keep))

    def observation(self, index: int = 0, t_s: float = 0.0, *, views: tuple[int, ...] | None = None) -> Observation:
        """The ground-truth observation (masks, wrist pose), as the cell's observer gives it."""
        keep = range(len(self.calibs)) if views is None else views
        obs = tuple(ViewObservation(camera=self.calibs[v].name, hand_mask=self.hand_masks[v],
                                    object_mask=self.object_masks[v], T_base_wrist=self.T_base_wrist) for v in keep)
        return Observation(frame_index=index, t_s=t_s, views=obs, valid=True, T_base_wrist=self.T_base_wrist)


class CellRenderer:
    """One MuJoCo model of the hand and all 8 objects, re-posed and re-coloured per scene.

    ``render(plan)`` blocks for ~15-30 ms per 640x480 view on a CPU (RGB, segmentation, depth).
    Not thread-safe: the GL context belongs to the creating thread.
    """

    def __init__(self, width: int = 640, height: int = 480) -> None:
        self.width, self.height = width, height
        self.model = mujoco.MjModel.from_xml_string(_scene_xml(width, height))
        self.data = mujoco.MjData(self.model)
        m = self.model
        gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        self._fingers = [gid(f"hand_finger{k}") for k in range(FINGERS)]
        self._hand_geoms = [gid("hand_palm")] + self._fingers
        self._forearm = gid("forearm")
        self._hand_mocap = m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")]
        self._obj_mocap = {n: m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obj_{n}")] for n in OBJECTS}
        self._obj_geoms = {n: [gid(f"obj_{n}_{k}") for k in range(len(s.parts))] for n, s in OBJECTS.items()}
        self._label = np.zeros(m.ngeom + 1, np.uint8)  # index ngeom: nothing (-1 in the segmentation)
        self._label[self._hand_geoms] = 1
        for ids in self._obj_geoms.values():
            self._label[ids] = 2
        self._renderer = mujoco.Renderer(m, height, width)

    def close(self) -> None:
        self._renderer.close()

    def _pose(self, plan: ScenePlan) -> None:
        m, d = self.model, self.data
        for k, (a, b, r) in enumerate(plan.fingers):
            c = capsule_between(a, b, r)
            m.geom_pos[self._fingers[k]] = c.T[:3, 3]
            m.geom_quat[self._fingers[k]] = _quat(c.T[:3, :3])
            m.geom_size[self._fingers[k], :2] = c.size
        for g in self._hand_geoms:
            m.geom_rgba[g] = plan.skin_rgba
        m.geom_rgba[self._forearm] = plan.sleeve_rgba
        d.mocap_pos[self._hand_mocap] = plan.T_base_wrist[:3, 3]
        d.mocap_quat[self._hand_mocap] = _quat(plan.T_base_wrist[:3, :3])
        for name, mid in self._obj_mocap.items():
            d.mocap_pos[mid] = PARKED_M
            d.mocap_quat[mid] = (1.0, 0.0, 0.0, 0.0)
        if plan.object_name is not None:
            T = plan.T_base_wrist @ plan.T_wrist_obj
            mid = self._obj_mocap[plan.object_name]
            d.mocap_pos[mid] = T[:3, 3]
            d.mocap_quat[mid] = _quat(T[:3, :3])
            for g, p in zip(self._obj_geoms[plan.object_name], OBJECTS[plan.object_name].parts):
                size, pos = _scaled(p.type, p.size, p.pos, plan.scale_xy, plan.scale_z)
                m.geom_size[g, :len(size)] = size
                m.geom_pos[g] = pos
                m.geom_rgba[g] = plan.object_rgba
        m.light_dir[0] = plan.light_dir
        m.light_diffuse[0] = plan.light_diffuse
        m.vis.headlight.ambient[:] = plan.head_ambient
        m.vis.headlight.diffuse[:] = plan.head_diffuse
        mujoco.mj_forward(m, d)

    def _view(self, calib: CameraCalibration, depth_too: bool = True
              ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32] | None]:
        if (calib.width, calib.height) != (self.width, self.height):
            raise ValueError(f"camera {calib.name}: {calib.width}x{calib.height}, the renderer is {self.width}x{self.height}")
        pos, quat, fovy = mujoco_camera_pose(calib)
        self.model.cam_pos[0], self.model.cam_quat[0], self.model.cam_fovy[0] = pos, quat, fovy
        mujoco.mj_camlight(self.model, self.data)  # the fixed camera's world pose from cam_pos / cam_quat
        r = self._renderer
        r.update_scene(self.data, camera=0)
        rgb = r.render().copy()
        r.enable_segmentation_rendering()
        r.update_scene(self.data, camera=0)
        seg = r.render()
        r.disable_segmentation_rendering()
        ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
        labels = self._label[ids]
        if not depth_too:
            return rgb, labels, None
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=0)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        # A D435i reads nothing on transparent objects (as sim.backends' cameras) nor at the far plane.
        alpha = np.ones(self.model.ngeom + 1)
        alpha[:-1] = self.model.geom_rgba[:, 3]
        depth[(alpha[ids] < 1.0) | (ids < 0)] = 0.0
        return rgb, labels, depth

    def render(self, plan: ScenePlan, *, depth: bool = True) -> CellScene:
        """The scene of ``plan`` in every camera; ``depth=False`` skips the depth pass (depths are empty then)."""
        self._pose(plan)
        out = [self._view(c, depth) for c in plan.calibs]
        return CellScene(plan=plan, hand=plan.hand_part(), object=plan.object_part(),
                         images=tuple(o[0] for o in out), hand_masks=tuple(o[1] == 1 for o in out),
                         object_masks=tuple(o[1] == 2 for o in out),
                         depths=tuple(o[2] for o in out if o[2] is not None))


def make_scene(renderer: CellRenderer, rng: np.random.Generator, *, train: bool = True, object_name: str | None = "",
               empty_fraction: float = 0.08, tries: int = 30, depth: bool = True, location: int | None = None
               ) -> CellScene:
    """A random scene in which every view sees the hand (and the object, if any); raises RuntimeError after ``tries``."""
    for _ in range(tries):
        plan = draw_plan(rng, width=renderer.width, height=renderer.height, train=train, object_name=object_name,
                         empty_fraction=empty_fraction, location=location)
        scene = renderer.render(plan, depth=depth)
        if all(hm.sum() >= MIN_MASK_PX and (plan.object_name is None or om.sum() >= MIN_MASK_PX)
               for hm, om in zip(scene.hand_masks, scene.object_masks)):
            return scene
        logger.debug("scene rejected: hand %s, object %s px", [int(m.sum()) for m in scene.hand_masks],
                     [int(m.sum()) for m in scene.object_masks])
    raise RuntimeError(f"no scene in {tries} tries in which every view sees the hand and the object")
