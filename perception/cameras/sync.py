"""Stereo sync: pair the views' frames by capture time within a tolerance."""

from __future__ import annotations

import logging
from collections import deque

from handover.types import CameraCalibration, CameraFrame, StereoFrame

log = logging.getLogger(__name__)

BUFFER_FRAMES = 4  # per camera; at 30 fps this covers 130 ms of skew


class StereoSync:
    """Collects frames per camera and emits a ``StereoFrame`` when every view has a frame within
    ``tolerance_s`` of the newest one. Not thread-safe: feed it from one place (the event loop).

    Counts ``unmatched`` frames (evicted without a partner) and ``paired`` stereo frames.
    """

    def __init__(self, calibrations: list[CameraCalibration], tolerance_s: float) -> None:
        self._calibs = {c.name: c for c in calibrations}
        self._order = [c.name for c in calibrations]
        self._buffers: dict[str, deque[CameraFrame]] = {n: deque() for n in self._order}
        self.tolerance_s = tolerance_s
        self.paired = 0
        self.unmatched = 0

    def push(self, frame: CameraFrame) -> StereoFrame | None:
        """Add a frame; return a stereo frame when this one completes a set."""
        buf = self._buffers.get(frame.camera)
        if buf is None:
            raise ValueError(f"frame from unknown camera {frame.camera!r}")
        buf.append(frame)
        if len(buf) > BUFFER_FRAMES:
            buf.popleft()
            self.unmatched += 1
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
