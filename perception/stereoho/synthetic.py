"""``sim:N`` data: hand-object scenes from analytic primitives, rendered into calibrated virtual cameras.

Self-contained (no MuJoCo): the object is a cylinder, a box, a sphere or a capsule of random size
and orientation resting on the palm; the hand is a palm box with four two-segment fingers and a
thumb (capsules) curled around it. Every part is a union of primitives with an exact SDF, so the
ground truth is exact: T-SDFs on the model's grid (min over the part's primitives, truncated), and
surface points projected onto the zero level set. Two (or more) pinhole cameras look at the hand
from either side; images, hand / object masks (with mutual occlusion) come from sphere tracing the
scene SDF through every pixel of the region around the hand. Sample ``i`` is a pure function of
``(seed, i)``.

The wrist frame follows ``perception.hands.pose``: origin at the wrist, x towards the middle
knuckle, z out of the palm (where the object is), y = z x x (a right hand).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from core.types import CameraCalibration, CameraFrame, Mat4, Observation, StereoFrame, ViewObservation
from perception.stereoho.geometry import grid_points
from perception.stereoho.inference import prepare_view
from perception.stereoho.model import ModelConfig

logger = logging.getLogger(__name__)

_TRACE_STEPS = 64
_HIT_M = 3e-4


# -- primitives (wrist frame) ------------------------------------------------------------------

@dataclass(frozen=True)
class Primitive:
    """``kind`` sphere (r), box (hx, hy, hz), cylinder (r, half height), capsule (r, half length); axis z."""

    kind: str
    size: tuple[float, ...]
    T: Mat4 = field(default_factory=lambda: np.eye(4))  # T_wrist_local

    def sdf(self, p_wrist: NDArray) -> NDArray:
        R, t = self.T[:3, :3], self.T[:3, 3]
        p = (p_wrist - t) @ R  # local coordinates
        if self.kind == "sphere":
            return np.linalg.norm(p, axis=1) - self.size[0]
        if self.kind == "box":
            q = np.abs(p) - np.asarray(self.size)
            return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        if self.kind == "cylinder":
            r, hh = self.size
            q = np.stack([np.hypot(p[:, 0], p[:, 1]) - r, np.abs(p[:, 2]) - hh], axis=1)
            return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        if self.kind == "capsule":
            r, hh = self.size
            z = np.clip(p[:, 2], -hh, hh)
            return np.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2 + (p[:, 2] - z) ** 2) - r
        raise ValueError(f"unknown primitive {self.kind!r}")

    def radius(self) -> float:
        """A bounding-sphere radius around the local origin."""
        if self.kind == "sphere":
            return self.size[0]
        if self.kind == "box":
            return float(np.linalg.norm(self.size))
        r, hh = self.size
        return float(np.hypot(r, hh) if self.kind == "cylinder" else r + hh)


def capsule_between(a: NDArray, b: NDArray, r: float) -> Primitive:
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / max(length, 1e-9)
    x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = (a + b) / 2
    return Primitive("capsule", (r, length / 2), T)


@dataclass(frozen=True)
class Part:
    primitives: tuple[Primitive, ...]
    albedo: tuple[float, float, float]

    def sdf(self, p: NDArray) -> NDArray:
        return np.min(np.stack([q.sdf(p) for q in self.primitives]), axis=0)

    def bounds(self) -> tuple[NDArray, NDArray]:
        lo = np.min([q.T[:3, 3] - q.radius() for q in self.primitives], axis=0)
        hi = np.max([q.T[:3, 3] + q.radius() for q in self.primitives], axis=0)
        return lo, hi

    def surface_points(self, n: int, rng: np.random.Generator) -> NDArray:
        """n points on the zero level set: shell samples projected along the SDF gradient."""
        lo, hi = self.bounds()
        out: list[NDArray] = []
        have = 0
        for _ in range(20):
            p = rng.uniform(lo - 0.005, hi + 0.005, size=(max(4 * n, 4096), 3))
            s = self.sdf(p)
            p = p[np.abs(s) < 0.006]
            for _ in range(4):
                s, g = self.sdf(p), self._grad(p)
                p = p - s[:, None] * g
            p = p[np.abs(self.sdf(p)) < 2e-4]
            out.append(p)
            have += p.shape[0]
            if have >= n:
                break
        pts = np.concatenate(out)
        if pts.shape[0] == 0:
            raise RuntimeError("synthetic part has no surface points")
        return pts[rng.choice(pts.shape[0], n, replace=pts.shape[0] < n)]

    def _grad(self, p: NDArray, h: float = 1e-4) -> NDArray:
        g = np.stack([(self.sdf(p + e) - self.sdf(p - e)) / (2 * h) for e in np.eye(3) * h], axis=1)
        return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)


# -- scene generation ----------------------------------------------------------------------------

PALM_HALF_M = (0.045, 0.042, 0.013)
PALM_CENTRE_M = (0.05, 0.0, 0.0)
OBJECT_KINDS = ("cylinder", "box", "sphere", "capsule")


def random_object(rng: np.random.Generator, kind: str | None = None) -> Primitive:
    kind = kind or str(rng.choice(OBJECT_KINDS))
    if kind == "cylinder":
        size: tuple[float, ...] = (rng.uniform(0.025, 0.045), rng.uniform(0.03, 0.08))
    elif kind == "box":
        size = tuple(rng.uniform(0.02, 0.06, 3))
    elif kind == "sphere":
        size = (rng.uniform(0.03, 0.055),)
    else:
        size = (rng.uniform(0.015, 0.03), rng.uniform(0.03, 0.07))
    T = np.eye(4)
    # Mostly upright along the hand's y axis (held like a cup), with random tilt and spin.
    base = Rotation.from_rotvec([np.pi / 2, 0.0, 0.0])
    tilt = Rotation.from_rotvec(rng.normal(0.0, 0.35, 3))
    T[:3, :3] = (tilt * base * Rotation.from_rotvec([0.0, 0.0, rng.uniform(0, 2 * np.pi)])).as_matrix()
    return Primitive(kind, size, T)


def hand_part(rng: np.random.Generator, object_part: Part) -> Part:
    """Palm box and curled fingers that wrap towards the object."""
    palm = np.eye(4)
    palm[:3, 3] = PALM_CENTRE_M
    prims = [Primitive("box", PALM_HALF_M, palm)]
    lo, hi = object_part.bounds()
    reach = float(np.clip(hi[2] - PALM_HALF_M[2], 0.02, 0.12))
    for y in (-0.03, -0.01, 0.01, 0.03):
        knuckle = np.array([0.093, y, 0.004])
        c1, c2 = rng.uniform(0.5, 1.2), rng.uniform(0.5, 1.1)
        l1, l2 = rng.uniform(0.035, 0.045), rng.uniform(0.025, 0.035) * min(1.0, reach / 0.05 + 0.3)
        d1 = np.array([np.cos(c1), 0.0, np.sin(c1)])
        j1 = knuckle + l1 * d1
        d2 = np.array([np.cos(c1 + c2), 0.0, np.sin(c1 + c2)])
        j2 = j1 + l2 * d2
        r = rng.uniform(0.008, 0.01)
        prims += [capsule_between(knuckle, j1, r), capsule_between(j1, j2, r * 0.9)]
    base = np.array([0.03, -0.045, 0.005])
    a = rng.uniform(0.3, 0.9)
    t1 = base + 0.04 * np.array([np.cos(a), -0.3, np.sin(a)])
    t2 = t1 + 0.03 * np.array([np.cos(a + 0.4), 0.1, np.sin(a + 0.4)])
    prims += [capsule_between(base, t1, 0.011), capsule_between(t1, t2, 0.01)]
    skin = np.clip(np.array([0.80, 0.60, 0.50]) + rng.normal(0, 0.06, 3), 0, 1)
    return Part(tuple(prims), tuple(skin))


def object_part(rng: np.random.Generator, kind: str | None = None) -> Part:
    prim = random_object(rng, kind)
    # Rest it on the palm: its lowest point (wrist z) just above the palm surface.
    probe = Part((prim,), (0, 0, 0)).surface_points(512, rng)
    T = prim.T.copy()
    T[:3, 3] = [PALM_CENTRE_M[0] + 0.01 + rng.normal(0, 0.008), rng.normal(0, 0.008), 0.0]
    T[2, 3] = PALM_HALF_M[2] + 0.002 - probe[:, 2].min()
    prim = Primitive(prim.kind, prim.size, T)
    colour = rng.uniform(0.1, 0.95, 3)
    return Part((prim,), tuple(colour))


def look_at(eye: NDArray, target: NDArray, up: NDArray = np.array([0.0, 0.0, 1.0])) -> Mat4:
    """T_base_cam of an OpenCV camera (z forward, x right, y down) at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def stereo_cameras(rng: np.random.Generator, target: NDArray, *, views: int, width: int, height: int) -> list[CameraCalibration]:
    """Cameras spread around ``target`` (base frame), 0.55-0.9 m away, the first two either side."""
    f = width * rng.uniform(0.9, 1.2)
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    calibs = []
    for v in range(views):
        side = -1.0 if v % 2 == 0 else 1.0
        az = side * rng.uniform(0.35, 0.8) + np.pi + (v // 2) * 0.5
        el = rng.uniform(0.1, 0.5)
        d = rng.uniform(0.55, 0.9)
        eye = target + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        aim = target + rng.normal(0, 0.02, 3)
        calibs.append(CameraCalibration(name=f"cam{v}", K=K.copy(), dist=np.zeros(5), width=width, height=height,
                                        T_base_cam=look_at(eye, aim)))
    return calibs


def render(calib: CameraCalibration, T_base_wrist: Mat4, hand: Part, obj: Part, rng: np.random.Generator
           ) -> tuple[NDArray[np.uint8], NDArray[np.bool_], NDArray[np.bool_]]:
    """(RGB image, hand mask, object mask) by sphere tracing the pixels around the scene."""
    h, w = calib.height, calib.width
    img = np.empty((h, w, 3), dtype=np.float32)
    img[:] = rng.uniform(0.0, 1.0, 3)
    img += rng.normal(0, 0.05, (h, w, 3)).astype(np.float32)
    hand_m = np.zeros((h, w), dtype=bool)
    obj_m = np.zeros((h, w), dtype=bool)
    T_wrist_cam = np.linalg.inv(T_base_wrist) @ calib.T_base_cam
    lo = np.minimum(hand.bounds()[0], obj.bounds()[0])
    hi = np.maximum(hand.bounds()[1], obj.bounds()[1])
    centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
    T_cam_wrist = np.linalg.inv(T_wrist_cam)
    c_cam = T_cam_wrist[:3, :3] @ centre + T_cam_wrist[:3, 3]
    if c_cam[2] <= radius:
        return np.clip(img * 255, 0, 255).astype(np.uint8), hand_m, obj_m
    fx, fy, cx, cy = calib.K[0, 0], calib.K[1, 1], calib.K[0, 2], calib.K[1, 2]
    r_px = radius / (c_cam[2] - radius) * max(fx, fy)
    u0 = int(max(0, np.floor(fx * c_cam[0] / c_cam[2] + cx - r_px)))
    u1 = int(min(w, np.ceil(fx * c_cam[0] / c_cam[2] + cx + r_px) + 1))
    v0 = int(max(0, np.floor(fy * c_cam[1] / c_cam[2] + cy - r_px)))
    v1 = int(min(h, np.ceil(fy * c_cam[1] / c_cam[2] + cy + r_px) + 1))
    if u1 <= u0 or v1 <= v0:
        return np.clip(img * 255, 0, 255).astype(np.uint8), hand_m, obj_m
    vv, uu = np.mgrid[v0:v1, u0:u1]
    d_cam = np.stack([(uu.ravel() - cx) / fx, (vv.ravel() - cy) / fy, np.ones(uu.size)], axis=1)
    d = d_cam @ T_wrist_cam[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = T_wrist_cam[:3, 3]
    t = np.full(d.shape[0], max(0.0, float(np.linalg.norm(o - centre)) - radius))
    t_far = float(np.linalg.norm(o - centre)) + radius
    active = np.ones(d.shape[0], dtype=bool)
    hit = np.zeros(d.shape[0], dtype=bool)
    for _ in range(_TRACE_STEPS):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        p = o + t[idx, None] * d[idx]
        s = np.minimum(hand.sdf(p), obj.sdf(p))
        done = s < _HIT_M
        hit[idx[done]] = True
        t[idx] += np.maximum(s, 0.0) * (~done)
        active[idx[done | (t[idx] > t_far)]] = False
    idx = np.flatnonzero(hit)
    if idx.size:
        p = o + t[idx, None] * d[idx]
        sh, so = hand.sdf(p), obj.sdf(p)
        is_hand = sh <= so
        n = np.where(is_hand[:, None], hand._grad(p), obj._grad(p))
        light = -d[idx]
        shade = 0.35 + 0.65 * np.clip(np.sum(n * light, axis=1), 0, 1)
        albedo = np.where(is_hand[:, None], np.asarray(hand.albedo), np.asarray(obj.albedo))
        rows, cols = vv.ravel()[idx], uu.ravel()[idx]
        img[rows, cols] = (albedo * shade[:, None]).astype(np.float32) + rng.normal(0, 0.02, (idx.size, 3))
        hand_m[rows[is_hand], cols[is_hand]] = True
        obj_m[rows[~is_hand], cols[~is_hand]] = True
    return np.clip(img * 255, 0, 255).astype(np.uint8), hand_m, obj_m


@dataclass(frozen=True)
class Scene:
    """One generated scene with its views (base frame: the cameras; wrist frame: the shapes)."""

    T_base_wrist: Mat4
    hand: Part
    object: Part
    calibs: tuple[CameraCalibration, ...]
    images: tuple[NDArray[np.uint8], ...]
    hand_masks: tuple[NDArray[np.bool_], ...]
    object_masks: tuple[NDArray[np.bool_], ...]

    def frame(self, index: int = 0, t_s: float = 0.0) -> StereoFrame:
        frames = tuple(CameraFrame(camera=c.name, index=index, t_s=t_s, image=im) for c, im in zip(self.calibs, self.images))
        return StereoFrame(index=index, t_s=t_s, frames=frames, calibrations=self.calibs)

    def observation(self, index: int = 0, t_s: float = 0.0) -> Observation:
        views = tuple(ViewObservation(camera=c.name, hand_mask=hm, object_mask=om, T_base_wrist=self.T_base_wrist)
                      for c, hm, om in zip(self.calibs, self.hand_masks, self.object_masks))
        return Observation(frame_index=index, t_s=t_s, views=views, valid=True, T_base_wrist=self.T_base_wrist)


def make_scene(rng: np.random.Generator, *, views: int = 2, width: int = 320, height: int = 240,
               object_kind: str | None = None) -> Scene:
    """A random hand holding a random object, seen by ``views`` cameras; retried until every view sees both."""
    for _ in range(20):
        obj = object_part(rng, object_kind)
        hand = hand_part(rng, obj)
        T_base_wrist = np.eye(4)
        T_base_wrist[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
        T_base_wrist[:3, 3] = [0.6, 0.0, 1.0] + rng.normal(0, 0.05, 3)
        target = T_base_wrist[:3, :3] @ np.array([0.06, 0.0, 0.03]) + T_base_wrist[:3, 3]
        calibs = stereo_cameras(rng, target, views=views, width=width, height=height)
        rendered = [render(c, T_base_wrist, hand, obj, rng) for c in calibs]
        if all(hm.sum() >= 20 and om.sum() >= 20 for _, hm, om in rendered):
            return Scene(T_base_wrist, hand, obj, tuple(calibs), tuple(r[0] for r in rendered),
                         tuple(r[1] for r in rendered), tuple(r[2] for r in rendered))
    raise RuntimeError("could not generate a scene in which every view sees hand and object")


def tsdf_of(part: Part, cfg: ModelConfig) -> NDArray[np.float32]:
    """The part's T-SDF on the model's grid (G, G, G), metres, truncated to +-truncation_m."""
    pts = grid_points(cfg.cube_m, cfg.grid)
    lo, hi = part.bounds()
    near = np.all((pts >= lo - cfg.truncation_m) & (pts <= hi + cfg.truncation_m), axis=1)
    s = np.full(pts.shape[0], cfg.truncation_m, dtype=np.float32)
    s[near] = np.clip(part.sdf(pts[near].astype(np.float64)), -cfg.truncation_m, cfg.truncation_m)
    return s.reshape(cfg.grid, cfg.grid, cfg.grid)


def sample_from_scene(scene: Scene, cfg: ModelConfig, rng: np.random.Generator, *, points: int = 2048) -> dict[str, NDArray]:
    """The training / evaluation sample of a scene (see ``perception.stereoho.data``)."""
    cells = grid_points(cfg.cube_m, cfg.latent)
    vt = [prepare_view(cfg, im, hm, om, c, scene.T_base_wrist, cells)
          for c, im, hm, om in zip(scene.calibs, scene.images, scene.hand_masks, scene.object_masks)]
    if any(v is None for v in vt):
        raise RuntimeError("a view without masks")
    return {
        "crops": np.stack([v.crop for v in vt]),
        "uv": np.stack([v.uv for v in vt]),
        "geom": np.stack([v.geom for v in vt]),
        "tsdf_hand": tsdf_of(scene.hand, cfg),
        "tsdf_object": tsdf_of(scene.object, cfg),
        "points_hand": scene.hand.surface_points(points, rng).astype(np.float32),
        "points_object": scene.object.surface_points(points, rng).astype(np.float32),
    }
