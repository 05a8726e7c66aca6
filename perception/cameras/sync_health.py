"""Tells cameras that do not pair apart from a scene with nothing to see.

When the views' capture instants never fall within ``cameras.sync_tolerance_s`` of each other, no
stereo frame reaches perception, and the state machine's 10 s rule would report "no hand-object
pair", which sends the operator looking for the person instead of the cameras. ``SyncMonitor``
watches every camera frame and every pair made: when every view keeps delivering frames and
none of them has paired for ``persist_s``, it reports "cameras out of sync by N ms", N being the
typical offset of a frame from its nearest partner in the other views.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from core.types import CameraFrame, StereoFrame

log = logging.getLogger(__name__)

# Pairing counts as failed once every view has delivered this many frames and no pair was made
# for this long (s, capture time).
PERSIST_FRAMES = 3
PERSIST_S = 1.0
# Frame times kept per camera for the nearest-partner offset.
RECENT_FRAMES = 8


class SyncMonitor:
    """Fed from the one place the stereo sync runs (not thread-safe).

    ``problem`` is the sentence while pairing fails, else None; ``on_change(problem)`` is called
    when it starts (with the sentence) and when pairs come again (with None).
    """

    def __init__(self, cameras: Sequence[str], tolerance_s: float, *, persist_s: float = PERSIST_S,
                 persist_frames: int = PERSIST_FRAMES,
                 on_change: Callable[[str | None], None] | None = None) -> None:
        self.tolerance_s = tolerance_s
        self.persist_s = persist_s
        self.persist_frames = persist_frames
        self._on_change = on_change
        self._recent: dict[str, deque[float]] = {c: deque(maxlen=RECENT_FRAMES) for c in cameras}
        self._since_pair = dict.fromkeys(cameras, 0)
        self._last_pair_s: float | None = None
        self._first_s: float | None = None
        self.problem: str | None = None
        self.worst_problem: str = ""  # the first report of the worst offset seen in the run
        self._worst_offset_s = 0.0
        self.episodes = 0  # how often pairing failed for persist_s or more

    def frame(self, frame: CameraFrame) -> None:
        """Every camera frame, before it is offered to the stereo sync."""
        name = frame.camera
        if name not in self._recent:
            return
        if self._first_s is None:
            self._first_s = frame.t_s
        self._recent[name].append(frame.t_s)
        self._since_pair[name] += 1
        self._evaluate(frame.t_s)

    def paired(self, stereo: StereoFrame) -> None:
        """Every stereo frame the sync made."""
        self._last_pair_s = stereo.t_s
        for c in self._since_pair:
            self._since_pair[c] = 0
        if self.problem is not None:
            log.info("the cameras pair again (stereo frame %d)", stereo.index)
            self.problem = None
            if self._on_change is not None:
                self._on_change(None)

    def offset_s(self) -> float | None:
        """The median offset (s) of the recent frames from their nearest partner in each other
        view (the worst view counts), None until every view has frames."""
        if any(not q for q in self._recent.values()):
            return None
        offsets = []
        for name, q in self._recent.items():
            for t in q:
                offsets.append(max(float(np.min(np.abs(np.asarray(other) - t)))
                                   for c, other in self._recent.items() if c != name))
        return float(np.median(offsets)) if offsets else None

    def _evaluate(self, now_s: float) -> None:
        since = self._last_pair_s if self._last_pair_s is not None else self._first_s
        if since is None or now_s - since < self.persist_s:
            return
        if min(self._since_pair.values()) < self.persist_frames:
            return
        offset_s = self.offset_s()
        if offset_s is None or offset_s <= self.tolerance_s:
            return  # the views do meet; something else (a dropped frame burst) kept them apart
        text = (f"cameras out of sync by {offset_s * 1e3:.0f} ms (cameras.sync_tolerance_s "
                f"{self.tolerance_s * 1e3:.0f} ms): no stereo pair for {now_s - since:.1f} s")
        started = self.problem is None
        self.problem = text
        if offset_s > self._worst_offset_s:
            self._worst_offset_s = offset_s
            self.worst_problem = text
        if started:
            self.episodes += 1
            log.warning("%s", text)
            if self._on_change is not None:
                self._on_change(text)
