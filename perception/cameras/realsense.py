"""Intel RealSense cameras through pyrealsense2: live D435i by serial, and recordings played back.

Live (``RealSenseCamera``): colour (RGB8) at the configured size and rate, optionally depth aligned
to colour; stamps are the frames' hardware/global-time stamps mapped onto the process clock
(``TimestampMapper``). A read that finds the device gone (a USB drop) restarts the pipeline when
the serial comes back, with bounded retries (``reconnect_attempts`` x ``reconnect_wait_s``), and
raises ``HardwareError`` after that.

Recordings (``RealSensePlaybackCamera``, in ``realsense_playback``): ``.db3`` and ``.bag`` files.

pyrealsense2 is imported only when one of these classes is opened.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from core.errors import HardwareError, InputError, NotAvailableError
from core.types import CameraCalibration, CameraFrame
from perception.cameras.base import Camera
from perception.cameras.timebase import TimestampMapper

log = logging.getLogger(__name__)

POLL_MS = 100  # wait granularity, so that the end of a recording or a dropped device is noticed


def import_pyrealsense2() -> Any:
    """pyrealsense2, or a ``NotAvailableError`` that says how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        hint = (" (it needs Debian's libusb-1.0-0: sudo apt-get install libusb-1.0-0)"
                if "libusb" in str(exc) else " (pip install pyrealsense2, or make test to set up .venv)")
        raise NotAvailableError(f"the RealSense backend needs pyrealsense2, which cannot be imported: {exc}{hint}") from None
    return rs


def connected_serials() -> list[str]:
    """Serial numbers of the RealSense devices on USB now."""
    rs = import_pyrealsense2()
    out = []
    for dev in rs.context().query_devices():
        try:
            out.append(dev.get_info(rs.camera_info.serial_number))
        except RuntimeError:  # a device that is just going away
            continue
    return out


@dataclass(frozen=True)
class RawFrames:
    """One capture of one device: RGB colour, depth in metres aligned to colour (or None), its stamp."""

    color: NDArray[np.uint8]
    depth_m: NDArray[np.float32] | None
    stamp_ms: float
    domain: str  # "hardware_clock", "global_time" or "system_time"
    number: int


class LiveDevice(Protocol):
    """What ``RealSenseCamera`` needs of a device (the pyrealsense2 pipeline, or a test's fake)."""

    def connected(self) -> bool: ...
    def start(self) -> None: ...
    def wait(self, timeout_s: float) -> RawFrames | None: ...
    def stop(self) -> None: ...


def _color_rgb(rs: Any, frame: Any) -> NDArray[np.uint8]:
    arr = np.asanyarray(frame.get_data())
    fmt = frame.get_profile().format()
    if fmt == rs.format.rgb8:
        return arr.copy()
    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(arr[..., ::-1])
    if fmt == rs.format.rgba8:
        return np.ascontiguousarray(arr[..., :3])
    if fmt == rs.format.bgra8:
        return np.ascontiguousarray(arr[..., 2::-1])
    raise InputError(f"colour format {fmt} is not supported (use rgb8 or bgr8)")


def _depth_scale(device: Any) -> float:
    try:
        return float(device.first_depth_sensor().get_depth_scale())
    except RuntimeError:
        return 0.001


class _PipelineDevice:
    """A live D435i behind ``rs.pipeline``: colour RGB8, optional depth aligned to colour."""

    def __init__(self, serial: str, width: int, height: int, fps: float, depth: bool) -> None:
        self.rs = import_pyrealsense2()
        self.serial, self.width, self.height, self.fps, self.depth = serial, width, height, int(round(fps)), depth
        self._pipe: Any = None
        self._align: Any = None
        self._scale = 0.001

    def connected(self) -> bool:
        return self.serial in connected_serials()

    def start(self) -> None:
        rs = self.rs
        cfg = rs.config()
        cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        if self.depth:
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            raise HardwareError(f"RealSense {self.serial}: cannot start colour {self.width}x{self.height} at "
                                f"{self.fps} fps{' with depth' if self.depth else ''} ({exc})") from None
        dev = profile.get_device()
        for sensor in dev.query_sensors():  # host-clock stamps for every stream, when supported
            if sensor.supports(rs.option.global_time_enabled):
                try:
                    sensor.set_option(rs.option.global_time_enabled, 1)
                except RuntimeError as exc:  # read-only on some firmware: hardware stamps are mapped instead
                    log.info("RealSense %s: global time stays off (%s)", self.serial, exc)
        self._scale = _depth_scale(dev) if self.depth else 0.001
        self._align = rs.align(rs.stream.color) if self.depth else None
        self._last_number = -1
        self._pipe = pipe

    def wait(self, timeout_s: float) -> RawFrames | None:
        """The next colour frame (with the depth frame of the same capture, aligned), or None when
        none came within ``timeout_s``. Raises ``RuntimeError`` as librealsense does for a lost device.

        The pipeline's syncer hands out a frameset whenever either stream delivers, so one colour
        frame can come twice, first beside the previous capture's depth: a colour frame is given
        once, with a depth frame stamped within half a frame period of it, else without depth.
        """
        deadline = time.monotonic() + timeout_s
        held: RawFrames | None = None
        while True:
            left_ms = int((deadline - time.monotonic()) * 1000)
            if left_ms <= 0:
                return held
            ok, frames = self._pipe.try_wait_for_frames(max(1, left_ms if held is None else min(left_ms, self._pair_wait_ms())))
            if not ok:
                return held
            color = frames.get_color_frame()
            if not color:
                continue
            number = int(color.get_frame_number())
            if number == self._last_number and held is None:
                continue  # this colour frame was given already
            if held is not None and number != held.number:
                return held  # a new capture came first: its predecessor goes without depth (rare)
            depth_m, paired = None, not self.depth
            if self.depth:
                d = frames.get_depth_frame()
                if d and abs(float(d.get_timestamp()) - float(color.get_timestamp())) <= 500.0 / self.fps:
                    aligned = self._align.process(frames).get_depth_frame()
                    depth_m = np.asanyarray(aligned.get_data()).astype(np.float32) * np.float32(self._scale)
                    paired = True
            raw = RawFrames(_color_rgb(self.rs, color), depth_m, float(color.get_timestamp()),
                            color.get_frame_timestamp_domain().name, number)
            self._last_number = number
            if paired:
                return raw
            held = raw  # wait a moment for this capture's depth frame

    def _pair_wait_ms(self) -> int:
        return max(1, int(1000.0 / self.fps))

    def stop(self) -> None:
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError:
                pass
            self._pipe = None


class RealSenseCamera(Camera):
    """A live RealSense camera, chosen by serial number. ``read`` blocks (the camera's thread)."""

    def __init__(self, calibration: CameraCalibration, serial: str, *, fps: float = 30.0, depth: bool = False,
                 clock: Callable[[], float] = time.monotonic, reconnect_attempts: int = 5,
                 reconnect_wait_s: float = 1.0, device: LiveDevice | None = None) -> None:
        super().__init__(calibration)
        if not serial:
            raise InputError(f"camera {calibration.name}: cameras.views[].serial is required for cameras.type "
                             f"realsense (connected: {', '.join(_safe_serials()) or 'none'})")
        self.serial = serial
        self.fps = fps
        self.depth = depth
        self._clock = clock
        self._mapper = TimestampMapper(clock)
        self._attempts = reconnect_attempts
        self._wait_s = reconnect_wait_s
        self._device = device
        self._index = 0
        self._open = False
        self.reconnects = 0

    def _dev(self) -> LiveDevice:
        if self._device is None:
            c = self.calibration
            self._device = _PipelineDevice(self.serial, c.width, c.height, self.fps, self.depth)
        return self._device

    def open(self) -> None:
        dev = self._dev()
        if not dev.connected():
            raise HardwareError(f"camera {self.name}: RealSense {self.serial} is not connected (connected: "
                                f"{', '.join(_safe_serials()) or 'none'}); check the USB 3 cable and cameras.views[].serial")
        dev.start()
        self._open = True
        log.info("camera %s: RealSense %s streaming %dx%d at %.0f fps%s", self.name, self.serial,
                 self.calibration.width, self.calibration.height, self.fps, " + depth" if self.depth else "")

    def read(self, timeout_s: float) -> CameraFrame:
        if not self._open:
            raise HardwareError(f"camera {self.name}: read before open")
        dev = self._dev()
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                raw = dev.wait(max(0.01, min(POLL_MS / 1000.0, deadline - time.monotonic())))
            except RuntimeError as exc:  # librealsense reports a dropped device this way
                log.warning("camera %s: %s", self.name, exc)
                raw = None
                self._reconnect()
                deadline = time.monotonic() + timeout_s
                continue
            if raw is not None:
                break
            if not dev.connected():
                self._reconnect()
                deadline = time.monotonic() + timeout_s
                continue
            if time.monotonic() >= deadline:
                raise TimeoutError(f"camera {self.name}: RealSense {self.serial} delivered no frame for {timeout_s:.1f} s")
        c = self.calibration
        if raw.color.shape[:2] != (c.height, c.width):
            raise InputError(f"camera {self.name}: frames are {raw.color.shape[1]}x{raw.color.shape[0]} but the "
                             f"calibration is for {c.width}x{c.height}")
        frame = CameraFrame(camera=self.name, index=self._index, t_s=self._mapper.map(raw.stamp_ms, raw.domain),
                            image=raw.color, depth_m=raw.depth_m)
        self._index += 1
        return frame

    def _reconnect(self) -> None:
        """Restart the pipeline once the device is back; ``HardwareError`` after the bounded retries."""
        dev = self._dev()
        dev.stop()
        log.warning("camera %s: RealSense %s dropped; reconnecting (%d attempts, %.1f s apart)", self.name,
                    self.serial, self._attempts, self._wait_s)
        for attempt in range(1, self._attempts + 1):
            time.sleep(self._wait_s)
            if not dev.connected():
                continue
            try:
                dev.start()
            except (HardwareError, RuntimeError) as exc:
                log.warning("camera %s: reconnect attempt %d failed: %s", self.name, attempt, exc)
                continue
            self._mapper.reset()
            self.reconnects += 1
            log.warning("camera %s: RealSense %s reconnected (attempt %d)", self.name, self.serial, attempt)
            return
        self._open = False
        raise HardwareError(f"camera {self.name}: RealSense {self.serial} was disconnected and did not come back "
                            f"within {self._attempts} attempts ({self._attempts * self._wait_s:.0f} s); check its USB cable")

    def close(self) -> None:
        if self._device is not None:
            try:
                self._device.stop()
            except Exception:  # close never raises
                log.debug("camera %s: stop failed", self.name, exc_info=True)
        self._open = False


def _safe_serials() -> list[str]:
    try:
        return connected_serials()
    except Exception:
        return []

