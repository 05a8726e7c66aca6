"""The Chamfer distance of the paper (section IV-C), in the units it reports (cm^2).

    d_CD(S, S_hat) = sum_{x in S} min_{y in S_hat} ||x - y||^2 + sum_{y in S_hat} min_{x in S} ||x - y||^2

``chamfer_cm2`` returns this sum; it grows with the number of points, so ``eval`` computes it on
point sets of a fixed size (``--points``). ``reduction="mean"`` gives the sum of the two *mean*
terms instead, the convention of the ObMan / IHOI evaluation code (and of the magnitudes the
paper quotes, e.g. 0.015 cm^2 for the hand auto-encoder).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

M2_TO_CM2 = 1e4


def chamfer_cm2(gt_m: NDArray[np.floating], pred_m: NDArray[np.floating], reduction: str = "sum",
                gt_tree: cKDTree | None = None) -> float:
    """Chamfer distance between two point sets given in metres, in cm^2. inf when a set is empty.

    ``gt_tree``: a ``cKDTree`` of ``gt_m`` already built (a caller scoring many predictions against
    one ground truth builds it once)."""
    a = np.asarray(gt_m, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(pred_m, dtype=np.float64).reshape(-1, 3)
    if a.shape[0] == 0 or b.shape[0] == 0:
        return float("inf")
    d_ab, _ = cKDTree(b).query(a)
    d_ba, _ = (gt_tree if gt_tree is not None else cKDTree(a)).query(b)
    if reduction == "sum":
        value = np.sum(d_ab**2) + np.sum(d_ba**2)
    elif reduction == "mean":
        value = np.mean(d_ab**2) + np.mean(d_ba**2)
    else:
        raise ValueError(f"reduction must be 'sum' or 'mean', got {reduction!r}")
    return float(value * M2_TO_CM2)


def resample(points: NDArray[np.floating], n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """Exactly n points: a subset without replacement, or with replacement when there are fewer."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return p
    return p[rng.choice(p.shape[0], n, replace=p.shape[0] < n)]
