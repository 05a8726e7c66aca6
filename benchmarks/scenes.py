"""Synthetic hand-object scenes seen by calibrated virtual cameras, rendered by exact ray casting.

Shapes are analytic (a finite cylinder, a box) posed in the wrist frame; masks and z-depth images
come from intersecting every pixel's ray with them, so the tests know the true geometry exactly.
Test helper only: library code never imports this.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from core.types import (
    CameraCalibration,
    CameraFrame,
    Mat4,
    Observation,
    StereoFrame,
    ViewObservation,
    invert,
    transform_points,
)

WIDTH, HEIGHT = 640, 480
FOCAL_PX = 600.0


def pose(rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0), xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Mat4:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = xyz
    return T


def look_at(eye: NDArray, target: NDArray, up: NDArray = np.array([0.0, 0.0, 1.0])) -> Mat4:
    """T_base_cam of an OpenCV camera (z forward, x right, y down) at ``eye`` looking at ``target``."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def camera(name: str, eye: NDArray, target: NDArray, *, dist: NDArray | None = None) -> CameraCalibration:
    K = np.array([[FOCAL_PX, 0.0, WIDTH / 2 - 0.5], [0.0, FOCAL_PX, HEIGHT / 2 - 0.5], [0.0, 0.0, 1.0]])
    return CameraCalibration(
        name=name, K=K, dist=np.zeros(5) if dist is None else np.asarray(dist, float),
        width=WIDTH, height=HEIGHT, T_base_cam=look_at(eye, target),
    )


@dataclass
class Cylinder:
    """Solid cylinder, axis = local z, centred on the local origin."""

    radius_m: float
    height_m: float
    T_wrist_shape: Mat4 = field(default_factory=lambda: np.eye(4))

    @property
    def volume_m3(self) -> float:
        return float(np.pi * self.radius_m**2 * self.height_m)

    def ray_t(self, o: NDArray, d: NDArray) -> NDArray:
        """Ray parameter of the first hit (inf for a miss); o, d (N, 3) in the local frame."""
        r, hh = self.radius_m, self.height_m / 2
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
        c = o[:, 0] ** 2 + o[:, 1] ** 2 - r**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t_side = (-b - np.sqrt(disc)) / (2 * a)
            side_ok = (disc >= 0) & (a > 1e-12) & (t_side > 0) & (np.abs(o[:, 2] + t_side * d[:, 2]) <= hh)
            t = np.where(side_ok, t_side, np.inf)
            for zc in (-hh, hh):
                tc = (zc - o[:, 2]) / d[:, 2]
                px = o[:, 0] + tc * d[:, 0]
                py = o[:, 1] + tc * d[:, 1]
                cap_ok = np.isfinite(tc) & (tc > 0) & (px**2 + py**2 <= r**2)
                t = np.where(cap_ok & (tc < t), tc, t)
        return t

    def sdf(self, p: NDArray) -> NDArray:
        """Signed distance (m, negative inside) of local-frame points (N, 3)."""
        q = np.stack([np.hypot(p[:, 0], p[:, 1]) - self.radius_m, np.abs(p[:, 2]) - self.height_m / 2], axis=1)
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)

    def sample_surface(self, n: int, rng: np.random.Generator) -> NDArray:
        """n points on the surface (local frame), area-uniform over side and caps."""
        r, h = self.radius_m, self.height_m
        side_area, cap_area = 2 * np.pi * r * h, np.pi * r * r
        n_side = int(n * side_area / (side_area + 2 * cap_area))
        phi = rng.uniform(0, 2 * np.pi, n_side)
        side = np.column_stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-h / 2, h / 2, n_side)])
        n_cap = n - n_side
        rho = r * np.sqrt(rng.uniform(0, 1, n_cap))
        phi = rng.uniform(0, 2 * np.pi, n_cap)
        zc = np.where(rng.uniform(size=n_cap) < 0.5, -h / 2, h / 2)
        caps = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), zc])
        return np.concatenate([side, caps])


@dataclass
class Box:
    """Solid box of side lengths ``size_m``, centred on the local origin."""

    size_m: tuple[float, float, float]
    T_wrist_shape: Mat4 = field(default_factory=lambda: np.eye(4))

    @property
    def volume_m3(self) -> float:
        return float(np.prod(self.size_m))

    def ray_t(self, o: NDArray, d: NDArray) -> NDArray:
        h = np.asarray(self.size_m) / 2
        with np.errstate(invalid="ignore", divide="ignore"):
            t1 = (-h - o) / d
            t2 = (h - o) / d
        t1 = np.nan_to_num(t1, nan=-np.inf)
        t2 = np.nan_to_num(t2, nan=np.inf)
        tmin = np.max(np.minimum(t1, t2), axis=1)
        tmax = np.min(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 0)
        return np.where(hit, tmin, np.inf)

    def sdf(self, p: NDArray) -> NDArray:
        """Signed distance (m, negative inside) of local-frame points (N, 3)."""
        q = np.abs(p) - np.asarray(self.size_m) / 2
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)

    def sample_surface(self, n: int, rng: np.random.Generator) -> NDArray:
        h = np.asarray(self.size_m) / 2
        areas = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]])
        axis = rng.choice(3, size=n, p=areas / areas.sum())
        pts = rng.uniform(-1, 1, (n, 3)) * h
        sign = np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)
        pts[np.arange(n), axis] = sign * h[axis]
        return pts


Shape = Cylinder | Box


def sdf_wrist(shape: Shape, points_wrist: NDArray) -> NDArray:
    """Signed distance of wrist-frame points to the shape's surface."""
    return shape.sdf(transform_points(invert(shape.T_wrist_shape), points_wrist))


def surface_points_wrist(shape: Shape, n: int, seed: int = 0) -> NDArray:
    return transform_points(shape.T_wrist_shape, shape.sample_surface(n, np.random.default_rng(seed)))


def render(calib: CameraCalibration, T_base_wrist: Mat4, hand: Shape | None, obj: Shape | None) -> tuple[NDArray, NDArray, NDArray]:
    """(hand mask, object mask, z-depth in m with 0 for no hit) of one view, with mutual occlusion.

    Undistorted pinhole rays through the pixel centres; ``calib.dist`` must be zero.
    """
    v, u = np.mgrid[0 : calib.height, 0 : calib.width]
    Kinv = np.linalg.inv(calib.K)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1).astype(float)
    d_cam = pix @ Kinv.T  # z component 1: the ray parameter is the z-depth
    ts = []
    for shape in (hand, obj):
        if shape is None:
            ts.append(np.full(u.size, np.inf))
            continue
        T_shape_cam = invert(T_base_wrist @ shape.T_wrist_shape) @ calib.T_base_cam
        o = np.broadcast_to(T_shape_cam[:3, 3], d_cam.shape)
        d = d_cam @ T_shape_cam[:3, :3].T
        ts.append(shape.ray_t(o, d))
    t_hand, t_obj = ts
    hand_mask = np.isfinite(t_hand) & (t_hand <= t_obj)
    obj_mask = np.isfinite(t_obj) & (t_obj < t_hand)
    depth = np.where(np.isfinite(np.minimum(t_hand, t_obj)), np.minimum(t_hand, t_obj), 0.0)
    shape2 = (calib.height, calib.width)
    return hand_mask.reshape(shape2), obj_mask.reshape(shape2), depth.reshape(shape2).astype(np.float32)


@dataclass
class Scene:
    T_base_wrist: Mat4
    hand: Shape
    object: Shape
    calibs: tuple[CameraCalibration, ...]
    frame: StereoFrame
    obs: Observation


# A palm-sized box at the wrist; its palm face (+z) touches the object.
HAND_BOX_M = (0.10, 0.08, 0.025)
HAND_CENTRE_WRIST_M = (0.05, 0.0, 0.0)
CONTACT_GAP_M = 0.003
DEFAULT_T_BASE_WRIST = pose((0.2, -0.1, 0.5), (0.6, 0.0, 0.35))


def cylinder_object(radius_m: float = 0.03, height_m: float = 0.10) -> Cylinder:
    """A cup held against the palm, its axis along the wrist y axis."""
    centre_z = HAND_BOX_M[2] / 2 + radius_m + CONTACT_GAP_M
    return Cylinder(radius_m, height_m, pose((-np.pi / 2, 0.0, 0.0), (0.05, 0.0, centre_z)))


def box_object(size_m: tuple[float, float, float] = (0.05, 0.07, 0.12)) -> Box:
    centre_z = HAND_BOX_M[2] / 2 + size_m[2] / 2 + CONTACT_GAP_M
    return Box(size_m, pose((0.0, 0.0, 0.3), (0.05, 0.0, centre_z)))


def stereo_cameras(target_base: NDArray, distance_m: float = 0.9) -> tuple[CameraCalibration, CameraCalibration]:
    """Two cameras one each side of the robot (at the base origin), ~85 deg apart, above the target."""
    target_base = np.asarray(target_base, float)
    eyes = [target_base + distance_m * np.array([-0.67, s * 0.67, 0.33]) for s in (1.0, -1.0)]
    return camera("left", eyes[0], target_base), camera("right", eyes[1], target_base)


def make_scene(
    obj: Shape | None = None,
    *,
    T_base_wrist: Mat4 | None = None,
    calibs: tuple[CameraCalibration, ...] | None = None,
    with_depth: bool = False,
    t_s: float = 1.0,
    index: int = 0,
) -> Scene:
    """A hand box holding ``obj`` (default: the cylinder), rendered into every camera."""
    obj = cylinder_object() if obj is None else obj
    T_base_wrist = DEFAULT_T_BASE_WRIST.copy() if T_base_wrist is None else T_base_wrist
    hand = Box(HAND_BOX_M, pose(xyz=HAND_CENTRE_WRIST_M))
    if calibs is None:
        target = transform_points(T_base_wrist @ obj.T_wrist_shape, np.zeros((1, 3)))[0]
        calibs = stereo_cameras(target)
    frames, views = [], []
    for calib in calibs:
        hm, om, depth = render(calib, T_base_wrist, hand, obj)
        frames.append(CameraFrame(calib.name, index, t_s, np.zeros((calib.height, calib.width, 3), np.uint8),
                                  depth if with_depth else None))
        views.append(ViewObservation(camera=calib.name, hand_mask=hm, object_mask=om, T_base_wrist=T_base_wrist))
    frame = StereoFrame(index=index, t_s=t_s, frames=tuple(frames), calibrations=tuple(calibs))
    obs = Observation(frame_index=index, t_s=t_s, views=tuple(views), valid=True, T_base_wrist=T_base_wrist)
    return Scene(T_base_wrist, hand, obj, tuple(calibs), frame, obs)
