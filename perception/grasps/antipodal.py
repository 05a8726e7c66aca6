"""Antipodal grasp sampler for a parallel gripper (Robotiq 2F-85) on an object point cloud.

No weights. Contact pairs come from lines cast from random surface points against their normal;
a pair is antipodal when both normals lie within the friction cone of the line between them. Each
pair gives ``approach_samples`` grasps with approach axes evenly around the closing axis; a grasp is
kept when the object fits between the open fingers and does not reach the palm. The hand filter
then drops every grasp with a hand point in its clearance box. Everything is vectorised over
points x grasps (chunked matrix products, no Python loop over either).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.types import GraspSet, Points
from perception.config import GraspConfig
from perception.grasps.frames import box_distance_m, chunks, frames_from_axes, local_coordinates, points_in_box
from perception.grasps.normals import estimate_normals

logger = logging.getLogger(__name__)

# The second contact must lie at least this many point spacings from the first along the line,
# so that a point's own neighbours are not taken for the far side.
_MIN_SEPARATION_SPACINGS = 1.5
# Helper axis for building a basis perpendicular to the closing axis; the other one is used when
# the closing axis is nearly parallel to it.
_HELPER_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_PARALLEL_COS = 0.9
# First contacts tried per contact pair wanted (typically a quarter to a third are antipodal).
_POOL_FACTOR = 4


@dataclass(frozen=True)
class Candidates:
    """Grasps that passed the geometric checks, best first, before the hand filter."""

    T_wrist_grasp: NDArray[np.float64]  # (M, 4, 4)
    scores: NDArray[np.float64]
    widths_m: NDArray[np.float64]
    reason: str = ""

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @staticmethod
    def empty(reason: str) -> "Candidates":
        return Candidates(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), reason)


def _empty_set(t_s: float, reason: str, rejected_by_hand: int = 0) -> GraspSet:
    logger.debug("no grasps: %s", reason)
    return GraspSet(t_s=t_s, T_wrist_grasp=np.zeros((0, 4, 4)), scores=np.zeros(0), widths_m=np.zeros(0),
                    rejected_by_hand=rejected_by_hand, reason=reason)


def _clean(points: Points | None) -> Points:
    if points is None:
        return np.empty((0, 3))
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


def _unit_hint(hint: NDArray | None) -> NDArray[np.float64] | None:
    if hint is None:
        return None
    h = np.asarray(hint, dtype=np.float64).reshape(-1)
    norm = float(np.linalg.norm(h)) if h.shape == (3,) else 0.0
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"approach_hint_wrist must be a finite non-zero 3-vector, got {hint!r}")
    return h / norm


class AntipodalPlanner:
    """Plans grasps on the object cloud that keep the gripper clear of the hand (wrist frame).

    ``plan`` blocks for the computation (~10 ms for a few hundred object points and 200 grasps on
    one core). Sampling uses ``cfg.seed``, so the same cloud gives the same grasps.
    """

    def __init__(self, cfg: GraspConfig) -> None:
        self.cfg = cfg
        self.cone_rad = math.atan(cfg.friction_coeff)
        self.max_object_width_m = cfg.max_width_m - cfg.width_margin_m

    # ------------------------------------------------------------------------------------ public
    def plan(
        self,
        object_points_wrist: Points,
        hand_points_wrist: Points | None,
        *,
        approach_hint_wrist: NDArray[np.float64] | None = None,
        t_s: float = 0.0,
    ) -> GraspSet:
        """Up to ``num_candidates`` grasps, best first, none with a hand point in its clearance box.

        ``approach_hint_wrist``: the direction the gripper should travel (e.g. robot base toward
        the object) in the wrist frame; grasps are scored by alignment with it and dropped beyond
        ``approach_max_angle_rad``. Returns an empty set with a reason for a degenerate cloud, no
        hand points (when ``require_hand_points``), or when every grasp fails. Raises
        ``ValueError`` for a hint that is not a finite non-zero 3-vector.
        """
        hand = _clean(hand_points_wrist)
        if hand.shape[0] == 0 and self.cfg.require_hand_points:
            return _empty_set(t_s, "no hand points: the hand clearance cannot be checked")
        cand = self.sample(object_points_wrist, approach_hint_wrist=approach_hint_wrist)
        if len(cand) == 0:
            return _empty_set(t_s, cand.reason)
        clear = self.hand_clear(cand.T_wrist_grasp, hand)
        rejected = int(np.count_nonzero(~clear))
        if not np.any(clear):
            return _empty_set(t_s, f"all {len(cand)} grasps have hand points in their clearance box", rejected)
        keep = np.flatnonzero(clear)[: self.cfg.num_candidates]
        return GraspSet(t_s=t_s, T_wrist_grasp=cand.T_wrist_grasp[keep], scores=cand.scores[keep],
                        widths_m=cand.widths_m[keep], rejected_by_hand=rejected)

    def hand_clear(self, T_wrist_grasp: NDArray[np.float64], hand_points_wrist: Points) -> NDArray[np.bool_]:
        """True per grasp when no hand point lies in its clearance box (config clearance_*)."""
        c = self.cfg
        counts = points_in_box(T_wrist_grasp, _clean(hand_points_wrist), c.clearance_half_x_m, c.clearance_half_y_m,
                               c.clearance_z_min_m, c.clearance_z_max_m)
        return counts == 0

    def hand_room_m(self, T_wrist_grasp: NDArray[np.float64], hand_points_wrist: Points) -> NDArray[np.float64]:
        """Per grasp, the distance (m) from its clearance box to the nearest hand point (inf
        without hand points): the selector's ``hand_distance_weight`` term."""
        c = self.cfg
        return box_distance_m(T_wrist_grasp, _clean(hand_points_wrist), c.clearance_half_x_m, c.clearance_half_y_m,
                              c.clearance_z_min_m, c.clearance_z_max_m)

    def sample(self, object_points_wrist: Points, *, approach_hint_wrist: NDArray[np.float64] | None = None) -> Candidates:
        """Geometrically valid grasps on the object, best first (no hand filter).

        Empty with a reason for fewer than ``min_object_points`` finite points or when no pair is
        antipodal and fits the gripper.
        """
        c = self.cfg
        hint = _unit_hint(approach_hint_wrist)
        pts = _clean(object_points_wrist)
        if pts.shape[0] < c.min_object_points:
            return Candidates.empty(f"{pts.shape[0]} finite object points, need at least {c.min_object_points}")
        normals, spacing_m = estimate_normals(pts, c.normal_neighbours)
        rng = np.random.default_rng(c.seed)
        n_pairs = math.ceil(c.num_candidates * c.sample_factor / c.approach_samples)
        # Most first contacts on a noisy cloud give no antipodal pair: try a larger pool (cheap,
        # points x pool) and keep n_pairs of the antipodal ones.
        pool = min(pts.shape[0], _POOL_FACTOR * n_pairs)
        first = rng.choice(pts.shape[0], size=pool, replace=False)
        p1, n1, p2, n2, ok = self._contacts(pts, normals, first, spacing_m)
        if not np.any(ok):
            return Candidates.empty(f"no antipodal contact pair narrower than {self.max_object_width_m:.3f} m")
        good = np.flatnonzero(ok)[:n_pairs]  # the pool is already in random order
        p1, n1, p2, n2 = p1[good], n1[good], p2[good], n2[good]
        x_axis = (p2 - p1) / np.linalg.norm(p2 - p1, axis=1, keepdims=True)
        anti_rad = np.maximum(np.arccos(np.clip(-np.einsum("ni,ni->n", n1, x_axis), -1, 1)),
                              np.arccos(np.clip(np.einsum("ni,ni->n", n2, x_axis), -1, 1)))
        centre = (p1 + p2) / 2
        T, pair = self._frames(centre, x_axis, hint, rng)
        widths, fits, shift = self._fit(T, pts)
        T[:, :3, 3] += shift[:, None] * T[:, :3, 0]  # centre the fingers on the object's extent
        ok = fits
        approach_cos = np.einsum("mi,i->m", T[:, :3, 2], hint) if hint is not None else np.ones(len(T))
        if hint is not None:
            ok &= approach_cos >= math.cos(c.approach_max_angle_rad)
        if not np.any(ok):
            return Candidates.empty("no grasp fits the gripper without touching the palm"
                                    + (" within approach_max_angle_rad of the hint" if hint is not None else ""))
        scores = self._score(T, pts, widths, anti_rad[pair], approach_cos, hint is not None)
        idx = np.flatnonzero(ok)
        idx = idx[np.argsort(-scores[idx], kind="stable")]
        return Candidates(T[idx], scores[idx], widths[idx])

    # ---------------------------------------------------------------------------------- internal
    def _contacts(
        self, pts: Points, normals: NDArray[np.float64], first: NDArray[np.intp], spacing_m: float
    ) -> tuple[Points, NDArray[np.float64], Points, NDArray[np.float64], NDArray[np.bool_]]:
        """Far-side contact along -n1 for every first contact, and which pairs are antipodal."""
        p1, n1 = pts[first], normals[first]
        d = -n1
        radius = max(self.cfg.contact_radius_m, spacing_m)
        min_sep = _MIN_SEPARATION_SPACINGS * spacing_m
        q = pts.astype(np.float32)
        q2 = np.einsum("ni,ni->n", q, q)
        best = np.full(len(first), -1, dtype=np.intp)
        for sl in chunks(q.shape[0], len(first)):
            a, dd = p1[sl].astype(np.float32), d[sl].astype(np.float32)
            t = q @ dd.T - np.einsum("mi,mi->m", a, dd)[None, :]
            dist2 = q2[:, None] + np.einsum("mi,mi->m", a, a)[None, :] - 2 * (q @ a.T) - t * t
            t = np.where((dist2 <= radius**2) & (t > min_sep), t, -np.inf)
            j = np.argmax(t, axis=0)
            found = np.isfinite(t[j, np.arange(t.shape[1])])
            best[sl] = np.where(found, j, -1)
        found = best >= 0
        j = np.where(found, best, 0)
        p2, n2 = pts[j], normals[j]
        u = p2 - p1
        width = np.linalg.norm(u, axis=1)
        x = u / np.maximum(width, 1e-12)[:, None]
        cos_cone = math.cos(self.cone_rad)
        ok = (found & (width <= self.max_object_width_m)
              & (-np.einsum("ni,ni->n", n1, x) >= cos_cone) & (np.einsum("ni,ni->n", n2, x) >= cos_cone))
        return p1, n1, p2, n2, ok

    def _frames(
        self, centre: Points, x_axis: NDArray[np.float64], hint: NDArray[np.float64] | None, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
        """approach_samples frames per pair, approach axes evenly around x; with a hint the first
        one is the hint's projection, so the best-aligned approach is always among them."""
        k = self.cfg.approach_samples
        helper = np.where((np.abs(x_axis @ _HELPER_AXES[0]) > _PARALLEL_COS)[:, None], _HELPER_AXES[1], _HELPER_AXES[0])
        a = np.cross(x_axis, helper)
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b = np.cross(x_axis, a)
        if hint is not None:
            base = np.arctan2(b @ hint, a @ hint)
        else:
            base = rng.uniform(0, 2 * np.pi, size=len(centre))
        theta = base[:, None] + 2 * np.pi * np.arange(k)[None, :] / k  # (P, k)
        z = np.cos(theta)[..., None] * a[:, None, :] + np.sin(theta)[..., None] * b[:, None, :]
        z = z.reshape(-1, 3)
        x = np.repeat(x_axis, k, axis=0)
        # The contacts sit grasp_depth_m behind the fingertips, on the pads.
        origin = np.repeat(centre, k, axis=0) + self.cfg.grasp_depth_m * z
        pair = np.repeat(np.arange(len(centre)), k)
        return frames_from_axes(origin, x, z), pair

    def _fit(self, T: NDArray, pts: Points) -> tuple[NDArray, NDArray, NDArray]:
        """Object width between the fingers, whether the grasp fits, and the x shift that centres it.

        The closing region is the slab the pads sweep (|y| <= finger_width/2, palm..tips); the
        width is the object's extent along x inside it. The palm collides when any object point
        lies behind it (z < -finger_depth) within the open gripper's footprint.
        """
        c = self.cfg
        m = T.shape[0]
        widths = np.zeros(m)
        shift = np.zeros(m)
        palm_hit = np.zeros(m, dtype=bool)
        half_pad, half_palm, half_open = c.finger_width_m / 2, c.palm_width_m / 2, c.max_width_m / 2
        for sl in chunks(pts.shape[0], m):
            lx, ly, lz = local_coordinates(T[sl], pts)
            region = (np.abs(ly) <= half_pad) & (lz >= -c.finger_depth_m) & (lz <= 0)
            xmin = np.where(region, lx, np.inf).min(axis=0)
            xmax = np.where(region, lx, -np.inf).max(axis=0)
            s = np.where(np.isfinite(xmin), (xmin + xmax) / 2, 0.0)
            widths[sl] = np.where(np.isfinite(xmin), xmax - xmin, np.inf)
            shift[sl] = s
            behind = (lz < -c.finger_depth_m) & (np.abs(ly) <= half_palm) & (np.abs(lx - s[None, :]) <= half_open)
            palm_hit[sl] = behind.any(axis=0)
        fits = (widths <= self.max_object_width_m) & ~palm_hit
        return widths, fits, shift

    def _score(self, T: NDArray, pts: Points, widths: NDArray, anti_rad: NDArray, approach_cos: NDArray,
               has_hint: bool) -> NDArray:
        """Weighted mean of antipodality, width margin, centring and approach alignment, each 0..1."""
        c = self.cfg
        s_anti = np.clip(1.0 - anti_rad / self.cone_rad, 0.0, 1.0)
        s_width = np.clip((self.max_object_width_m - widths) / self.max_object_width_m, 0.0, 1.0)
        centroid = pts.mean(axis=0)
        radius = max(float(np.max(np.linalg.norm(pts - centroid, axis=1))), 1e-9)
        grasp_centre = T[:, :3, 3] - c.grasp_depth_m * T[:, :3, 2]
        s_centre = 1.0 - np.clip(np.linalg.norm(grasp_centre - centroid, axis=1) / radius, 0.0, 1.0)
        # Without a hint the approach term is a constant and does not change the ranking.
        s_approach = (1.0 + approach_cos) / 2 if has_hint else np.full(len(T), 0.5)
        w = np.array([c.weight_antipodal, c.weight_width, c.weight_centre, c.weight_approach])
        return (w[0] * s_anti + w[1] * s_width + w[2] * s_centre + w[3] * s_approach) / w.sum()
