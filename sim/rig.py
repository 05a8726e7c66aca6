"""The simulated cameras as one synchronised rig: every view is exposed at the same instant.

Two D435i on a sync cable (one master, one slave, ``inter_cam_sync_mode`` 1 and 2) start each
exposure together, so their frames pair exactly. The MuJoCo cameras did not: each free-ran on its
own thread, and on a busy 2-core machine at 10 fps their capture instants rarely fell within
``cameras.sync_tolerance_s`` of each other (1 stereo pair from 99 frames per camera was seen).

``MujocoRig`` owns one shutter thread and one render thread per view. The shutter waits until
every view has rendered the last exposure (a trigger no sensor is ready for would only drop
frames on one side), paces itself to the rig's frame rate, and copies every view's scene and the
ground truth under one hold of the world lock: one instant for all views. Each render thread
draws its own copy in parallel with the others and hands the frame to its ``RigCamera``, the
``Camera`` the runtime's camera thread reads. A slot the rig could not keep (rendering took longer
than a period) is skipped by every view at once, so the views never drift apart.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from core.errors import HardwareError
from core.types import CameraCalibration, CameraFrame
from perception.cameras.base import Camera
from sim.backends import SegmentationRenderer, frame_from_render
from sim.world import Truth, World

log = logging.getLogger(__name__)

# Each view keeps at most this many rendered frames its reader has not taken (the oldest go first).
VIEW_QUEUE_FRAMES = 2
# How often the rig's waits look at the stop flag (s).
POLL_S = 0.05
# The first frame waits at least this long (s): each view makes its GL context then, which on a
# busy machine took longer than cameras.frame_timeout_s (a RealSense pipeline, too, takes a while
# to start streaming).
START_TIMEOUT_S = 15.0


class RigCamera(Camera):
    """One view of a ``MujocoRig``. ``read`` blocks until the rig's next exposure of this view."""

    def __init__(self, rig: "MujocoRig", calibration: CameraCalibration) -> None:
        super().__init__(calibration)
        self.rig = rig
        self._frames: queue.Queue[CameraFrame] = queue.Queue(maxsize=VIEW_QUEUE_FRAMES)
        self.dropped = 0  # frames rendered but replaced before the reader took them
        self.render_s: list[float] = []
        self._started = False

    def open(self) -> None:
        self.rig.open(self)

    def read(self, timeout_s: float) -> CameraFrame:
        """The next frame of this view. Raises ``TimeoutError`` after ``timeout_s`` without one and
        ``HardwareError`` when the rig has failed."""
        if not self._started:
            timeout_s = max(timeout_s, START_TIMEOUT_S)
        t_end = time.monotonic() + timeout_s
        while True:
            if self.rig.error is not None:
                raise HardwareError(f"the simulated camera rig failed: {self.rig.error}")
            left = t_end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{self!r}: no frame within {timeout_s} s")
            try:
                frame = self._frames.get(timeout=min(POLL_S, left))
            except queue.Empty:
                continue
            self._started = True
            return frame

    def deliver(self, frame: CameraFrame, render_s: float) -> None:
        """Called on the view's render thread: keep the newest frames, drop the oldest."""
        self.render_s.append(render_s)
        if len(self.render_s) > 1000:
            del self.render_s[:500]
        while True:
            try:
                self._frames.put_nowait(frame)
                return
            except queue.Full:
                try:
                    self._frames.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def close(self) -> None:
        self.rig.release(self)

    def mean_render_ms(self) -> float:
        return float(np.mean(self.render_s) * 1e3) if self.render_s else math.nan


class MujocoRig:
    """Every view of the MuJoCo cell exposed at one instant at ``fps`` on the wall clock.

    The threads start with the first ``RigCamera.open()`` and stop when the last view is closed
    (or with ``close()``); each view's GL context is made, used and freed on its own thread.
    """

    def __init__(self, world: World, calibrations: Sequence[CameraCalibration], fps: float, *,
                 render_rgb: bool = True, render_depth: bool = True, mask_min_pixels: int = 30,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if not calibrations:
            raise ValueError("a camera rig needs at least one view")
        self.world = world
        self.fps = fps
        self._period_s = 1.0 / fps
        self._clock = clock
        self._render_rgb = render_rgb
        self._render_depth = render_depth
        self._min_px = mask_min_pixels
        self.cameras = [RigCamera(self, c) for c in calibrations]
        self._grey = [np.full((c.height, c.width, 3), 127, np.uint8) for c in calibrations]
        self._cond = threading.Condition()
        self._renderers: list[SegmentationRenderer | None] = [None] * len(calibrations)
        self._shot = 0  # exposures taken; exposure k's ground truth is self._truth while k is the newest
        self._truth: Truth | None = None
        self._rendered = [0] * len(calibrations)  # the newest exposure each view has rendered
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._open: set[int] = set()
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self.skipped_slots = 0  # frame slots every view skipped because rendering ran late

    # ------------------------------------------------------------------ lifecycle
    def open(self, camera: RigCamera) -> None:
        with self._lock:
            self._open.add(id(camera))
            if self._threads:
                return
            self.world.start()
            self._threads = [threading.Thread(target=self._render_loop, args=(i,), name=f"rig-{c.name}", daemon=True)
                             for i, c in enumerate(self.cameras)]
            self._threads.append(threading.Thread(target=self._shutter_loop, name="rig-shutter", daemon=True))
            for th in self._threads:
                th.start()

    def release(self, camera: RigCamera) -> None:
        with self._lock:
            self._open.discard(id(camera))
            last = not self._open
        if last:
            self.close()

    def close(self, join_timeout_s: float = 2.0) -> None:
        """Stop the rig's threads (idempotent). Never raises."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(join_timeout_s)

    # ------------------------------------------------------------------ threads
    def _fail(self, exc: BaseException) -> None:
        if self.error is None:
            self.error = exc
            log.error("the simulated camera rig stopped: %s", exc)
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def _all_rendered(self) -> bool:
        return all(r is not None for r in self._renderers) and all(k == self._shot for k in self._rendered)

    def _shutter_loop(self) -> None:
        try:
            next_s = self._clock()
            while not self._stop.is_set():
                with self._cond:
                    # The next exposure waits for every view to be ready: a synchronised rig
                    # triggers all sensors or none.
                    if not self._cond.wait_for(lambda: self._stop.is_set() or self._all_rendered(), timeout=POLL_S):
                        continue
                if self._stop.is_set():
                    return
                delay = next_s - self._clock()
                if delay > 0 and self._stop.wait(delay):
                    return
                now = self._clock()
                next_s += self._period_s
                if next_s < now - self._period_s:  # rendering fell behind: every view skips the slots
                    self.skipped_slots += int((now - next_s) / self._period_s)
                    next_s = now + self._period_s
                with self.world.lock:
                    for r in self._renderers:
                        assert r is not None
                        r.capture_scene_locked()
                    truth = self.world.truth_locked()
                with self._cond:
                    self._truth = truth
                    self._shot += 1
                    self._cond.notify_all()
        except Exception as exc:  # the cameras' readers report it
            self._fail(exc)

    def _render_loop(self, i: int) -> None:
        cam = self.cameras[i]
        renderer: SegmentationRenderer | None = None
        try:
            renderer = SegmentationRenderer(self.world, cam.calibration, rgb=self._render_rgb,
                                            depth=self._render_depth)
            with self._cond:
                self._renderers[i] = renderer
                self._cond.notify_all()
            while not self._stop.is_set():
                with self._cond:
                    if not self._cond.wait_for(lambda: self._stop.is_set() or self._shot > self._rendered[i],
                                               timeout=POLL_S):
                        continue
                    shot, truth = self._shot, self._truth
                if self._stop.is_set() or truth is None:
                    break
                t0 = time.perf_counter()
                rgb, labels, depth = renderer.render()
                render_s = time.perf_counter() - t0
                cam.deliver(frame_from_render(cam.name, shot - 1, truth, rgb, labels, depth, self._min_px,
                                              self._grey[i]), render_s)
                with self._cond:
                    self._rendered[i] = shot
                    self._cond.notify_all()
        except Exception as exc:
            self._fail(exc)
        finally:
            if renderer is not None:
                renderer.close()  # on the thread that made its GL context

    def stats(self) -> dict[str, float]:
        """Exposures taken, slots skipped, frames dropped by slow readers."""
        return {"exposures": float(self._shot), "skipped_slots": float(self.skipped_slots),
                "dropped_frames": float(sum(c.dropped for c in self.cameras))}
