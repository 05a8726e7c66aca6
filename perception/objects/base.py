"""The object stage's interface: the object held by the hand, as a box and a mask, per view."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.types import Box, Mask
from perception.hands.base import HandDetection


@dataclass(frozen=True)
class ObjectDetection:
    box: Box
    mask: Mask  # full image, excludes the hand mask
    score: float = 1.0


def search_region(hand_box: Box, scale: float, width: int, height: int) -> tuple[int, int, int, int]:
    """The hand's box grown by ``scale`` about its centre (square-ish), clipped: where a held object is."""
    x0, y0, x1, y1 = hand_box
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    side = max(x1 - x0, y1 - y0, 8.0) * scale
    return (int(max(0, np.floor(cx - side / 2))), int(max(0, np.floor(cy - side / 2))),
            int(min(width, np.ceil(cx + side / 2))), int(min(height, np.ceil(cy + side / 2))))


def mask_box(mask: NDArray[np.bool_]) -> Box | None:
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())


def finish_mask(mask: NDArray[np.bool_], hand_mask: Mask, hand_area: float, min_ratio: float,
                max_ratio: float, seed_px: tuple[float, float] | None = None) -> ObjectDetection | None:
    """Remove the hand, keep the component nearest the hand (at the seed), check its size."""
    import cv2

    m = (np.asarray(mask, dtype=bool) & ~hand_mask).astype(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    if seed_px is not None:
        # Prefer big components close to the seed (where the hand holds).
        d = np.linalg.norm(cents[1:] - np.asarray(seed_px)[None, :], axis=1)
        k = int(np.argmax(areas / (1.0 + d / max(np.sqrt(hand_area), 1.0)) ** 2)) + 1
    else:
        k = int(np.argmax(areas)) + 1
    out = labels == k
    area = float(stats[k, cv2.CC_STAT_AREA])
    if not (min_ratio * hand_area <= area <= max_ratio * hand_area):
        return None
    box = mask_box(out)
    return ObjectDetection(box, out) if box is not None else None


class ObjectSegmenter(ABC):
    """Finds the object held by the hand in one image."""

    @abstractmethod
    def segment(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask) -> ObjectDetection | None:
        """The held object's box and mask (excluding ``hand_mask``), or None."""

    def reset(self) -> None:
        pass

    def close(self) -> None:
        pass
