"""The camera interface every backend implements."""

from __future__ import annotations

from abc import ABC, abstractmethod

from core.types import CameraCalibration, CameraFrame


class EndOfStream(Exception):
    """A recording has no more frames (a live camera never raises it)."""


class Camera(ABC):
    """One camera. ``read`` is called from the camera's own thread, never from the event loop."""

    def __init__(self, calibration: CameraCalibration) -> None:
        self.calibration = calibration

    @property
    def name(self) -> str:
        return self.calibration.name

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name})"

    @abstractmethod
    def open(self) -> None:
        """Connect or open the source. Raises ``HardwareError`` (live) or ``InputError`` (files)."""

    @abstractmethod
    def read(self, timeout_s: float) -> CameraFrame:
        """Block until the next frame, at most ``timeout_s``.

        Raises ``TimeoutError`` when none came, ``EndOfStream`` at the end of a recording and
        ``HardwareError`` when the device is gone for good.
        """

    @abstractmethod
    def close(self) -> None:
        """Release the device. Idempotent; never raises."""
