"""The reconstruction scored against the MuJoCo cell's ground truth, frame by frame, for the trial records.

``ReconstructionScorer`` wraps the chain's reconstructor: every reconstruction that comes out is
compared with the true object surface at the frame's capture instant (the object's pose in the
frames' ``truth``, its shape from ``sim.objects``), as the Chamfer distance in the mean form (cm^2,
2048-point sets, in the object's frame; ``perception.stereoho.metrics``). The trial records the p50 over its
reconstructions (``take_p50``), so a broken model shows in ``summary.json`` even when a grasp
succeeds. ~5 ms per reconstruction on the perception worker thread.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from core.types import Observation, StereoFrame, invert
from perception.reconstruction.base import ReconstructionResult, Reconstructor
from perception.stereoho.metrics import chamfer_cm2, resample
from perception.stereoho.synthetic import Part, Primitive
from sim.objects import ObjectSpec

logger = logging.getLogger(__name__)

POINTS = 2048


def object_surface(spec: ObjectSpec, n: int = POINTS, seed: int = 0) -> NDArray[np.float64]:
    """n points on the object's true surface, in its own frame (origin at the base centre)."""
    prims = []
    for p in spec.parts:
        T = np.eye(4)
        T[:3, 3] = p.pos
        prims.append(Primitive(p.type, tuple(p.size), T))
    return Part(tuple(prims), (0.0, 0.0, 0.0)).surface_points(n, np.random.default_rng(seed))


class ReconstructionScorer(Reconstructor):
    """A reconstructor that also scores what it returns against the cell's ground truth."""

    def __init__(self, inner: Reconstructor, spec: ObjectSpec) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "reconstruction")
        self._gt_obj = object_surface(spec)
        # Scored in the object's frame, where the true surface does not move: its tree is built once.
        self._gt_tree = cKDTree(self._gt_obj)
        self._rng = np.random.default_rng(0)
        self._cd: list[float] = []
        self._lock = threading.Lock()

    def reconstruct(self, frame: StereoFrame, obs: Observation) -> ReconstructionResult:
        result = self.inner.reconstruct(frame, obs)
        rec = result.reconstruction
        truth = next((f.truth for f in frame.frames if f.truth is not None and "T_base_object" in f.truth), None)
        if rec is not None and truth is not None:
            T_ob = invert(np.asarray(truth["T_base_object"], dtype=np.float64))
            T_ow = T_ob @ np.asarray(rec.T_base_wrist, dtype=np.float64)  # wrist -> object frame
            pred = np.asarray(rec.object_points_wrist, dtype=np.float64) @ T_ow[:3, :3].T + T_ow[:3, 3]
            cd = chamfer_cm2(self._gt_obj, resample(pred, POINTS, self._rng), "mean", gt_tree=self._gt_tree)
            with self._lock:
                self._cd.append(cd)
        return result

    def take_p50(self) -> float | None:
        """The p50 object Chamfer (cm^2, mean form) since the last call, then forget them; None if none."""
        with self._lock:
            cds, self._cd = self._cd, []
        return float(np.median(cds)) if cds else None

    def reset(self) -> None:
        with self._lock:
            self._cd = []
