"""A thread per camera: blocking SDK reads never run on the event loop."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from perception.cameras.base import Camera, EndOfStream
from core.types import CameraFrame

log = logging.getLogger(__name__)


class CameraThread:
    """Reads frames from one camera and hands each to ``on_frame`` (which must not block).

    ``on_frame`` runs on this thread; pass ``loop.call_soon_threadsafe``-based callbacks to reach the
    event loop. A read error ends the thread and is kept in ``error`` for the owner to report.
    """

    def __init__(self, camera: Camera, on_frame: Callable[[CameraFrame], None], *, timeout_s: float,
                 on_end: Callable[[str, BaseException | None], None]) -> None:
        self.camera = camera
        self._on_frame = on_frame
        self._on_end = on_end
        self._timeout_s = timeout_s
        self._stop = threading.Event()
        self.frames = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"camera-{camera.name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        reason: BaseException | None = None
        try:
            while not self._stop.is_set():
                frame = self.camera.read(self._timeout_s)
                self.frames += 1
                self._on_frame(frame)
        except EndOfStream:
            log.info("%r: end of the recording after %d frames", self.camera, self.frames)
        except TimeoutError:
            reason = TimeoutError(f"camera {self.camera.name} delivered no frame for {self._timeout_s:.1f} s")
        except Exception as exc:  # the owner reports it; a camera thread must never die silently
            reason = exc
        if reason is not None and not self._stop.is_set():
            self.error = reason
            log.error("%r stopped: %s", self.camera, reason)
        self._on_end(self.camera.name, None if self._stop.is_set() else reason)

    def stop(self, join_timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(join_timeout_s)
