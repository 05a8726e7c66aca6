"""Stereo sync: pair the views' frames by capture time within a tolerance."""

from __future__ import annotations

import logging
from collections import deque

from core.types import CameraCalibration, CameraFrame, StereoFrame

log = logging.getLogger(__name__)

# Per camera, at most this many frames wait for a partner (memory: 1 s at 30 fps); the oldest
# beyond it goes unmatched. Below it a frame waits exactly as long as a partner can still come.
BUFFER_FRAMES = 30


class StereoSync:
    """Collects frames per camera and emits a ``StereoFrame`` when every view has a frame within
    ``tolerance_s`` of the newest one. Not thread-safe: feed it from one place (the event loop).

    A frame waits for its partners until every other view has delivered a frame later than its
    own time plus the tolerance (no partner can come any more), not for a fixed count of frames:
    camera threads deliver with some skew, and a busy machine makes it long. Counts ``unmatched``
    frames (dropped without a partner) and ``paired`` stereo frames.
    """

    def __init__(self, calibrations: list[CameraCalibration], tolerance_s: float) -> None:
        self._calibs = {c.name: c for c in calibrations}
        self._order = [c.name for c in calibrations]
        self._buffers: dict[str, deque[CameraFrame]] = {n: deque() for n in self._order}
        self.tolerance_s = tolerance_s
        self._newest_s: dict[str, float] = {}
        self.paired = 0
        self.unmatched = 0

    def _no_partner(self, f: CameraFrame) -> bool:
        """Some other view has no frame within the tolerance of ``f`` and can deliver none any more."""
        for name in self._order:
            if name == f.camera:
                continue
            newest = self._newest_s.get(name)
            if newest is None or newest <= f.t_s + self.tolerance_s:
                continue  # a partner may still come
            if not any(abs(g.t_s - f.t_s) <= self.tolerance_s for g in self._buffers[name]):
                return True
        return False

    def _drop_unpairable(self) -> None:
        """Drop the oldest frames no partner can come for any more (and the oldest beyond the cap)."""
        for buf in self._buffers.values():
            while buf and (len(buf) > BUFFER_FRAMES or self._no_partner(buf[0])):
                buf.popleft()
                self.unmatched += 1

    def push(self, frame: CameraFrame) -> StereoFrame | None:
        """Add a frame; return a stereo frame when this one completes a set."""
        buf = self._buffers.get(frame.camera)
        if buf is None:
            raise ValueError(f"frame from unknown camera {frame.camera!r}")
        buf.append(frame)
        self._newest_s[frame.camera] = max(frame.t_s, self._newest_s.get(frame.camera, frame.t_s))
        self._drop_unpairable()
        if not buf or buf[-1] is not frame:  # the new frame itself can have no partner
            return None
        chosen: list[CameraFrame] = []
        for name in self._order:
            if name == frame.camera:
                chosen.append(frame)
                continue
            cands = self._buffers[name]
            if not cands:
                return None
            best = min(cands, key=lambda f: abs(f.t_s - frame.t_s))
            if abs(best.t_s - frame.t_s) > self.tolerance_s:
                return None
            chosen.append(best)
        for f in chosen:  # drop the used frames and everything older
            buf_f = self._buffers[f.camera]
            while buf_f and buf_f[0].t_s <= f.t_s:
                g = buf_f.popleft()
                if g is not f:
                    self.unmatched += 1
        self.paired += 1
        t_s = sum(f.t_s for f in chosen) / len(chosen)
        return StereoFrame(index=self.paired - 1, t_s=t_s, frames=tuple(chosen),
                           calibrations=tuple(self._calibs[n] for n in self._order))
