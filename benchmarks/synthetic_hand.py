"""A drawn open hand (skin-coloured palm and fingers with shading) for detector smoke tests and benchmarks.

Shared by tests/ and benchmarks/ (a benchmark must not import tests); library code never imports this.
"""

from __future__ import annotations

import cv2
import numpy as np

# An open right hand, palm to the camera, fingers up; units: palm lengths, origin at the wrist.
CANONICAL = np.array([
    [0.00, 0.00], [-0.35, -0.15], [-0.60, -0.40], [-0.78, -0.62], [-0.92, -0.82],  # thumb
    [-0.28, -0.95], [-0.33, -1.35], [-0.36, -1.60], [-0.38, -1.82],  # index
    [0.00, -1.00], [0.00, -1.45], [0.00, -1.73], [0.00, -1.97],  # middle
    [0.25, -0.95], [0.29, -1.36], [0.31, -1.61], [0.33, -1.82],  # ring
    [0.47, -0.82], [0.56, -1.12], [0.61, -1.31], [0.65, -1.48],  # pinky
])


def draw_hand(image: np.ndarray, wrist_px: tuple[float, float], palm_px: float, angle_rad: float = 0.0,
              skin: tuple[int, int, int] = (224, 172, 140)) -> np.ndarray:
    """Draw the hand into an RGB image in place; returns its 21 landmark pixels."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    R = np.array([[c, -s], [s, c]])
    lm = CANONICAL @ R.T * palm_px + np.asarray(wrist_px)
    palm = cv2.convexHull(np.round(lm[[0, 1, 2, 5, 9, 13, 17]] * 4).astype(np.int32))
    dark = tuple(int(v * 0.8) for v in skin)
    cv2.fillConvexPoly(image, palm, skin, cv2.LINE_AA, shift=2)
    widths = [0.30, 0.24, 0.25, 0.23, 0.20]
    for k, chain in enumerate(((1, 2, 3, 4), (5, 6, 7, 8), (9, 10, 11, 12), (13, 14, 15, 16), (17, 18, 19, 20))):
        w = max(2, int(widths[k] * palm_px))
        for a, b in zip(chain[:-1], chain[1:]):
            cv2.line(image, tuple(np.round(lm[a]).astype(int)), tuple(np.round(lm[b]).astype(int)), skin, w, cv2.LINE_AA)
            cv2.circle(image, tuple(np.round(lm[b]).astype(int)), w // 2, skin, -1, cv2.LINE_AA)
        for j in chain[1:-1]:  # knuckle creases
            p = np.round(lm[j]).astype(int)
            cv2.circle(image, tuple(p), max(1, w // 6), dark, -1, cv2.LINE_AA)
    # wrist / forearm
    fore = np.round(np.array([0.0, 0.9]) @ R.T * palm_px + np.asarray(wrist_px)).astype(int)
    cv2.line(image, tuple(np.round(lm[0]).astype(int)), tuple(fore), skin, int(0.8 * palm_px), cv2.LINE_AA)
    return lm


def scene(width: int = 1280, height: int = 720, palm_px: float = 90.0, wrist=(640.0, 520.0), seed: int = 0,
          with_object: bool = True) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    img = np.empty((height, width, 3), np.uint8)
    img[:] = (70, 80, 95)
    noise = rng.normal(0, 6, (height // 8, width // 8, 3))
    img = np.clip(img + cv2.resize(noise, (width, height)), 0, 255).astype(np.uint8)
    lm = draw_hand(img, wrist, palm_px)
    if with_object:
        c = np.round(lm[[4, 8]].mean(axis=0)).astype(int)
    return img, lm
