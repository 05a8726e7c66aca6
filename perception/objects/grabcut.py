"""The default object backend, no weights: GrabCut seeded from the region the hand holds.

In a square region around the hand (``object.search_scale`` x its box), at most ``work_px`` big:
definite background on the region's border and on the hand silhouette; probable foreground where a
held object is - the gap the fingers and thumb close around (the landmarks' convex hull minus the
hand) and a disc just beyond the fingertips, on the side the fingers curl towards; probable
background elsewhere. GrabCut's colour models and its edge-aware smoothness term do the rest. The
component nearest the grip, minus the hand, is the object.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import Mask
from perception.config import ObjectConfig
from perception.hands.base import TIPS, WRIST, HandDetection
from perception.hands.mask import palm_length_px
from perception.objects.base import ObjectDetection, ObjectSegmenter, finish_mask, search_region


def grip_seed(lm: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Where a held object most likely is (px) and a radius: beyond the fingertips' centre, away from the wrist."""
    tips = lm[list(TIPS)].mean(axis=0)
    palm = palm_length_px(lm)
    centre = lm[[0, 5, 9, 13, 17]].mean(axis=0)
    direction = tips - lm[WRIST]
    n = np.linalg.norm(direction)
    direction = direction / n if n > 1e-6 else np.array([0.0, -1.0])
    seed = 0.5 * (tips + centre) + 0.35 * palm * direction
    return seed, 0.45 * palm


class GrabCutObjects(ObjectSegmenter):
    def __init__(self, cfg: ObjectConfig) -> None:
        self.cfg = cfg

    def segment(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask) -> ObjectDetection | None:
        h, w = image.shape[:2]
        x0, y0, x1, y1 = search_region(hand.box, self.cfg.search_scale, w, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        scale = min(1.0, self.cfg.work_px / max(x1 - x0, y1 - y0))
        sw, sh = max(8, int(round((x1 - x0) * scale))), max(8, int(round((y1 - y0) * scale)))
        crop = cv2.resize(image[y0:y1, x0:x1], (sw, sh), interpolation=cv2.INTER_AREA)
        hand_small = cv2.resize(hand_mask[y0:y1, x0:x1].astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST)
        lm = (hand.landmarks_px - np.array([x0, y0])) * np.array([sw / (x1 - x0), sh / (y1 - y0)])
        gc = np.full((sh, sw), cv2.GC_PR_BGD, np.uint8)
        hull = np.zeros((sh, sw), np.uint8)
        cv2.fillConvexPoly(hull, cv2.convexHull(np.round(lm).astype(np.int32)), 1)
        seed, radius = grip_seed(lm)
        cv2.circle(gc, tuple(int(v) for v in np.round(seed)), max(2, int(radius)), int(cv2.GC_PR_FGD), -1)
        gc[(hull > 0) & (hand_small == 0)] = cv2.GC_PR_FGD
        gc[hand_small > 0] = cv2.GC_BGD
        b = max(1, int(0.03 * max(sw, sh)))
        gc[:b, :], gc[-b:, :], gc[:, :b], gc[:, -b:] = cv2.GC_BGD, cv2.GC_BGD, cv2.GC_BGD, cv2.GC_BGD
        if not np.any((gc == cv2.GC_PR_FGD) | (gc == cv2.GC_FGD)):
            return None
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        bgr = cv2.cvtColor(crop, cv2.COLOR_RGB2BGR)
        cv2.setRNGSeed(0)  # GrabCut's k-means initialisation: the same image gives the same mask
        try:
            cv2.grabCut(bgr, gc, None, bgd, fgd, self.cfg.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
        except cv2.error:  # a degenerate colour model (e.g. a flat region)
            return None
        fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
        full = np.zeros((h, w), bool)
        full[y0:y1, x0:x1] = cv2.resize(fg, (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST) > 0
        hand_area = float(max(np.count_nonzero(hand_mask), 1))
        seed_full = seed / np.array([sw / (x1 - x0), sh / (y1 - y0)]) + np.array([x0, y0])
        return finish_mask(full, hand_mask, hand_area, self.cfg.min_area_ratio, self.cfg.max_area_ratio,
                           (float(seed_full[0]), float(seed_full[1])))
