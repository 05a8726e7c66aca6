"""Fakes for the RGB tests: a live RealSense device, cameras from arrays, a hand detector from truth."""

from __future__ import annotations

import time

import numpy as np

from core.types import CameraCalibration, CameraFrame
from perception.cameras.base import Camera, EndOfStream
from perception.cameras.realsense import RawFrames
from perception.hands.base import HandDetection, HandDetector, box_from_landmarks


class FakeLiveDevice:
    """Delivers ``frames`` captures, then drops off USB; comes back after ``back_after`` connected() polls (or never)."""

    def __init__(self, width: int, height: int, frames: int = 3, back_after: int | None = None) -> None:
        self.width, self.height, self.frames, self.back_after = width, height, frames, back_after
        self.sent = 0
        self.starts = 0
        self.polls = 0
        self.plugged = True

    def connected(self) -> bool:
        if not self.plugged:
            self.polls += 1
            if self.back_after is not None and self.polls >= self.back_after:
                self.plugged = True
                self.frames += 3
        return self.plugged

    def start(self) -> None:
        if not self.plugged:
            raise RuntimeError("no device")
        self.starts += 1

    def wait(self, timeout_s: float) -> RawFrames | None:
        if not self.plugged:
            raise RuntimeError("Frame didn't arrive within 100")
        if self.sent >= self.frames:
            self.plugged = False
            raise RuntimeError("Frame didn't arrive within 100")
        self.sent += 1
        img = np.full((self.height, self.width, 3), self.sent, np.uint8)
        return RawFrames(img, None, 1000.0 + 33.3 * self.sent, "hardware_clock", self.sent)

    def stop(self) -> None:
        pass


class ArrayCamera(Camera):
    """Plays a list of RGB images at ``fps`` (stamps i / fps)."""

    def __init__(self, calibration: CameraCalibration, images: list[np.ndarray], fps: float = 30.0,
                 delay_s: float = 0.005) -> None:
        super().__init__(calibration)
        self.images, self.fps, self.i, self.delay_s = images, fps, 0, delay_s

    def open(self) -> None:
        pass

    def read(self, timeout_s: float) -> CameraFrame:
        if self.i >= len(self.images):
            raise EndOfStream()
        time.sleep(self.delay_s)  # paced like a camera, so that stereo sync sees both views interleaved
        f = CameraFrame(self.name, self.i, self.i / self.fps, self.images[self.i])
        self.i += 1
        return f

    def close(self) -> None:
        pass


class TruthHands(HandDetector):
    """Returns the given landmarks (per camera) as the detection, with a metric model."""

    def __init__(self, landmarks_px: np.ndarray | None, world_m: np.ndarray | None, width: int, height: int) -> None:
        self.lm, self.world, self.w, self.h = landmarks_px, world_m, width, height

    def detect(self, image: np.ndarray) -> HandDetection | None:
        if self.lm is None:
            return None
        return HandDetection(self.lm, self.world, "right", 0.9, box_from_landmarks(self.lm, self.w, self.h))
