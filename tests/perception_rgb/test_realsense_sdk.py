"""The RealSense paths through pyrealsense2 itself, on recordings librealsense wrote.

- playback of ``.db3`` (recorded here by pyrealsense2 2.59) and ``.bag`` (the committed fixture,
  recorded by pyrealsense2 2.55: see tests/data/make_realsense_bag.py) with depth aligned to
  colour by ``rs.align``;
- the live camera class with its real ``_PipelineDevice``: ``rs.pipeline`` started on a recording
  through ``rs.config.enable_device_from_file`` with real-time playback (the one call a test
  replaces is ``rs.config.enable_device``, so the serial resolves to the file, as LeRobot tests
  its RealSense camera), frames waited for, the stream dropping at the end of the file, the device
  reported gone and back, the pipeline stopped and started again.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from perception.cameras import realsense
from perception.cameras.base import EndOfStream
from perception.cameras.realsense import RealSenseCamera
from perception.cameras.realsense_playback import RealSensePlaybackCamera
from perception.cameras.recording import load_recording, make_recording_cameras, record, recording_entry, write_recording_yaml
from perception.cameras.timebase import PlaybackTimebase
from perception.config import RealSenseCamerasConfig, RealSenseViewConfig
from tests.perception_rgb.rs_recordings import (DEPTH_TO_COLOR_T_M, FX, colour_frames, depth_frames,
                                                write_realsense_recording)

rs = pytest.importorskip("pyrealsense2")

BAG = Path(__file__).resolve().parents[1] / "data" / "realsense_colour_depth.bag"


def read_to_end(cam, timeout_s: float = 2.0) -> list:
    cam.open()
    out = []
    try:
        while True:
            try:
                out.append(cam.read(timeout_s))
            except EndOfStream:
                return out
    finally:
        cam.close()


def frame_index(f) -> int:
    """The recorded frame a played frame is: colour_frames' red channel is 10 i."""
    return int(f.image[0, 0, 0]) // 10


def check_aligned_depth(depth_m: np.ndarray, i: int, w: int, h: int) -> None:
    """depth_frames(i) seen from the colour camera 15 mm to the side: shifted by fx * t / z px."""
    wall_m, box_m = (1000 + 10 * i) / 1000.0, (700 + 10 * i) / 1000.0
    assert depth_m.dtype == np.float32 and depth_m.shape == (h, w)
    row = depth_m[h // 2]
    np.testing.assert_allclose(row[w // 2], box_m, atol=1e-6)
    np.testing.assert_allclose(row[w - 3], wall_m, atol=1e-6)
    assert row[0] == 0.0  # no depth pixel lands there after the shift
    box_cols = np.flatnonzero(np.isclose(row, box_m, atol=1e-6))
    shift_px = FX * DEPTH_TO_COLOR_T_M[0] / box_m
    assert abs(box_cols[0] - (w // 3 + shift_px)) <= 1.0  # rs.align moved it: it is not the raw image
    assert abs(box_cols[-1] - (2 * w // 3 - 1 + shift_px)) <= 1.0


def test_db3_playback_with_aligned_depth(tmp_path: Path, small_stereo) -> None:
    path = tmp_path / "left.db3"
    write_realsense_recording(path, colour_frames(6, 160, 120), depth_frames(6, 160, 120))
    cam = RealSensePlaybackCamera(small_stereo[0], path, timebase=PlaybackTimebase(speed=0))
    got = read_to_end(cam)
    assert cam.has_depth and [frame_index(f) for f in got] == list(range(6))  # every frame, in order
    for i, f in enumerate(got):
        np.testing.assert_array_equal(f.image, colour_frames(6, 160, 120)[i])
        check_aligned_depth(f.depth_m, i, 160, 120)
    np.testing.assert_allclose(np.diff([f.t_s for f in got]), 1 / 30, atol=1e-3)
    # depth=False plays the colour stream alone.
    assert all(f.depth_m is None for f in read_to_end(RealSensePlaybackCamera(
        small_stereo[0], path, timebase=PlaybackTimebase(speed=0), depth=False)))


def test_bag_written_by_pyrealsense2_plays_with_depth(small_stereo) -> None:
    """The fixture is a ROS1 bag from pyrealsense2's recorder (2.55); 2.59 plays it."""
    assert BAG.read_bytes()[:13] == b"#ROSBAG V2.0\n"
    calib = dataclasses.replace(small_stereo[0], width=64, height=48)
    got = read_to_end(RealSensePlaybackCamera(calib, BAG, timebase=PlaybackTimebase(speed=0)))
    assert len(got) == 8
    for i, f in enumerate(got):
        np.testing.assert_array_equal(f.image, colour_frames(8, 64, 48)[i])
        check_aligned_depth(f.depth_m, i, 64, 48)


def test_slow_reader_loses_no_frame_and_no_pair(tmp_path: Path, small_stereo) -> None:
    """Back-pressure: a reader slower than the file (and the queue) still gets every frame with its own depth."""
    path = tmp_path / "left.db3"
    write_realsense_recording(path, colour_frames(12, 160, 120), depth_frames(12, 160, 120))
    cam = RealSensePlaybackCamera(small_stereo[0], path, timebase=PlaybackTimebase(speed=0))
    cam.open()
    got = []
    try:
        time.sleep(0.3)  # the playback fills the queue and waits
        while True:
            try:
                got.append(cam.read(2.0))
            except EndOfStream:
                break
            time.sleep(0.02)
    finally:
        cam.close()
    assert [frame_index(f) for f in got] == list(range(12))
    for i, f in enumerate(got):
        check_aligned_depth(f.depth_m, i, 160, 120)


def test_recording_folder_of_db3_files_gives_depth(tmp_path: Path, small_stereo) -> None:
    for c in small_stereo:
        write_realsense_recording(tmp_path / f"{c.name}.db3", colour_frames(4, 160, 120), depth_frames(4, 160, 120),
                                  serial=f"SER{c.name}")
    write_recording_yaml(tmp_path, 30.0, [recording_entry(c, f"{c.name}.db3") for c in small_stereo])
    cams = make_recording_cameras(tmp_path, ["left", "right"], speed=0)
    for cam in cams:
        frames = read_to_end(cam)
        assert len(frames) == 4 and all(f.depth_m is not None for f in frames)


# ------------------------------------------------------------------ the live class, on real playback
@pytest.fixture
def live_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict:
    """A 20-frame recording (written in real time) that ``enable_device(serial)`` opens, and a
    switch for what ``connected_serials`` reports."""
    path = tmp_path / "live.db3"
    write_realsense_recording(path, colour_frames(20, 160, 120), depth_frames(20, 160, 120), paced=True,
                              serial="LIVE0001")
    state = {"plugged": True, "polls_while_gone": 0, "back_after": 2, "path": path}

    def enable_device(self, serial: str) -> None:
        assert serial == "LIVE0001"
        self.enable_device_from_file(str(path), repeat_playback=False)

    def serials() -> list[str]:
        if not state["plugged"]:
            state["polls_while_gone"] += 1
            state["plugged"] = state["polls_while_gone"] > state["back_after"]
        return ["LIVE0001"] if state["plugged"] else []

    monkeypatch.setattr(rs.config, "enable_device", enable_device)
    monkeypatch.setattr(realsense, "connected_serials", serials)
    return state


def _read_burst(cam: RealSenseCamera, n_max: int, timeout_s: float = 0.5) -> list:
    out = []
    while len(out) < n_max:
        try:
            out.append(cam.read(timeout_s))
        except TimeoutError:
            break
    return out


def test_live_pipeline_streams_in_real_time_with_paired_depth(live_file: dict, small_stereo) -> None:
    cam = RealSenseCamera(small_stereo[0], "LIVE0001", fps=30.0, depth=True, reconnect_attempts=3,
                          reconnect_wait_s=0.05)
    assert isinstance(cam._dev(), realsense._PipelineDevice)  # the real device class, not a fake
    cam.open()
    try:
        t0 = time.monotonic()
        got = _read_burst(cam, 20)
        wall_s = time.monotonic() - t0
    finally:
        cam.close()
    assert len(got) >= 15, f"{len(got)} of 20 frames"
    idx = [frame_index(f) for f in got]
    assert idx == sorted(set(idx))  # no colour frame twice, none out of order
    assert wall_s >= 0.8 * (idx[-1] - idx[0]) / 30.0  # real-time playback, not as fast as it reads
    for f, i in zip(got, idx):
        assert f.depth_m is not None, f"frame {i} came without its depth"
        check_aligned_depth(f.depth_m, i, 160, 120)  # the depth of the same capture, aligned
    dt = np.diff([f.t_s for f in got])
    assert np.all(dt > 0)
    # Hardware stamps mapped onto our clock: once the offset has settled, the recorded 1/30 s steps.
    np.testing.assert_allclose((dt / np.diff(idx))[3:], 1 / 30, atol=1e-3)


def test_live_pipeline_reconnects_after_the_stream_drops(live_file: dict, small_stereo) -> None:
    cam = RealSenseCamera(small_stereo[0], "LIVE0001", fps=30.0, depth=False, reconnect_attempts=5,
                          reconnect_wait_s=0.05)
    cam.open()
    try:
        first = _read_burst(cam, 20)
        assert len(first) >= 15
        live_file["plugged"] = False  # the stream stopped (end of the file) and the serial left USB
        again = _read_burst(cam, 5, timeout_s=2.0)
    finally:
        cam.close()
    assert cam.reconnects == 1 and live_file["polls_while_gone"] >= 3
    assert len(again) == 5 and frame_index(again[0]) <= 2  # the restarted pipeline plays from the start
    assert again[0].index == first[-1].index + 1


def test_live_pipeline_gives_up_when_the_device_stays_away(live_file: dict, small_stereo) -> None:
    from core.errors import HardwareError

    live_file["back_after"] = 10**6
    cam = RealSenseCamera(small_stereo[0], "LIVE0001", fps=30.0, reconnect_attempts=2, reconnect_wait_s=0.02)
    cam.open()
    try:
        _read_burst(cam, 20)
        live_file["plugged"] = False
        with pytest.raises(HardwareError, match="did not come back within 2 attempts"):
            cam.read(1.0)
    finally:
        cam.close()


def test_record_from_the_live_pipeline_writes_aligned_depth(live_file: dict, small_stereo, tmp_path: Path) -> None:
    """``handover record`` with cameras.views[].depth: the folder gets depth PNGs (mm) a dry run reads back."""
    cam = RealSenseCamera(small_stereo[0], "LIVE0001", fps=30.0, depth=True, reconnect_attempts=0)
    cfg = RealSenseCamerasConfig(views=[RealSenseViewConfig(name="left", serial="LIVE0001", width=160, height=120,
                                                            depth=True)], record_format="png", frame_timeout_s=0.5)
    summary = record(cfg, tmp_path / "rec", seconds=0.4, cameras=[cam])  # the file holds 0.67 s
    assert summary.frames >= 6 and summary.stopped_by == "duration"
    info = load_recording(tmp_path / "rec")
    assert info.cameras[0].depth is not None
    played = read_to_end(make_recording_cameras(tmp_path / "rec", speed=0)[0])
    assert len(played) == summary.frames
    for f in played:
        check_aligned_depth(f.depth_m, frame_index(f), 160, 120)  # mm PNGs: exact to the millimetre
