"""Capture timestamps onto the process clock: live hardware stamps and recorded ones.

Live cameras: a stamp in librealsense's ``global_time`` or ``system_time`` domain is host wall time
(ms), converted with the current wall-minus-monotonic offset. A ``hardware_clock`` stamp (the
camera's own counter) is mapped with the smallest arrival-minus-capture offset seen in a sliding
window (the minimum latency is the best estimate of the clock offset, and the window follows
drift).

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

import threading
import time
from collections import deque
from collections.abc import Callable


class TimestampMapper:
    """Maps one live camera's frame stamps (ms, any librealsense domain) onto ``clock`` seconds."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, window: int = 300,
                 wall: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._wall = wall
        self._offsets: deque[float] = deque(maxlen=window)

    def reset(self) -> None:
        """Forget the hardware-clock offset (the device restarted its counter, e.g. after a reconnect)."""
        self._offsets.clear()

    def map(self, stamp_ms: float, domain: str) -> float:
        now = self._clock()
        if domain in ("global_time", "system_time"):
            return stamp_ms / 1000.0 - (self._wall() - now)
        self._offsets.append(now - stamp_ms / 1000.0)
        return stamp_ms / 1000.0 + min(self._offsets)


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
