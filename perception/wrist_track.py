"""The hand's recent wrist poses, and the velocity they give a point held in the hand.

``WristTrack`` runs on the perception worker thread (no lock): the chain adds every frame's
wrist pose and asks for the velocity of the chosen grasp point, the target's velocity
(``HandoverTarget.v_base_mps``; the state machine's grasp approach moves the grasp pose seen on by
it to now). The grasp is fixed in the wrist frame, so the velocity comes from the wrist poses
alone: a switch to another grasp, or a rebuilt reconstruction, is no motion.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from core.types import Mat4

# Fewer than this many poses over less than this span (s) give no velocity.
MIN_SAMPLES = 2
MIN_SPAN_S = 0.02


class WristTrack:
    """Least-squares velocity over the wrist poses of the last ``window_s`` (0: no velocity ever).

    ``add`` ignores a pose no newer than the last; ``velocity_mps`` is None until two poses span
    ``MIN_SPAN_S``, and its magnitude is clipped to ``max_speed_mps`` (a wrong wrist pose is not a
    hand moving faster than a person's). Neither blocks nor raises."""

    def __init__(self, window_s: float, max_speed_mps: float) -> None:
        self.window_s = window_s
        self.max_speed_mps = max_speed_mps
        self._poses: deque[tuple[float, Mat4]] = deque()

    def reset(self) -> None:
        self._poses.clear()

    def add(self, t_s: float, T_base_wrist: Mat4) -> None:
        poses = self._poses
        if poses and t_s <= poses[-1][0]:
            return
        poses.append((float(t_s), np.asarray(T_base_wrist, dtype=np.float64)))
        while poses[0][0] < t_s - self.window_s:
            poses.popleft()

    def velocity_mps(self, p_wrist_m: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Base-frame velocity (m/s) of the point ``p_wrist_m`` (wrist frame) over the window."""
        if self.window_s <= 0 or len(self._poses) < MIN_SAMPLES:
            return None
        t = np.array([s[0] for s in self._poses])
        if t[-1] - t[0] < MIN_SPAN_S:
            return None
        p_h = np.append(np.asarray(p_wrist_m, dtype=np.float64).reshape(3), 1.0)
        p = np.array([(T @ p_h)[:3] for _, T in self._poses])
        dt = t - t.mean()
        v = (dt[:, None] * (p - p.mean(axis=0))).sum(axis=0) / float(np.dot(dt, dt))
        speed = float(np.linalg.norm(v))
        if not np.isfinite(speed):
            return None
        return v * (self.max_speed_mps / speed) if speed > self.max_speed_mps else v
