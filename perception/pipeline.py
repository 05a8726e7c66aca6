"""The perception chain's interface and its worker thread.

The worker waits for the newest stereo frame, runs the chain on it and publishes the resulting
``HandoverTarget`` stamped with the frame's capture time. It never blocks the event loop or the
control thread, and a frame that arrives while it is busy simply replaces the one waiting.
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np

from core.latest import Latest
from core.types import HandoverTarget, Mat4, Points, StereoFrame

log = logging.getLogger(__name__)


def _expected(exc: BaseException) -> bool:
    """A device fault (the gripper the scripted chain reads, a camera) is not a bug: no traceback."""
    from core.errors import HardwareError, InputError

    return isinstance(exc, (HardwareError, InputError))


class Perceiver(ABC):
    """Turns a stereo frame into a handover target (or an invalid target that says why)."""

    @abstractmethod
    def process(self, frame: StereoFrame, T_base_tcp: Mat4) -> HandoverTarget:
        """Run the chain on one frame. ``T_base_tcp`` is the current gripper pose (grasp selection)."""

    def reset(self) -> None:
        """Forget tracked state (kept reconstruction, selected grasp): a new handover starts."""


class PerceptionWorker:
    """One thread running a ``Perceiver`` on the newest frame from ``frames``.

    Exceptions inside the chain end the worker with ``error`` set; the owner reports it.
    ``on_result(frame, target)`` runs on this thread after each result is published (overlays,
    video); it must be quick and must not raise. ``on_error(exc)`` runs on this thread when the
    chain raises, so the owner can stop at once instead of finding out at its next poll.

    ``hand_points(points_base, stamp_s)`` (the arm's hand zone) gets the hand points of every
    result that has them, whatever the state machine is doing: the zone must know where the hand
    is while the arm retracts, delivers and goes home too. A result without them (no hand seen)
    sends nothing, so the last points age in the arm and slow it (never clear it).
    """

    def __init__(self, perceiver: Perceiver, frames: Latest[StereoFrame], targets: Latest[HandoverTarget],
                 tcp_pose: Callable[[], Mat4], *, clock: Callable[[], float] = time.monotonic,
                 on_result: Callable[[StereoFrame, HandoverTarget], None] | None = None,
                 on_error: Callable[[BaseException], None] | None = None,
                 hand_points: Callable[[Points, float], None] | None = None) -> None:
        self.perceiver = perceiver
        self._on_result = on_result
        self._on_error = on_error
        self._hand_points = hand_points
        self._frames = frames
        self._targets = targets
        self._tcp_pose = tcp_pose
        self._clock = clock
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.latencies_s: list[float] = []
        self.processed = 0
        self.taken_seq = 0  # the newest frame taken for processing (the lossless hand-off waits on it)
        self.taken_count = 0
        self._thread = threading.Thread(target=self._run, name="perception", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        seq = 0
        try:
            while not self._stop.is_set():
                item = self._frames.wait_newer(seq, timeout_s=0.2)
                if item is None:
                    if self._frames.closed:
                        return
                    continue
                seq = item.seq
                self.taken_seq = seq
                self.taken_count += 1
                t0 = self._clock()
                target = self.perceiver.process(item.value, self._tcp_pose())
                self.latencies_s.append(self._clock() - t0)
                self.processed += 1
                if self._hand_points is not None and target.hand_points_base is not None \
                        and len(target.hand_points_base):
                    self._hand_points(target.hand_points_base, target.t_s)
                self._targets.put(target, target.t_s)
                if self._on_result is not None:
                    self._on_result(item.value, target)
        except Exception as exc:  # reported by the owner; perception must not die silently
            self.error = exc
            log.error("the perception worker stopped: %s", exc, exc_info=not _expected(exc))
            if self._on_error is not None:
                self._on_error(exc)

    def stats(self) -> dict[str, float]:
        lat = np.asarray(self.latencies_s[-10000:]) * 1000.0
        if lat.size == 0:
            return {"frames": 0}
        return {"frames": self.processed, "latency_p50_ms": float(np.percentile(lat, 50)),
                "latency_p95_ms": float(np.percentile(lat, 95)), "latency_max_ms": float(lat.max())}

    def stop(self, join_timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(join_timeout_s)
