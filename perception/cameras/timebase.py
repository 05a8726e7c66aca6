"""Capture timestamps onto the process clock: live hardware stamps and recorded ones.

Live cameras: a stamp in librealsense's ``global_time`` or ``system_time`` domain is host wall time
(ms), converted with the current wall-minus-monotonic offset. A ``hardware_clock`` stamp (the
camera's own counter) is mapped through the lower envelope of the arrival-minus-capture offsets in
a sliding window, drift included (``TimestampMapper``); a jump of the camera clock restarts it.

Recordings: every camera of one recording shares a ``PlaybackTimebase``; the first frame read by
any of them defines the origin, so the views keep their recorded relative timing (what stereo sync
pairs on) while the stamps land on the process clock. With ``speed > 0`` ``wait`` paces playback
so that frames come no earlier than their stamps (``speed`` 1: real time); with 0 they come as fast
as they are read. With ``ordered``, cameras that ``join`` it also hand their frames over in recorded
time order (``turn``): a camera waits until no other one still has an earlier frame to give. Camera
threads read at their own pace, so without it a 30 fps view races ahead of a 10 fps one and stereo
sync sees a frame long after its partner was dropped; in order, every frame meets its partner.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

log = logging.getLogger(__name__)


class TimestampMapper:
    """Maps one live camera's frame stamps (ms, any librealsense domain) onto ``clock`` seconds.

    A ``hardware_clock`` stamp h is mapped to ``h + offset(h)``, the offset being the lower envelope
    of the arrival-minus-stamp offsets in the window: a line fitted through the smallest offset of
    each sixth of the window (its slope is the camera clock's drift against ours, some 10-200 ppm),
    lowered until no sample lies under it. Arrival latency only ever adds, so the envelope tracks
    capture time plus the smallest latency seen (the same for every camera of one model), not the
    jitter. A stamp that goes backwards or would map later than its own arrival is a clock jump
    (a device reset): the window starts afresh. Mapped times never go backwards.
    """

    SEGMENTS = 6  # the window's lower envelope is sampled in this many pieces for the drift
    MIN_SEGMENT = 8  # samples per piece before the drift is estimated
    SLOPE_EVERY = 10
    MAX_DRIFT = 1e-3  # a slope beyond 1000 ppm is noise, not drift

    def __init__(self, clock: Callable[[], float] = time.monotonic, window: int = 300,
                 wall: Callable[[], float] = time.time, jump_s: float = 0.05) -> None:
        self._clock = clock
        self._wall = wall
        self._jump_s = jump_s
        self._stamps: deque[float] = deque(maxlen=window)  # camera clock, s
        self._offsets: deque[float] = deque(maxlen=window)  # arrival - stamp, s
        self._last_mapped = -math.inf
        self._slope = 0.0
        self._since_slope = 0
        self.jumps = 0

    def reset(self) -> None:
        """Forget the hardware-clock offset (the device restarted its counter, e.g. after a reconnect)."""
        self._stamps.clear()
        self._offsets.clear()
        self._slope = 0.0
        self._since_slope = 0

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.fromiter(self._stamps, np.float64), np.fromiter(self._offsets, np.float64)

    def _fit_slope(self, h: np.ndarray, o: np.ndarray) -> None:
        """The drift: a line through the minimum of each segment of the window (refreshed every
        ``SLOPE_EVERY`` frames; drift changes over minutes, not frames)."""
        seg = h.size // self.SEGMENTS
        if seg < self.MIN_SEGMENT:
            self._slope = 0.0
            return
        idx = [k * seg + int(np.argmin(o[k * seg:(k + 1) * seg])) for k in range(self.SEGMENTS)]
        hs = h[idx] - h[idx].mean()
        den = float(np.dot(hs, hs))
        if den > 0:
            self._slope = float(np.clip(np.dot(hs, o[idx]) / den, -self.MAX_DRIFT, self.MAX_DRIFT))

    def _offset_at(self, h_s: float, h: np.ndarray, o: np.ndarray) -> float:
        return float(np.min(o + self._slope * (h_s - h)))

    def map(self, stamp_ms: float, domain: str) -> float:
        now = self._clock()
        stamp_s = stamp_ms / 1000.0
        if domain in ("global_time", "system_time"):
            mapped = stamp_s - (self._wall() - now)
        else:
            if self._stamps:
                h, o = self._arrays()
                if stamp_s <= h[-1] or stamp_s + self._offset_at(stamp_s, h, o) > now + self._jump_s:
                    log.warning("camera clock jumped (%.3f s after %.3f s); re-estimating its offset", stamp_s, h[-1])
                    self.reset()
                    self.jumps += 1
            self._stamps.append(stamp_s)
            self._offsets.append(now - stamp_s)
            h, o = self._arrays()
            self._since_slope += 1
            if self._since_slope >= self.SLOPE_EVERY:
                self._fit_slope(h, o)
                self._since_slope = 0
            mapped = stamp_s + self._offset_at(stamp_s, h, o)
        # A newly found smaller latency lowers the offset; never let that reorder frames.
        mapped = max(mapped, self._last_mapped + 1e-6)
        self._last_mapped = mapped
        return mapped


MAX_GAP_S = 1.0
# The longest a camera waits for its turn (a partner that stopped reading must not stall it).
MAX_TURN_WAIT_S = 0.5


class PlaybackTimebase:
    """A shared origin for the cameras of one recording (thread-safe: each camera has a thread)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, speed: float = 1.0, *,
                 ordered: bool = False) -> None:
        if speed < 0:
            raise ValueError("speed must be >= 0")
        self._clock = clock
        self.speed = speed
        self.ordered = ordered
        self._lock = threading.Lock()
        self._origin: tuple[float, float] | None = None  # (recorded s, clock s)
        self._turns = threading.Condition()
        self._next_s: dict[str, float | None] = {}  # each joined camera's next frame (None: not known yet)

    def join(self, name: str) -> None:
        """``name`` takes part in the ordering (from when it is opened until it ends or closes)."""
        if self.ordered:
            with self._turns:
                self._next_s[name] = None

    def leave(self, name: str) -> None:
        """``name`` has no more frames (end of the recording, or closed): nobody waits for it."""
        with self._turns:
            self._next_s.pop(name, None)
            self._turns.notify_all()

    def turn(self, name: str, recorded_s: float) -> None:
        """Block until ``name``'s next frame, at ``recorded_s``, is the earliest one waiting (ties
        go together), or ``MAX_TURN_WAIT_S`` at most. A no-op unless ordered and joined."""
        with self._turns:
            if name not in self._next_s:
                return
            self._next_s[name] = recorded_s
            self._turns.notify_all()
            deadline = time.monotonic() + MAX_TURN_WAIT_S

            def mine() -> bool:
                return all(t is not None and t >= recorded_s for n, t in self._next_s.items() if n != name)

            while not mine():
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._turns.wait(left)

    def stamp(self, recorded_s: float) -> float:
        """The clock time of a frame recorded at ``recorded_s`` (seconds on the recording's clock)."""
        with self._lock:
            if self._origin is None:
                self._origin = (recorded_s, self._clock())
            rec0, clk0 = self._origin
        scale = 1.0 / self.speed if self.speed > 0 else 1.0
        return clk0 + (recorded_s - rec0) * scale

    def wait(self, t_s: float) -> None:
        """Sleep until ``t_s`` (paced playback); a gap in the recording longer than ``MAX_GAP_S`` is
        shortened to it, so that a stopping camera thread is never stuck in a sleep."""
        if self.speed <= 0:
            return
        delay = t_s - self._clock()
        if delay > 0:
            time.sleep(min(delay, MAX_GAP_S))
