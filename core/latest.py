"""Latest-value hand-offs between threads and the event loop.

Every stage passes on only its newest result with the time of the information behind it; a
consumer asks for a value no older than its maximum age and gets ``None`` otherwise, so a stale
result can never be acted on by accident.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Stamped(Generic[T]):
    value: T
    t_s: float  # time of the information (capture time), not of the hand-off
    seq: int


class Latest(Generic[T]):
    """A thread-safe slot holding the newest value. ``put`` never blocks for longer than a lock."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._cond = threading.Condition()
        self._item: Stamped[T] | None = None
        self._seq = 0
        self._closed = False
        self._read_seq = 0
        self.dropped = 0  # values overwritten before anyone read them

    def put(self, value: T, t_s: float) -> None:
        with self._cond:
            if self._item is not None and self._item.seq > self._read_seq:
                self.dropped += 1
            self._seq += 1
            self._item = Stamped(value, t_s, self._seq)
            self._cond.notify_all()

    def get(self) -> Stamped[T] | None:
        with self._cond:
            if self._item is not None:
                self._read_seq = self._item.seq
            return self._item

    def get_fresh(self, now_s: float, max_age_s: float) -> Stamped[T] | None:
        """The newest value if it is no older than ``max_age_s`` at ``now_s``, else ``None``."""
        item = self.get()
        if item is None or now_s - item.t_s > max_age_s:
            return None
        return item

    def wait_newer(self, seq: int, timeout_s: float) -> Stamped[T] | None:
        """Block (a thread, never the event loop) until a value newer than ``seq`` or time-out/close."""
        with self._cond:
            self._cond.wait_for(lambda: self._closed or (self._item is not None and self._item.seq > seq), timeout_s)
            if self._item is not None and self._item.seq > seq:
                self._read_seq = self._item.seq
                return self._item
            return None

    def close(self) -> None:
        """Wake every waiter; later waits return at once."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def seq(self) -> int:
        """The sequence number of the newest value (0 before the first)."""
        with self._cond:
            return self._seq
