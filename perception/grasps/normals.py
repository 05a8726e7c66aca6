"""Surface normals of a point cloud: PCA over the k nearest neighbours, oriented outward."""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from core.types import Points

logger = logging.getLogger(__name__)


def estimate_normals(points: Points, k: int) -> tuple[NDArray[np.float64], float]:
    """Unit normals (N, 3) and the median nearest-neighbour spacing (m) of a cloud.

    Each normal is the smallest-variance direction of the point's k nearest neighbours (batched
    3x3 eigen-decomposition), flipped to point away from the cloud's centroid: right for the
    convex-ish objects of a handover, wrong inside deep concavities (a mug's inside). Raises
    ``ValueError`` for fewer than 4 points.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = pts.shape[0]
    if n < 4:
        raise ValueError(f"normal estimation needs at least 4 points, got {n}")
    k_eff = min(k, n)
    tree = cKDTree(pts)
    dist, idx = tree.query(pts, k=k_eff)
    nbrs = pts[idx]  # (N, k, 3)
    centred = nbrs - nbrs.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues: column 0 is the normal
    normals = vecs[:, :, 0]
    outward = pts - pts.mean(axis=0)
    flip = np.einsum("ni,ni->n", normals, outward) < 0
    normals[flip] *= -1.0
    spacing_m = float(np.median(dist[:, 1])) if k_eff > 1 else 0.0
    return normals, spacing_m
