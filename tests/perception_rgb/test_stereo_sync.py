"""Stereo sync pairs every frame that has a partner within the tolerance, whatever the arrival skew."""

from __future__ import annotations

import numpy as np

from core.types import CameraFrame
from perception.cameras.sync import BUFFER_FRAMES, StereoSync
from tests.perception_rgb.conftest import make_calib

IMG = np.zeros((2, 2, 3), np.uint8)


def sync() -> StereoSync:
    return StereoSync([make_calib("left", [0.0, 0.8, 0.7]), make_calib("right", [0.0, -0.8, 0.7])], 0.02)


def frame(cam: str, i: int, fps: float) -> CameraFrame:
    return CameraFrame(camera=cam, index=i, t_s=i / fps, image=IMG)


def test_a_view_that_arrives_late_still_finds_its_partners() -> None:
    """A busy machine: the right thread delivers 20 frames late. Every frame still pairs."""
    s = sync()
    pairs = [p for p in (s.push(frame("left", i, 30.0)) for i in range(20)) if p is not None]
    pairs += [p for p in (s.push(frame("right", i, 30.0)) for i in range(20)) if p is not None]
    assert [tuple(f.index for f in p.frames) for p in pairs] == [(i, i) for i in range(20)]
    assert s.paired == 20 and s.unmatched == 0


def test_three_to_one_rates_pair_every_frame_of_the_slow_view() -> None:
    s = sync()
    got = []
    for i in range(91):  # 30 fps, delivered in bursts ahead of the 10 fps view
        got.append(s.push(frame("left", i, 30.0)))
        if i % 9 == 8:
            got += [s.push(frame("right", j, 10.0)) for j in range((i - 8) // 3, (i + 1) // 3)]
    pairs = [tuple(f.index for f in p.frames) for p in got if p is not None]
    assert pairs == [(3 * j, j) for j in range(30)]


def test_a_silent_view_bounds_what_waits() -> None:
    s = sync()
    for i in range(3 * BUFFER_FRAMES):
        assert s.push(frame("left", i, 30.0)) is None
    assert len(s._buffers["left"]) == BUFFER_FRAMES and s.unmatched == 2 * BUFFER_FRAMES


def test_frames_no_partner_can_reach_are_dropped_at_once() -> None:
    s = sync()
    s.push(frame("left", 0, 30.0))
    s.push(frame("right", 10, 30.0))  # 0.33 s later: left 0 can have no partner any more
    assert len(s._buffers["left"]) == 0 and s.unmatched == 1
