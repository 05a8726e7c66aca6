"""The hand stage's interface: a detector per view gives the hand box, 21 landmarks and handedness.

Landmarks follow MediaPipe's order (0 wrist; thumb 1-4; index 5-8; middle 9-12; ring 13-16;
pinky 17-20). ``world_m`` are metric 3-D landmarks in a hand-centred frame (MediaPipe's
``multi_hand_world_landmarks``), used for the wrist pose by PnP.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.types import Box

WRIST, THUMB_TIP, INDEX_MCP, MIDDLE_MCP, RING_MCP, PINKY_MCP = 0, 4, 5, 9, 13, 17
FINGER_CHAINS = ((1, 2, 3, 4), (5, 6, 7, 8), (9, 10, 11, 12), (13, 14, 15, 16), (17, 18, 19, 20))
PALM = (0, 1, 2, 5, 9, 13, 17)
TIPS = (4, 8, 12, 16, 20)


@dataclass(frozen=True)
class HandDetection:
    """One hand in one image. Pixels are full-image coordinates (pixel centres at integers)."""

    landmarks_px: NDArray[np.float64]  # (21, 2)
    world_m: NDArray[np.float64] | None  # (21, 3) metric, hand-centred; None when the backend has none
    handedness: str  # "left" or "right": the person's hand (mirroring already undone)
    score: float
    box: Box  # x0, y0, x1, y1

    @property
    def size_px(self) -> float:
        x0, y0, x1, y1 = self.box
        return float(max(x1 - x0, y1 - y0))


def box_from_landmarks(landmarks_px: NDArray[np.floating], width: int, height: int, margin: float = 0.15) -> Box:
    """The landmarks' bounding box grown by ``margin`` of its size (fingers have width), clipped to the image."""
    lm = np.asarray(landmarks_px, dtype=np.float64)
    x0, y0 = lm.min(axis=0)
    x1, y1 = lm.max(axis=0)
    m = margin * max(x1 - x0, y1 - y0, 1.0)
    return (float(max(0.0, x0 - m)), float(max(0.0, y0 - m)), float(min(width - 1.0, x1 + m)),
            float(min(height - 1.0, y1 + m)))


class HandDetector(ABC):
    """Finds the hand in the images of one view (may keep per-view tracking state)."""

    @abstractmethod
    def detect(self, image: NDArray[np.uint8]) -> HandDetection | None:
        """The hand in an RGB image, or None."""

    def reset(self) -> None:
        """Forget the last detection."""

    def close(self) -> None:
        """Release the model. Idempotent."""
