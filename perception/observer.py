"""Per-view hand and object perception: the first stage of the chain.

An ``Observer`` turns one ``StereoFrame`` into an ``Observation``: per view the hand box, mask,
landmarks and wrist pose, and the object box and mask; plus the triangulated object centroid and
the validity flag of the paper's check. Backends: simulator ground truth (``sim``), and MediaPipe
hands with object segmentation on real images (``rgb``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from core.types import Observation, StereoFrame


class Observer(ABC):
    @abstractmethod
    def observe(self, frame: StereoFrame) -> Observation:
        """Detect hand and object in every view and run the triangulation check. Blocks (CPU work)."""

    def reset(self) -> None:
        """Forget tracking state (last detections): a new handover starts."""

    def close(self) -> None:
        """Release models. Idempotent."""
