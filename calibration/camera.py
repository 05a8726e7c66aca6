"""The colour camera of a capture: a RealSense by serial (pyrealsense2 imported only here).

``ColourCamera`` is what capture needs; tests pass their own object with the same methods.
"""

from __future__ import annotations

import logging
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from calibration.dataset import Intrinsics
from core.errors import HardwareError

logger = logging.getLogger(__name__)

# Frames dropped after start (auto exposure settles) and before every grab (the pipeline queues
# frames, so the first one returned can be older than the robot pose read beside it).
WARMUP_FRAMES = 30
FLUSH_FRAMES = 3


class ColourCamera(Protocol):
    name: str

    def intrinsics(self) -> Intrinsics:
        """The colour stream's intrinsics (RealSense: the factory calibration)."""
        ...

    def grab(self) -> NDArray[np.uint8]:
        """A fresh BGR image (blocks up to the frame time-out). Raises ``HardwareError``."""
        ...

    def close(self) -> None:
        ...


class RealSenseColourCamera:
    """The colour stream of one RealSense (D435i) by serial number, BGR8 at width x height x fps."""

    def __init__(self, name: str, serial: str, width: int, height: int, fps: float, timeout_s: float = 2.0) -> None:
        """Starts the stream (blocks about a second). Raises ``HardwareError`` when pyrealsense2 is
        missing, the camera is not connected or the mode is not offered."""
        try:
            import pyrealsense2 as rs
        except ImportError as exc:
            raise HardwareError(f"pyrealsense2 cannot be imported ({exc}); install libusb-1.0-0 and re-run make") from None
        self.name = name
        self._rs = rs
        self._timeout_ms = int(1000 * timeout_s)
        present = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not serial:
            raise HardwareError(f"camera {name} has no serial in cameras.views[].serial (connected RealSense: "
                                f"{', '.join(present) or 'none'})")
        if serial not in present:
            raise HardwareError(f"RealSense {serial} (camera {name}) is not connected (connected: "
                                f"{', '.join(present) or 'none'}); check the USB 3 cable or cameras.views[].serial")
        self._pipe = rs.pipeline()
        config = rs.config()
        config.enable_device(serial)
        config.enable_stream(rs.stream.color, width, height, rs.format.bgr8, int(round(fps)))
        try:
            profile = self._pipe.start(config)
        except RuntimeError as exc:
            raise HardwareError(f"RealSense {serial} (camera {name}) refused the colour mode {width}x{height} at "
                                f"{fps:g} fps ({exc}); pick a mode the D435i offers") from None
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        dist = np.asarray(list(intr.coeffs)[:5], dtype=np.float64)
        model = str(intr.model).split(".")[-1]
        if model not in ("brown_conrady", "inverse_brown_conrady", "none") and np.any(dist):
            logger.warning("camera %s: distortion model %s is used as OpenCV's plumb bob", name, model)
        self._intrinsics = Intrinsics(K, dist, intr.width, intr.height,
                                      {"name": name, "serial": serial, "model": f"realsense factory ({model})"})
        for _ in range(WARMUP_FRAMES):
            self._frame()
        logger.info("camera %s: RealSense %s streaming %dx%d", name, serial, width, height)

    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    def _frame(self) -> Any:
        try:
            frames = self._pipe.wait_for_frames(self._timeout_ms)
        except RuntimeError as exc:
            raise HardwareError(f"camera {self.name} delivered no frame within {self._timeout_ms} ms ({exc}); "
                                f"check the USB 3 cable") from None
        return frames.get_color_frame()

    def grab(self) -> NDArray[np.uint8]:
        for _ in range(FLUSH_FRAMES):
            self._frame()
        frame = self._frame()
        if not frame:
            raise HardwareError(f"camera {self.name} returned a frame without colour; check the USB 3 cable")
        return np.asanyarray(frame.get_data()).copy()

    def close(self) -> None:
        try:
            self._pipe.stop()
        except RuntimeError:
            logger.debug("camera %s was already stopped", self.name)
