"""Hands per view: detection (MediaPipe), the silhouette mask and the wrist pose."""

from __future__ import annotations

from core.types import Box
from perception.config import HandConfig
from perception.hands.base import HandDetection, HandDetector


def make_hand_detector(cfg: HandConfig, roi: Box | None = None) -> HandDetector:
    """One view's hand detector (each view has its own: detectors keep tracking state)."""
    from perception.hands.mediapipe_hands import MediaPipeHands

    return MediaPipeHands(cfg, roi=roi)


__all__ = ["HandDetection", "HandDetector", "make_hand_detector"]
