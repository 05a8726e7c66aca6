"""``perception.wrist_track.WristTrack``: the velocity of a point held in the hand."""

from __future__ import annotations

import numpy as np
import pytest

from perception.wrist_track import WristTrack


def _pose(p: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def test_a_straight_reach_gives_its_velocity_and_old_poses_leave_the_window() -> None:
    track = WristTrack(window_s=0.25, max_speed_mps=1.0)
    assert track.velocity_mps(np.zeros(3)) is None
    track.add(0.0, _pose([0.8, 0.0, 0.3]))
    assert track.velocity_mps(np.zeros(3)) is None  # one pose
    for k in range(1, 4):
        track.add(0.1 * k, _pose([0.8 - 0.04 * k, 0.0, 0.3]))
    assert track.velocity_mps(np.array([0.0, 0.0, 0.05])) == pytest.approx([-0.4, 0.0, 0.0])
    # The hand stops: once the moving poses have left the window, the velocity is zero.
    for k in range(4, 8):
        track.add(0.1 * k, _pose([0.68, 0.0, 0.3]))
    assert track.velocity_mps(np.zeros(3)) == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    track.add(0.5, _pose([0.0, 0.0, 0.0]))  # not newer than the last: ignored
    assert track.velocity_mps(np.zeros(3)) == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)


def test_a_jump_of_the_wrist_pose_is_clipped_to_a_persons_speed_and_reset_forgets() -> None:
    track = WristTrack(window_s=0.25, max_speed_mps=1.0)
    track.add(0.0, _pose([0.8, 0.0, 0.3]))
    track.add(0.1, _pose([0.3, 0.0, 0.3]))  # 5 m/s: a wrong pose
    v = track.velocity_mps(np.zeros(3))
    assert np.linalg.norm(v) == pytest.approx(1.0) and v[0] < 0
    track.reset()
    assert track.velocity_mps(np.zeros(3)) is None
    assert WristTrack(window_s=0.0, max_speed_mps=1.0).velocity_mps(np.zeros(3)) is None
