"""Keep-best tracking of reconstructions across frames (the paper: update when IoU > IoU*).

The reconstruction lives in the wrist frame, so a kept one stays valid while the wrist moves; the
latest wrist pose moves it into the base frame (``with_wrist_pose``).
"""

from __future__ import annotations

import dataclasses
import logging

from core.types import Mat4, Reconstruction
from perception.config import ReconstructionConfig
from perception.reconstruction.base import ReconstructionResult

logger = logging.getLogger(__name__)

# keep_quality is stated, as in the reference, for the sum of 4 IoUs (2 views x 2 parts).
_REFERENCE_IOU_TERMS = 4


def mean_iou(rec: Reconstruction) -> float:
    """Quality per IoU term, so reconstructions from different numbers of views compare fairly."""
    return rec.quality / len(rec.ious) if rec.ious else 0.0


class ReconstructionTracker:
    """Keeps the best reconstruction of the current handover.

    A new reconstruction replaces the kept one when its mean IoU beats the kept one's or reaches
    ``keep_quality / 4`` (the reference: sum of 4 IoUs >= 2.1). A frame that is not kept (empty
    or worse) is a failure; after ``reset_after_failures`` failures in a row the kept reconstruction
    is dropped (the grip may have changed), and the next valid one is kept. Not thread-safe.
    """

    def __init__(self, *, keep_quality: float, reset_after_failures: int) -> None:
        if reset_after_failures < 1:
            raise ValueError(f"reset_after_failures must be >= 1, got {reset_after_failures}")
        if keep_quality < 0:
            raise ValueError(f"keep_quality must be >= 0, got {keep_quality}")
        self.keep_mean_iou = keep_quality / _REFERENCE_IOU_TERMS
        self.reset_after_failures = reset_after_failures
        self._kept: Reconstruction | None = None
        self._failures = 0

    @classmethod
    def from_config(cls, cfg: ReconstructionConfig) -> "ReconstructionTracker":
        return cls(keep_quality=cfg.keep_quality, reset_after_failures=cfg.reset_after_failures)

    @property
    def kept(self) -> Reconstruction | None:
        return self._kept

    @property
    def failures(self) -> int:
        return self._failures

    def reset(self) -> None:
        """Forget the kept reconstruction (call at the start of every handover)."""
        self._kept = None
        self._failures = 0

    def update(self, result: ReconstructionResult | Reconstruction | None) -> Reconstruction | None:
        """Offer this frame's result; returns the reconstruction kept after it (``None`` if none)."""
        rec = result.reconstruction if isinstance(result, ReconstructionResult) else result
        if rec is not None and self._accept(rec):
            self._kept = rec
            self._failures = 0
            return rec
        self._failures += 1
        if self._kept is not None and self._failures >= self.reset_after_failures:
            logger.info("dropping the kept reconstruction after %d frames without a better one", self._failures)
            self._kept = None
            self._failures = 0
        return self._kept

    def _accept(self, rec: Reconstruction) -> bool:
        q = mean_iou(rec)
        return self._kept is None or q > mean_iou(self._kept) or q >= self.keep_mean_iou


def with_wrist_pose(rec: Reconstruction, T_base_wrist: Mat4) -> Reconstruction:
    """The same wrist-frame clouds, placed at a newer wrist pose (base-frame properties follow)."""
    return dataclasses.replace(rec, T_base_wrist=T_base_wrist.copy())
