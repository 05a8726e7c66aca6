"""The hand mask: a silhouette drawn from the 21 landmarks (a palm polygon and finger capsules).

Widths scale with the hand's size in the image, measured as the wrist-to-middle-knuckle distance
(the palm length, ~9 cm on an adult hand), so one set of ratios fits a near and a far hand.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import Mask
from perception.config import HandConfig
from perception.hands.base import FINGER_CHAINS, MIDDLE_MCP, PALM, WRIST

SHIFT = 2  # sub-pixel drawing (OpenCV fixed point)


def palm_length_px(landmarks_px: NDArray[np.floating]) -> float:
    lm = np.asarray(landmarks_px, dtype=np.float64)
    return float(max(np.linalg.norm(lm[MIDDLE_MCP] - lm[WRIST]), 1.0))


def hand_silhouette(landmarks_px: NDArray[np.floating], width: int, height: int, cfg: HandConfig) -> Mask:
    """Boolean (height, width) mask of the hand drawn from its landmarks.

    Drawn and dilated in the hand's own window of the image only (a full-frame dilation cost more
    than the drawing); the result is the same as drawing on the whole image."""
    lm = np.asarray(landmarks_px, dtype=np.float64).reshape(21, 2)
    out = np.zeros((height, width), dtype=bool)
    scale = palm_length_px(lm)
    finger_w = max(1, int(round(cfg.finger_width_ratio * scale)))
    thumb_w = max(1, int(round(cfg.thumb_width_ratio * scale)))
    margin = int(round(cfg.palm_margin_ratio * scale))
    pad = max(finger_w, thumb_w) + margin + 2
    lo = np.floor(lm.min(axis=0)) - pad
    hi = np.ceil(lm.max(axis=0)) + pad + 1
    x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
    x1, y1 = int(min(hi[0], width)), int(min(hi[1], height))
    if x1 <= x0 or y1 <= y0:
        return out
    mask = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    fx = np.round((lm - [x0, y0]) * (1 << SHIFT)).astype(np.int32)
    palm = cv2.convexHull(fx[list(PALM)])
    cv2.fillConvexPoly(mask, palm, 1, lineType=cv2.LINE_8, shift=SHIFT)
    for k, chain in enumerate(FINGER_CHAINS):
        w = thumb_w if k == 0 else finger_w
        pts = list(chain)
        for a, b in zip(pts[:-1], pts[1:]):
            cv2.line(mask, tuple(fx[a]), tuple(fx[b]), 1, thickness=w, lineType=cv2.LINE_8, shift=SHIFT)
        for j in pts:
            cv2.circle(mask, tuple(fx[j]), (w // 2) << SHIFT, 1, thickness=-1, lineType=cv2.LINE_8, shift=SHIFT)
    if margin > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
        mask = cv2.dilate(mask, k)
    out[y0:y1, x0:x1] = mask > 0
    return out
