"""k-fold held-out corner prediction: does an answer predict images it has not seen?

A refinement that lowers the residuals of the images it was fitted to can still be worse (it can
fit noise along a weakly observed direction). The test that cannot be fooled that way: leave a
fold of samples out, solve on the rest (closed form, and closed form + refinement), and predict
the left-out images' corners through ``V_i = X^-1 G_i^-1 Z``. ``solve`` writes whichever of the
two predicts unseen images better.

Folds are interleaved (sample ``i`` in fold ``i mod k``): the ``--auto`` poses come in travel
order, so neighbouring samples are alike and a contiguous fold would leave a whole region out.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardView, project
from calibration.quality import mean_pose
from calibration.solver import Setup, SolveError, opencv_inputs, refine, solve_handeye
from core.types import Mat4, invert

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class HeldOut:
    """RMS corner error (px) of the left-out images, pooled over every fold."""

    folds: int
    closed_form_px: float
    refined_px: float | None  # None when the refinement was not run
    failed_folds: int = 0  # folds whose training samples could not be solved (left out of both errors)

    @property
    def refined_better(self) -> bool:
        return self.refined_px is not None and self.refined_px <= self.closed_form_px

    def to_dict(self) -> dict[str, object]:
        return {"folds": self.folds, "failed_folds": self.failed_folds, "closed_form_px": round(self.closed_form_px, 4),
                "refined_px": None if self.refined_px is None else round(self.refined_px, 4)}


def _sq_errors(X: Mat4, Z: Mat4, G: Sequence[Mat4], views: Sequence[BoardView], K: NDArray[np.float64],
               dist: NDArray[np.float64]) -> NDArray[np.float64]:
    """Squared corner distances (px^2) of ``views`` predicted through the chain (inf behind the camera)."""
    X_inv = invert(X)
    out = []
    for g, v in zip(G, views):
        V = X_inv @ invert(g) @ Z
        if V[2, 3] <= 0:
            out.append(np.full(v.corners, np.inf))
            continue
        out.append(np.sum((project(V, v.object_points, K, dist) - v.image_points) ** 2, axis=1))
    return np.concatenate(out)


def fit(T_base_tcp: Sequence[Mat4], views: Sequence[BoardView], setup: Setup, method: str, K: NDArray[np.float64],
        dist: NDArray[np.float64], centre: NDArray[np.float64],
        with_refinement: bool) -> tuple[tuple[Mat4, Mat4], tuple[Mat4, Mat4] | None]:
    """(closed-form X, Z) and, with ``with_refinement``, the refined (X, Z). Raises ``SolveError``."""
    G = opencv_inputs(T_base_tcp, setup)
    X = solve_handeye(T_base_tcp, [v.T_cam_board for v in views], setup, method)
    Z = mean_pose([g @ X @ v.T_cam_board for g, v in zip(G, views)], centre)
    if not with_refinement:
        return (X, Z), None
    return (X, Z), refine(X, Z, G, [v.object_points for v in views], [v.image_points for v in views], K, dist)


def kfold(T_base_tcp: Sequence[Mat4], views: Sequence[BoardView], setup: Setup, method: str, K: NDArray[np.float64],
          dist: NDArray[np.float64], centre: NDArray[np.float64], folds: int, with_refinement: bool) -> HeldOut:
    """Held-out errors of the closed form and (``with_refinement``) the refined answer over ``folds``
    interleaved folds (fewer when there are few samples: each training set keeps at least 3). A fold
    whose solve fails is left out of both errors (both infinite when every fold fails)."""
    n = len(views)
    k = max(2, min(folds, n // 2))
    lin: list[NDArray[np.float64]] = [np.full(0, np.inf)]
    ref: list[NDArray[np.float64]] = [np.full(0, np.inf)]
    failed = 0
    for f in range(k):
        test = [i for i in range(n) if i % k == f]
        train = [i for i in range(n) if i % k != f]
        G_test = opencv_inputs([T_base_tcp[i] for i in test], setup)
        v_test = [views[i] for i in test]
        try:
            closed, refined = fit([T_base_tcp[i] for i in train], [views[i] for i in train], setup, method, K, dist,
                                  centre, with_refinement)
        except SolveError as exc:
            logger.info("%s: held-out fold %d of %d failed (%s)", method, f + 1, k, exc)
            failed += 1
            continue
        lin.append(_sq_errors(*closed, G_test, v_test, K, dist))
        if refined is not None:
            ref.append(_sq_errors(*refined, G_test, v_test, K, dist))
    def rms(parts: list[NDArray[np.float64]]) -> float:
        e = np.concatenate(parts)
        return float(np.sqrt(np.mean(e))) if e.size else float("inf")

    return HeldOut(k, rms(lin), rms(ref) if with_refinement else None, failed)
