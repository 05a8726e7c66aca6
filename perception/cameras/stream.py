"""The camera stream: a thread per camera, one stereo sync, the end of the stream and back-pressure.

One component serves every consumer of synchronised frames - the runtime (``handover.app``) and
``handover record`` (``perception.cameras.recorder``)::

    camera threads --(bounded queue)--> sync thread: StereoSync + SyncMonitor --> on_stereo(stereo)

Live (``lossless=False``): a camera thread never waits; when the sync thread falls behind, the
oldest queued frame is dropped (counted as unmatched). The first camera that ends - a fault, or the
end of a recording - ends the stream at once.

Lossless (dry runs of recordings, recording to disk): a camera thread waits for room in the queue,
so a recording is read no faster than it is consumed; after each stereo frame the sync thread
waits until ``Backpressure.taken()`` says the consumer took it. The stream ends once every camera
has ended (or one failed) and every frame before the end was handed over and, with
``Backpressure.drained()``, processed.

``on_end(camera, error)`` is called once: ``camera`` is the camera that ended the stream (None:
``on_stereo`` itself failed), ``error`` None for a clean end of a recording.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from core.types import CameraFrame, StereoFrame
from perception.cameras.base import Camera
from perception.cameras.sync import StereoSync
from perception.cameras.sync_health import SyncMonitor
from perception.cameras.thread import CameraThread

log = logging.getLogger(__name__)

QUEUE_FRAMES = 64
# How often blocked waits look at the stop flag, and how often the lossless waits poll the consumer (s).
POLL_S = 0.05
BACKPRESSURE_POLL_S = 0.002


@dataclass(frozen=True)
class Backpressure:
    """What a lossless stream waits for: ``taken()`` after each stereo frame it hands over (the
    consumer has it), ``drained()`` before it reports the end (the consumer finished with all)."""

    taken: Callable[[], bool]
    drained: Callable[[], bool] = lambda: True


@dataclass(frozen=True)
class _Ended:
    """Queued after a camera's last frame in lossless streams."""

    camera: str
    error: BaseException | None


class CameraStream:
    """Synchronised stereo frames from ``cameras`` to ``on_stereo`` (called on the sync thread).

    ``open()`` opens every camera (blocks), ``start()`` starts the threads, ``close()`` stops them
    and closes the cameras; none of them raises except ``open()`` (a camera that cannot open).
    """

    def __init__(self, cameras: Sequence[Camera], *, sync_tolerance_s: float, frame_timeout_s: float,
                 on_stereo: Callable[[StereoFrame], None],
                 on_end: Callable[[str | None, BaseException | None], None],
                 lossless: bool = False, backpressure: Backpressure | None = None,
                 on_sync_change: Callable[[str | None], None] | None = None,
                 queue_frames: int = QUEUE_FRAMES) -> None:
        self.cameras = list(cameras)
        self.lossless = lossless
        self._frame_timeout_s = frame_timeout_s
        self._on_stereo = on_stereo
        self._on_end = on_end
        self._backpressure = backpressure
        self.sync = StereoSync([c.calibration for c in self.cameras], sync_tolerance_s)
        # Views that never pair are reported as such, not as a scene without a hand-object pair.
        self.monitor = SyncMonitor([c.name for c in self.cameras], sync_tolerance_s, on_change=on_sync_change)
        self._queue: queue.Queue[CameraFrame | _Ended] = queue.Queue(maxsize=queue_frames)
        self._drop_lock = threading.Lock()
        self.dropped = 0  # live: frames dropped because the sync thread was behind
        self._stop = threading.Event()
        self._ended_once = threading.Lock()
        self._ended = False
        self._opened: list[Camera] = []
        self._threads: list[CameraThread] = []
        self._sync_thread = threading.Thread(target=self._sync_loop, name="camera-sync", daemon=True)

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open every camera (blocks). On a failure the ones already open are closed, then it raises."""
        for cam in self.cameras:
            try:
                cam.open()
            except BaseException:
                self._close_cameras()
                raise
            self._opened.append(cam)

    def start(self) -> None:
        for cam in self.cameras:
            th = CameraThread(cam, self._put, timeout_s=self._frame_timeout_s, on_end=self._camera_ended)
            th.start()
            self._threads.append(th)
        self._sync_thread.start()

    def stop(self) -> None:
        """Stop the camera threads and the sync thread (a lossless wait ends too). Idempotent."""
        self._stop.set()
        for th in self._threads:
            th.stop()
        if self._sync_thread.is_alive() and self._sync_thread is not threading.current_thread():
            self._sync_thread.join(2.0)

    def close(self) -> None:
        """``stop()``, then close every opened camera. Never raises."""
        self.stop()
        self._close_cameras()

    def _close_cameras(self) -> None:
        for cam in self._opened:
            try:
                cam.close()
            except Exception:
                log.exception("closing %r failed", cam)
        self._opened.clear()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    @property
    def problem(self) -> str | None:
        """The sync monitor's sentence while the views do not pair, else None."""
        return self.monitor.problem

    def stats(self) -> dict[str, Any]:
        return {"stereo_frames": self.sync.paired, "unmatched_frames": self.sync.unmatched + self.dropped,
                "frames_per_camera": {t.camera.name: t.frames for t in self._threads},
                "sync_problem": self.monitor.worst_problem}

    # ------------------------------------------------------------------ camera threads
    def _put(self, frame: CameraFrame) -> None:
        if self.lossless:
            self._put_waiting(frame)
            return
        with self._drop_lock:  # never block a live camera: drop the oldest frame instead
            try:
                self._queue.put_nowait(frame)
            except queue.Full:
                self._queue.get_nowait()
                self._queue.put_nowait(frame)
                self.dropped += 1

    def _put_waiting(self, item: CameraFrame | _Ended) -> None:
        """Wait for room (the back-pressure on a recording); a stop ends the wait."""
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=POLL_S)
                return
            except queue.Full:
                continue

    def _camera_ended(self, name: str, error: BaseException | None) -> None:
        if self._stop.is_set():
            return
        if self.lossless:
            self._put_waiting(_Ended(name, error))  # after the camera's last frame
        else:
            self._finish(name, error)

    def _finish(self, camera: str | None, error: BaseException | None) -> None:
        with self._ended_once:
            if self._ended:
                return
            self._ended = True
        if not self._stop.is_set():
            self._on_end(camera, error)

    # ------------------------------------------------------------------ the sync thread
    def _wait_for(self, condition: Callable[[], bool]) -> None:
        while not self._stop.is_set() and not condition():
            time.sleep(BACKPRESSURE_POLL_S)

    def _sync_loop(self) -> None:
        ended: set[str] = set()
        try:
            while not self._stop.is_set():
                try:
                    item = self._queue.get(timeout=POLL_S)
                except queue.Empty:
                    continue
                if isinstance(item, _Ended):
                    ended.add(item.camera)
                    if item.error is not None or len(ended) == len(self.cameras):
                        if self._backpressure is not None:
                            self._wait_for(self._backpressure.drained)
                        self._finish(item.camera, item.error)
                        return
                    continue
                self.monitor.frame(item)
                stereo = self.sync.push(item)
                if stereo is None:
                    continue
                self.monitor.paired(stereo)
                self._on_stereo(stereo)
                if self.lossless and self._backpressure is not None:
                    self._wait_for(self._backpressure.taken)
        except Exception as exc:  # the consumer (e.g. a recording's writer) failed: the owner reports it
            log.error("the camera stream stopped: %s", exc)
            self._finish(None, exc)
