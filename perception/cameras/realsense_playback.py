"""RealSense recordings played back frame by frame: colour, and recorded depth aligned to colour.

A rosbag2 ``.db3`` (what librealsense 2.59's recorder writes) or a ROS1 ``.bag`` (what 2.58 and
older wrote; 2.59 still plays them) is loaded as a playback device with ``set_real_time(False)``.
The colour sensor and, when the file has one, the depth sensor deliver into one small blocking
queue in file order: a full queue pauses the playback, so no frame is dropped however slow the
reader (``rs.pipeline`` keeps only the newest frames and loses the rest). Each colour frame is
paired with the depth frame stamped within half a frame period of it, and the pair goes through
librealsense's own ``rs.align`` (depth reprojected into the colour camera with the recorded
intrinsics and extrinsics), so the depth handed out is z in metres on the colour pixel grid, as
the live camera gives it. Pacing to the recorded stamps is the shared ``PlaybackTimebase``'s job.
The end of the file is ``EndOfStream``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.errors import InputError
from core.types import CameraCalibration, CameraFrame
from perception.cameras.base import Camera, EndOfStream
from perception.cameras.realsense import POLL_MS, _color_rgb, import_pyrealsense2
from perception.cameras.timebase import PlaybackTimebase

log = logging.getLogger(__name__)

# How long a colour frame waits for its depth frame once nothing else is queued.
PAIR_WAIT_S = 0.2


class _Aligner:
    """Depth aligned to colour by ``rs.align``, for a colour and a depth frame that came apart.

    ``rs.align`` takes a frameset; a processing block makes one from the two frames (it runs in
    the caller's thread, inside ``invoke``).
    """

    def __init__(self, rs: Any, depth_scale_m: float) -> None:
        self._pair: list[Any] = []
        self._out = rs.frame_queue(2)
        self._block = rs.processing_block(self._compose)
        self._block.start(self._out)
        self._align = rs.align(rs.stream.color)
        self._scale = np.float32(depth_scale_m)

    def _compose(self, frame: Any, source: Any) -> None:
        source.frame_ready(source.allocate_composite_frame(self._pair))

    def depth_m(self, color: Any, depth: Any) -> NDArray[np.float32]:
        self._pair = [color, depth]
        self._block.invoke(color)
        frameset = self._out.wait_for_frame(1000).as_frameset()
        aligned = self._align.process(frameset).get_depth_frame()
        self._pair = []
        return np.asanyarray(aligned.get_data()).astype(np.float32) * self._scale


class RealSensePlaybackCamera(Camera):
    """One camera's RealSense recording (``.db3`` or ``.bag``) played back without skipping frames.

    ``depth``: play the recorded depth stream too, aligned to colour (when the file has one).
    """

    QUEUE_FRAMES = 8

    def __init__(self, calibration: CameraCalibration, path: str | Path, *, timebase: PlaybackTimebase | None = None,
                 depth: bool = True) -> None:
        super().__init__(calibration)
        self.path = Path(path)
        self.timebase = timebase or PlaybackTimebase()
        self.want_depth = depth
        self.has_depth = False
        self._rs: Any = None
        self._dev: Any = None
        self._sensors: list[Any] = []
        self._playback: Any = None
        self._aligner: _Aligner | None = None
        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=self.QUEUE_FRAMES)
        self._colours: deque[Any] = deque()
        self._depths: deque[Any] = deque()
        self._half_period_ms = 1000.0 / 60.0
        self._closing = threading.Event()
        self._index = 0
        self._rec_origin: float | None = None
        self._error: str | None = None

    def _check_file(self) -> None:
        p = self.path
        if not p.is_file():
            raise InputError(f"camera {self.name}: recording {p} does not exist")
        if p.stat().st_size == 0:
            raise InputError(f"camera {self.name}: recording {p} is empty")
        if p.suffix.lower() not in (".db3", ".bag"):
            raise InputError(f"camera {self.name}: recording {p} is not a RealSense recording (.db3 or .bag)")

    def open(self) -> None:
        self._check_file()
        rs = self._rs = import_pyrealsense2()
        p = self.path
        try:
            dev = rs.context().load_device(str(p))
            playback = dev.as_playback()
            playback.set_real_time(False)
            found = {kind: [(s, prof) for s in dev.query_sensors() for prof in s.get_stream_profiles()
                            if prof.stream_type() == kind] for kind in (rs.stream.color, rs.stream.depth)}
        except RuntimeError as exc:
            raise InputError(f"camera {self.name}: recording {p} cannot be read, it is corrupt or not a "
                             f"RealSense recording ({exc})") from None
        if not found[rs.stream.color]:
            raise InputError(f"camera {self.name}: recording {p} has no colour stream")
        streams = [("color", *found[rs.stream.color][0])]
        vsp = streams[0][2].as_video_stream_profile()
        c = self.calibration
        if (vsp.width(), vsp.height()) != (c.width, c.height):
            raise InputError(f"camera {self.name}: recording {p} is {vsp.width()}x{vsp.height()} but its "
                             f"calibration is for {c.width}x{c.height}")
        self._half_period_ms = 500.0 / max(1, vsp.fps())
        if self.want_depth and found[rs.stream.depth]:
            d_sensor, d_prof = found[rs.stream.depth][0]
            if d_sensor is streams[0][1]:
                raise InputError(f"camera {self.name}: recording {p} has colour and depth on one sensor, which "
                                 f"playback cannot open twice")
            streams.append(("depth", d_sensor, d_prof))
            try:
                scale = float(d_sensor.as_depth_sensor().get_depth_scale())
            except RuntimeError:
                scale = 0.001
            self._aligner = _Aligner(rs, scale)
            self.has_depth = True
        try:
            for _kind, sensor, prof in streams:
                sensor.open(prof)
            # Playback starts reading the file with the first sensor started: paused, the second
            # one is started before any frame goes by it.
            playback.pause()
            for kind, sensor, _prof in streams:
                sensor.start(self._callback(kind))
                self._sensors.append(sensor)
            playback.resume()
        except RuntimeError as exc:
            self.close()
            raise InputError(f"camera {self.name}: recording {p} cannot be played ({exc})") from None
        self._dev, self._playback = dev, playback

    def _callback(self, kind: str) -> Any:
        def on_frame(frame: Any) -> None:  # the playback thread: keep the frame, wait for room (back-pressure)
            try:
                frame.keep()
            except Exception as exc:  # never raise into librealsense
                self._error = str(exc)
                return
            while not self._closing.is_set():
                try:
                    self._queue.put((kind, frame), timeout=0.1)
                    return
                except queue.Full:
                    continue

        return on_frame

    def _take(self, deadline: float) -> None:
        """Move the next queued frame into ``_colours`` or ``_depths``; raises ``EndOfStream`` at the
        end, ``TimeoutError`` at the deadline."""
        while True:
            if self._error is not None:
                raise InputError(f"camera {self.name}: recording {self.path} cannot be decoded ({self._error})")
            try:
                kind, frame = self._queue.get(timeout=POLL_MS / 1000.0)
                (self._colours if kind == "color" else self._depths).append(frame)
                return
            except queue.Empty:
                pass
            if self._playback.current_status() == self._rs.playback_status.stopped and self._queue.empty():
                raise EndOfStream(f"{self.path}: {self._index} frames")
            if time.monotonic() >= deadline:
                raise TimeoutError(f"camera {self.name}: recording {self.path} delivered no frame within the time-out")

    def _match(self, color: Any) -> Any:
        """The queued depth frame of ``color``'s capture, or None; drops depth frames too old for any colour."""
        t_c = float(color.get_timestamp())
        while self._depths and float(self._depths[0].get_timestamp()) < t_c - self._half_period_ms:
            self._depths.popleft()
        for k, d in enumerate(self._depths):
            if abs(float(d.get_timestamp()) - t_c) <= self._half_period_ms:
                del self._depths[k]
                return d
        return None

    def _next_pair(self, deadline: float) -> tuple[Any, Any]:
        """The next colour frame and the depth frame of its capture (or None).

        The sensors' callbacks need not interleave in file order, so depth frames wait in a short
        list until their colour frame comes, and a colour frame waits (``PAIR_WAIT_S``) until its
        depth frame comes or one two periods later shows it has none.
        """
        while not self._colours:
            self._take(deadline)
        color = self._colours.popleft()
        if not self.has_depth:
            return color, None
        t_c = float(color.get_timestamp())
        pair_deadline = min(deadline, time.monotonic() + PAIR_WAIT_S)
        while True:
            depth = self._match(color)
            # The depth stream can lag the colour one by a few frames, but not run ahead of it by
            # more than two periods while this capture's depth frame is still to come.
            if depth is not None or any(float(d.get_timestamp()) > t_c + 4 * self._half_period_ms for d in self._depths):
                return color, depth
            try:
                self._take(pair_deadline)
            except (EndOfStream, TimeoutError):
                return color, None

    def read(self, timeout_s: float) -> CameraFrame:
        if not self._sensors:
            raise InputError(f"camera {self.name}: read before open")
        try:
            color, depth = self._next_pair(time.monotonic() + timeout_s)
        except TimeoutError:
            raise TimeoutError(f"camera {self.name}: recording {self.path} delivered no frame for {timeout_s:.1f} s") from None
        try:
            image = _color_rgb(self._rs, color)
            depth_m = None if depth is None or self._aligner is None else self._aligner.depth_m(color, depth)
        except RuntimeError as exc:
            raise InputError(f"camera {self.name}: recording {self.path} cannot be decoded ({exc})") from None
        t_s = self.timebase.stamp(self._recorded_s(float(color.get_timestamp()), color.get_frame_timestamp_domain().name))
        self.timebase.wait(t_s)
        frame = CameraFrame(camera=self.name, index=self._index, t_s=t_s, image=image, depth_m=depth_m)
        self._index += 1
        return frame

    def _recorded_s(self, stamp_ms: float, domain: str) -> float:
        """Recorded time: host-clock stamps are shared by the views; a hardware counter starts at our first frame."""
        stamp_s = stamp_ms / 1000.0
        if domain in ("global_time", "system_time"):
            return stamp_s
        if self._rec_origin is None:
            self._rec_origin = stamp_s
        return stamp_s - self._rec_origin

    def close(self) -> None:
        self._closing.set()
        self._colours.clear()
        self._depths.clear()
        while True:  # release the kept frames, so the playback thread is not blocked on a full queue
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        for sensor in self._sensors:
            for step in (sensor.stop, sensor.close):
                try:
                    step()
                except RuntimeError:
                    pass
        self._sensors = []
        self._dev = None
