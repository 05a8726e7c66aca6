"""The stereo cue: choose one object candidate per view so that the choice is one 3-D object.

For every pair of candidates of the first two views that have any (at most ``max_candidates``
squared), the centroids are triangulated (one batched call) and the pair is scored by

- the reprojection error against ``max_reprojection_px`` (the paper's check, which the chosen
  pair must still pass afterwards),
- the size consistency: each view's equivalent diameter (``2 sqrt(area / pi)`` px) back-projected
  at the point's depth gives a metric size; the two must agree (``|log(s0 / s1)|``) and lie in
  ``object.object_size_m`` (a held container, not an arm or a table),
- the distance to the hand (the triangulated landmarks' centre): a held object is within about a
  hand's length of it,
- each candidate's own cost from its view.

Further views take the candidate nearest the pair's reprojection. Without the stereo cue
(``object.cue_stereo: false``), or with one view, each view takes its cheapest candidate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration
from perception.config import ObjectConfig
from perception.objects.cues import Candidate
from perception.triangulation import project_base_points, triangulate_points

HAND_REACH_M = 0.15  # beyond this from the hand's centre a candidate is penalised


def metric_size_m(calib: CameraCalibration, area_px: float, point_base: NDArray[np.float64]) -> float:
    """Equivalent diameter (m) of a blob of ``area_px`` seen at ``point_base``."""
    z = float((calib.T_cam_base @ np.append(point_base, 1.0))[2])
    f = 0.5 * float(calib.K[0, 0] + calib.K[1, 1])
    return 2.0 * float(np.sqrt(area_px / np.pi)) * max(z, 1e-3) / f


def choose_pair(calibs: Sequence[CameraCalibration], candidates: Sequence[Sequence[Candidate]], cfg: ObjectConfig,
                max_reprojection_px: float, hand_centre_base: NDArray[np.float64] | None = None) -> list[int | None]:
    """The index of the chosen candidate per view (None where a view has none)."""
    cheapest: list[int | None] = [0 if c else None for c in candidates]  # each list is sorted by cost
    views = [i for i, c in enumerate(candidates) if c]
    if not cfg.cue_stereo or len(views) < 2:
        return cheapest
    a, b = views[0], views[1]
    pairs = [(i, j) for i in range(len(candidates[a])) for j in range(len(candidates[b]))]
    px = np.full((2, len(pairs), 2), np.nan)
    for k, (i, j) in enumerate(pairs):
        px[0, k] = candidates[a][i].centroid_px
        px[1, k] = candidates[b][j].centroid_px
    points, reproj = triangulate_points([calibs[a], calibs[b]], px)
    best, best_cost = None, np.inf
    lo, hi = cfg.object_size_m
    for k, (i, j) in enumerate(pairs):
        p = points[k]
        err = np.nan_to_num(reproj[:, k], nan=np.inf)
        if not np.all(np.isfinite(p)) or not np.all(np.isfinite(err)):
            continue
        ca, cb = candidates[a][i], candidates[b][j]
        cost = ca.cost + cb.cost + 2.0 * min(float(err.max()) / max_reprojection_px, 4.0)
        sa, sb = metric_size_m(calibs[a], ca.area_px, p), metric_size_m(calibs[b], cb.area_px, p)
        cost += 2.0 * abs(float(np.log(sa / sb)))
        for s in (sa, sb):
            if s < lo:
                cost += 2.0 * float(np.log(lo / s))
            elif s > hi:
                cost += 2.0 * float(np.log(s / hi))
        if hand_centre_base is not None:
            d = float(np.linalg.norm(p - hand_centre_base))
            cost += 3.0 * max(0.0, d - HAND_REACH_M) / HAND_REACH_M
        if cost < best_cost:
            best, best_cost = (i, j, p), cost
    if best is None:
        return cheapest
    out: list[int | None] = list(cheapest)
    out[a], out[b] = best[0], best[1]
    for v in views[2:]:
        uv, _ = project_base_points(calibs[v], best[2][None])
        d = [float(np.linalg.norm(np.asarray(c.centroid_px) - uv[0])) for c in candidates[v]]
        out[v] = int(np.argmin(d))
    return out
