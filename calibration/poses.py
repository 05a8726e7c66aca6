"""The --auto pose set around the start pose, and the checks each pose passes before the arm moves.

Poses: rotations of +-r and +-r/2 about each tool axis (12), then +-r/2 about two tool axes at once
(x-y, x-z, y-z, 12 more), up to ``auto_poses`` of them, each also shifted by a translation up to
``translation_m`` (a fixed, well-spread set of offsets in the ball of that radius). The rotations
turn about the TCP, so the board stays near where the operator put it. The order is greedy
nearest-neighbour from the start pose, so the arm never crosses the whole set in one move.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec, project
from calibration.config import CalibrationConfig
from calibration.dataset import Intrinsics
from core.geometry import rotation_angle
from core.types import Mat4, invert

logger = logging.getLogger(__name__)

MIN_POSES = 15
# Greedy ordering: a radian of rotation counts like this many metres of travel.
ROTATION_WEIGHT_M = 0.3
# A predicted board counts as visible when this share of its corners falls inside the image and
# its printed face is turned at most this far from the camera.
VISIBLE_SHARE = 0.8
MAX_VIEW_ANGLE_DEG = 65.0


def _rotations(rotation_deg: float) -> list[NDArray[np.float64]]:
    out = []
    for k in range(3):
        for a in (rotation_deg, -rotation_deg, rotation_deg / 2.0, -rotation_deg / 2.0):
            v = np.zeros(3)
            v[k] = a
            out.append(v)
    half = rotation_deg / 2.0
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            v = np.zeros(3)
            v[i], v[j] = si * half, sj * half
            out.append(v)
    return out


def _offsets(n: int, radius_m: float) -> NDArray[np.float64]:
    """``n`` translations spread in the ball of ``radius_m`` (deterministic)."""
    rng = np.random.default_rng(7)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # Radii from 0.4 to 1.0 of the ball, interleaved, so no pose repeats the start position.
    r = radius_m * (0.4 + 0.6 * ((np.arange(n) * 0.618034) % 1.0))
    return d * r[:, None]


def generate_poses(T_start: Mat4, cfg: CalibrationConfig) -> list[Mat4]:
    """``cfg.auto_poses`` (>= 15) TCP poses around ``T_start``, in travel order."""
    n = max(MIN_POSES, cfg.auto_poses)
    rots = _rotations(cfg.rotation_deg)
    while len(rots) < n:  # more than 24 asked: the set again at 3/4 of the angles
        rots += [0.75 * v for v in _rotations(cfg.rotation_deg)][: n - len(rots)]
    rots = rots[:n]
    offs = _offsets(n, cfg.translation_m)
    poses = []
    for rv, t in zip(rots, offs):
        T = T_start.copy()
        T[:3, :3] = T_start[:3, :3] @ Rotation.from_rotvec(np.deg2rad(rv)).as_matrix()
        T[:3, 3] = T_start[:3, 3] + t
        poses.append(T)
    return _travel_order(T_start, poses)


def _cost(a: Mat4, b: Mat4) -> float:
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])) + ROTATION_WEIGHT_M * rotation_angle(a[:3, :3], b[:3, :3])


def _travel_order(T_start: Mat4, poses: Sequence[Mat4]) -> list[Mat4]:
    left = list(poses)
    out: list[Mat4] = []
    cur = T_start
    while left:
        k = min(range(len(left)), key=lambda i: _cost(cur, left[i]))
        cur = left.pop(k)
        out.append(cur)
    return out


def in_workspace(T: Mat4, min_m: Sequence[float], max_m: Sequence[float]) -> bool:
    p = T[:3, 3]
    return bool(np.all(p >= np.asarray(min_m)) and np.all(p <= np.asarray(max_m)))


@dataclass(frozen=True)
class Reach:
    ok: bool
    why: str = ""


class ReachChecker:
    """Reachability by ``control.kinematics`` IK (when present): a solution must exist and lie
    within ``max_joint_step_rad`` of the current joints on every joint."""

    def __init__(self, model: str, tcp_offset_m: float, max_joint_step_rad: float) -> None:
        try:
            from control.kinematics import ik_nearest
        except ImportError:
            logger.warning("control.kinematics has no ik_nearest: reachability is not checked before moving "
                           "(the controller still refuses unreachable targets)")
            self._ik = None
        else:
            self._ik = ik_nearest
        self.model, self.tcp_offset_m, self.max_step = model, tcp_offset_m, max_joint_step_rad

    @property
    def available(self) -> bool:
        return self._ik is not None

    def check(self, T: Mat4, q_current: NDArray[np.float64] | None) -> Reach:
        if self._ik is None or q_current is None:
            return Reach(True, "not checked")
        q = self._ik(T, q_current, self.model, self.tcp_offset_m)
        if q is None:
            return Reach(False, "no IK solution")
        step = float(np.max(np.abs(q - q_current)))
        if step > self.max_step:
            return Reach(False, f"a joint would turn {np.rad2deg(step):.0f} deg")
        return Reach(True)


def predicted_visible(T_base_tcp: Mat4, T_base_cam: Mat4, T_tcp_board: Mat4, intr: Intrinsics, board: BoardSpec) -> bool:
    """Whether the board on the gripper at ``T_base_tcp`` would be seen by the camera, from a rough
    eye-to-hand estimate: most corners inside the image and the printed face turned to the camera."""
    V = invert(T_base_cam) @ T_base_tcp @ T_tcp_board
    grid = np.array([[i * board.square_m, j * board.square_m, 0.0] for j in range(1, board.squares_y)
                     for i in range(1, board.squares_x)])
    pts = grid @ V[:3, :3].T + V[:3, 3]
    if np.any(pts[:, 2] <= 0.05):
        return False
    centre = V[:3, :3] @ board.centre_m() + V[:3, 3]
    cos_view = float(V[:3, 2] @ centre / np.linalg.norm(centre))  # board z (into it) along the line of sight
    if cos_view < np.cos(np.deg2rad(MAX_VIEW_ANGLE_DEG)):
        return False
    px = project(V, grid, intr.K, intr.dist)
    inside = (px[:, 0] >= 0) & (px[:, 0] < intr.width) & (px[:, 1] >= 0) & (px[:, 1] < intr.height)
    return float(np.mean(inside)) >= VISIBLE_SHARE
