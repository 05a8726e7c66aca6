"""How far a hand-eye result can be trusted: per-sample residuals, outliers, motion diversity.

With the right X, the board's pose in the frame where it does not move (eye-to-hand: the TCP
frame, ``T_tcp_board``; eye-in-hand: the base frame, ``T_base_board``) comes out the same from
every sample: ``Z_i = G_i X V_i`` (``G_i`` OpenCV's "gripper to base" input of the solver,
``V_i = T_cam_board`` from PnP). The residuals of each sample are its board centre's distance (mm)
and its rotation (deg) from the consensus ``Z``, and the RMS reprojection error (px) of its
detected corners through the whole chain ``V_i' = X^-1 G_i^-1 Z``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibration.board import BoardView, project
from core.types import Mat4, invert

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SampleResidual:
    stem: str
    position_mm: float
    rotation_deg: float
    reprojection_px: float


@dataclass(frozen=True)
class Stat:
    mean: float
    max: float

    def to_dict(self) -> dict[str, float]:
        return {"mean": round(self.mean, 4), "max": round(self.max, 4)}


@dataclass(frozen=True)
class Quality:
    Z: Mat4  # the board in its static frame (T_tcp_board or T_base_board)
    samples: tuple[SampleResidual, ...]

    def stat(self, name: str) -> Stat:
        values = np.array([getattr(s, name) for s in self.samples], dtype=np.float64)
        return Stat(float(values.mean()), float(values.max())) if values.size else Stat(float("nan"), float("nan"))

    @property
    def position(self) -> Stat:
        return self.stat("position_mm")

    @property
    def rotation(self) -> Stat:
        return self.stat("rotation_deg")

    @property
    def reprojection(self) -> Stat:
        return self.stat("reprojection_px")

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {"position_mm": self.position.to_dict(), "rotation_deg": self.rotation.to_dict(),
                "reprojection_px": self.reprojection.to_dict()}


def mean_pose(poses: Sequence[Mat4], point: NDArray[np.float64]) -> Mat4:
    """Mean rotation (chordal L2) and the translation that puts ``point`` at its mean position."""
    rots = Rotation.from_matrix(np.array([p[:3, :3] for p in poses]))
    R = rots.mean().as_matrix()
    centre = np.mean([p[:3, :3] @ point + p[:3, 3] for p in poses], axis=0)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre - R @ point
    return T


def evaluate(X: Mat4, G: Sequence[Mat4], views: Sequence[BoardView], stems: Sequence[str],
             K: NDArray[np.float64], dist: NDArray[np.float64], centre: NDArray[np.float64],
             Z: Mat4 | None = None) -> Quality:
    """Residuals of every sample for the solution X; ``Z`` (the static board pose) is estimated
    from the samples unless given (``check`` gives the calibration's own)."""
    Zs = [g @ X @ v.T_cam_board for g, v in zip(G, views)]
    if Z is None:
        Z = mean_pose(Zs, centre)
    X_inv = invert(X)
    out = []
    for stem, g, v, Zi in zip(stems, G, views, Zs):
        pos_mm = 1000.0 * float(np.linalg.norm((Zi[:3, :3] @ centre + Zi[:3, 3]) - (Z[:3, :3] @ centre + Z[:3, 3])))
        c = (np.trace(Z[:3, :3].T @ Zi[:3, :3]) - 1.0) / 2.0
        rot_deg = float(np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0))))
        V_pred = X_inv @ invert(g) @ Z
        if V_pred[2, 3] <= 0:
            reproj = float("inf")
        else:
            px = project(V_pred, v.object_points, K, dist)
            reproj = float(np.sqrt(np.mean(np.sum((px - v.image_points) ** 2, axis=1))))
        out.append(SampleResidual(stem, pos_mm, rot_deg, reproj))
    return Quality(Z, tuple(out))


@dataclass(frozen=True)
class Diversity:
    span_deg: float  # the largest rotation between any two tool orientations
    axis_spread_deg: tuple[float, float, float]  # RMS spread about the principal axes, largest first


def motion_diversity(T_base_tcp: Sequence[Mat4]) -> Diversity:
    """How the tool orientations spread: hand-eye needs rotations about at least two axes."""
    rots = Rotation.from_matrix(np.array([T[:3, :3] for T in T_base_tcp]))
    mean = rots.mean()
    r = (mean.inv() * rots).as_rotvec()  # tool-frame rotation vectors about the mean orientation
    spread = np.linalg.svd(r - r.mean(axis=0), compute_uv=False) / np.sqrt(max(1, len(r)))
    spread = np.pad(spread, (0, 3 - spread.size))
    span = 0.0
    for i in range(len(rots)):
        span = max(span, float(np.max((rots[i].inv() * rots).magnitude())))
    s = np.rad2deg(spread)
    return Diversity(float(np.rad2deg(span)), (float(s[0]), float(s[1]), float(s[2])))
