"""Cameras and recordings: RealSense recordings made here with software_device, recording folders
(MP4 and image folders), record(), and every bad input."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from core.errors import HardwareError, InputError
from perception.cameras.base import EndOfStream
from perception.cameras.factory import make_cameras
from perception.cameras.realsense import RealSenseCamera
from perception.cameras.realsense_playback import RealSensePlaybackCamera
from perception.cameras.recording import (RecordingWriter, load_recording, make_recording_cameras, record,
                                          recording_entry, write_recording_yaml)
from perception.cameras.timebase import PlaybackTimebase
from core.configbase import retype
from perception.config import (CameraConfig, RealSenseCamerasConfig, RealSenseViewConfig, RecordingCamerasConfig,
                               ScriptedCamerasConfig)
from tests.perception_rgb.fakes import ArrayCamera, FakeLiveDevice

rs = pytest.importorskip("pyrealsense2")


def images(n: int, w: int, h: int, offset: int = 0) -> list[np.ndarray]:
    out = []
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = 20 * i + offset
        img[h // 4: h // 2, w // 4: w // 2] = (0, 200, 50)
        out.append(img)
    return out


def write_db3(path: Path, frames: list[np.ndarray], t0_ms: float = 1000.0, fps: float = 30.0,
              serial: str = "TEST0001") -> None:
    """A real librealsense recording (rosbag2 .db3) from arrays, through software_device + recorder."""
    h, w = frames[0].shape[:2]
    dev = rs.software_device()
    sensor = dev.add_sensor("Color")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, 100.0, 100.0, w / 2, h / 2
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp = rs.stream.color, 0, 0, w, h, int(fps), 3
    vs.fmt, vs.intrinsics = rs.format.rgb8, intr
    profile = sensor.add_video_stream(vs)
    dev.register_info(rs.camera_info.serial_number, serial)
    q = rs.frame_queue(len(frames) + 2)
    recorder = rs.recorder(str(path), dev)
    sensor.open(profile)
    sensor.start(q)
    for i, img in enumerate(frames):
        f = rs.software_video_frame()
        f.pixels, f.stride, f.bpp = np.ascontiguousarray(img), w * 3, 3
        f.timestamp, f.domain, f.frame_number = t0_ms + i * 1000.0 / fps, rs.timestamp_domain.hardware_clock, i
        f.profile = profile.as_video_stream_profile()
        sensor.on_video_frame(f)
        q.wait_for_frame()
    sensor.stop()
    sensor.close()
    del recorder


def read_all(cams, timeout_s: float = 2.0):
    for c in cams:
        c.open()
    out = {c.name: [] for c in cams}
    try:
        for c in cams:
            while True:
                try:
                    out[c.name].append(c.read(timeout_s))
                except EndOfStream:
                    break
    finally:
        for c in cams:
            c.close()
    return out


# ------------------------------------------------------------------ RealSense recordings
def test_software_device_recording_plays_back(tmp_path, small_stereo):
    frames = images(6, 160, 120)
    path = tmp_path / "left.db3"
    write_db3(path, frames)
    cam = RealSensePlaybackCamera(small_stereo[0], path, timebase=PlaybackTimebase(speed=0))
    got = read_all([cam])["left"]
    assert len(got) == 6
    for f, img in zip(got, frames):
        np.testing.assert_array_equal(f.image, img)
    dts = np.diff([f.t_s for f in got])
    np.testing.assert_allclose(dts, 1 / 30, atol=1e-3)


def test_realsense_files_in_a_recording_folder(tmp_path, small_stereo):
    for c, off in zip(small_stereo, (0, 7)):
        write_db3(tmp_path / f"{c.name}.db3", images(4, 160, 120, off), serial=f"TEST{off:04d}")
    write_recording_yaml(tmp_path, 30.0, [recording_entry(c, f"{c.name}.db3") for c in small_stereo])
    got = read_all(make_recording_cameras(tmp_path, ["left", "right"], speed=0))
    assert [len(v) for v in got.values()] == [4, 4]
    assert got["right"][0].image[0, 0, 0] == 7


def test_corrupt_realsense_recording(tmp_path, small_stereo):
    bad = tmp_path / "left.db3"
    bad.write_bytes(b"not a rosbag" * 100)
    with pytest.raises(InputError, match="corrupt"):
        RealSensePlaybackCamera(small_stereo[0], bad).open()
    with pytest.raises(InputError, match="does not exist"):
        RealSensePlaybackCamera(small_stereo[0], tmp_path / "missing.db3").open()


def test_realsense_recording_of_the_wrong_size(tmp_path, small_stereo):
    path = tmp_path / "left.db3"
    write_db3(path, images(2, 160, 120))
    wrong = dataclasses.replace(small_stereo[0], width=320, height=240)
    with pytest.raises(InputError, match="calibration is for 320x240"):
        RealSensePlaybackCamera(wrong, path).open()


# ------------------------------------------------------------------ recording folders
@pytest.mark.parametrize("fmt", ["mp4", "png"])
def test_folder_recording_roundtrip(tmp_path, small_stereo, fmt):
    cams = [ArrayCamera(c, images(8, 160, 120, 5 * k)) for k, c in enumerate(small_stereo)]
    cfg = ScriptedCamerasConfig(views=[CameraConfig(name=c.name, width=160, height=120) for c in small_stereo],
                        record_format=fmt)
    summary = record(cfg, tmp_path / "rec", seconds=5.0, cameras=cams)
    assert summary.frames == 8 and summary.stopped_by.endswith("end of stream")
    info = load_recording(tmp_path / "rec")
    assert info.names == ["left", "right"] and info.fps == 30.0
    assert {c.kind for c in info.cameras} == {"video" if fmt == "mp4" else "images"}
    np.testing.assert_allclose(info.cameras[0].calibration.K, small_stereo[0].K)
    got = read_all(make_recording_cameras(tmp_path / "rec", ["left", "right"], speed=0))
    assert [len(v) for v in got.values()] == [8, 8]
    tol = 6 if fmt == "mp4" else 0
    for k, name in enumerate(["left", "right"]):
        for i, f in enumerate(got[name]):
            assert abs(int(f.image[5, 5, 0]) - (20 * i + 5 * k)) <= tol
    # both views keep their recorded relative timing
    np.testing.assert_allclose([f.t_s for f in got["left"]], [f.t_s for f in got["right"]], atol=1e-6)


def test_paced_playback_follows_the_recorded_rate(tmp_path, small_stereo):
    w = RecordingWriter(tmp_path, small_stereo[:1], 50.0, fmt="png")
    from core.types import StereoFrame

    for i, img in enumerate(images(5, 160, 120)):
        f = ArrayCamera(small_stereo[0], [img], fps=50.0).read(1.0)
        w.write(StereoFrame(i, i / 50.0, (dataclasses.replace(f, t_s=i / 50.0),), small_stereo[:1]))
    w.close()
    t0 = time.monotonic()
    got = read_all(make_recording_cameras(tmp_path, speed=1.0))
    assert len(got["left"]) == 5 and time.monotonic() - t0 >= 0.07


def test_factory_recording_type(tmp_path, small_stereo):
    cams = [ArrayCamera(c, images(3, 160, 120)) for c in small_stereo]
    cfg = ScriptedCamerasConfig(views=[CameraConfig(name=c.name, width=160, height=120) for c in small_stereo],
                        record_format="png")
    record(cfg, tmp_path / "r", cameras=cams)
    play = make_cameras(retype(cfg, RecordingCamerasConfig, recording=str(tmp_path / "r"), playback_speed=0.0))
    assert [c.name for c in play] == ["left", "right"]
    with pytest.raises(InputError, match="cameras.recording"):
        make_cameras(retype(cfg, RecordingCamerasConfig))


# ------------------------------------------------------------------ bad recordings
def _folder(tmp_path: Path, small_stereo, **change) -> Path:
    cams = [ArrayCamera(c, images(2, 160, 120)) for c in small_stereo]
    cfg = ScriptedCamerasConfig(views=[CameraConfig(name=c.name, width=160, height=120) for c in small_stereo],
                        record_format="png")
    root = tmp_path / "rec"
    record(cfg, root, cameras=cams)
    if change:
        data = yaml.safe_load((root / "recording.yaml").read_text())
        data["cameras"][0].update(change)
        (root / "recording.yaml").write_text(yaml.safe_dump(data))
    return root


def test_missing_recording(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        make_recording_cameras(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="has no recording.yaml"):
        load_recording(tmp_path / "empty")


def test_corrupt_recording_yaml(tmp_path):
    (tmp_path / "recording.yaml").write_text("fps: [unclosed\n")
    with pytest.raises(InputError, match="corrupt"):
        load_recording(tmp_path)
    (tmp_path / "recording.yaml").write_text("fps: 30\ncameras: []\n")
    with pytest.raises(InputError, match="non-empty list"):
        load_recording(tmp_path)


@pytest.mark.parametrize("change,match", [
    ({"K": [[1, 0, 0], [0, 1, 0]]}, "K must be 3x3"),
    ({"dist": [0.1, 0.0]}, "5 or more"),
    ({"T_base_cam": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "T_base_cam must be 4x4"),
    ({"K": "oops"}, "not numeric"),
    ({"source": "gone.mp4"}, "does not exist"),
])
def test_bad_calibration_in_recording(tmp_path, small_stereo, change, match):
    root = _folder(tmp_path, small_stereo, **change)
    with pytest.raises(InputError, match=match):
        load_recording(root)


def test_missing_calibration_in_recording(tmp_path, small_stereo):
    root = _folder(tmp_path, small_stereo)
    data = yaml.safe_load((root / "recording.yaml").read_text())
    del data["cameras"][1]["T_base_cam"]
    (root / "recording.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(InputError, match="camera right has no calibration T_base_cam"):
        load_recording(root)


def test_calibration_of_the_wrong_size(tmp_path, small_stereo):
    root = _folder(tmp_path, small_stereo, width=320, height=240)
    cams = make_recording_cameras(root, speed=0)
    with pytest.raises(InputError, match="is 160x120 but its calibration is for 320x240"):
        cams[0].open()


def test_undecodable_video_and_images(tmp_path, small_stereo):
    root = _folder(tmp_path, small_stereo, source="left.mp4")
    (root / "left.mp4").write_bytes(b"\x00garbage" * 500)
    with pytest.raises(InputError, match="cannot be decoded"):
        make_recording_cameras(root, speed=0)[0].open()
    root2 = _folder(tmp_path / "b", small_stereo)
    first = sorted((root2 / "left").iterdir())[0]
    first.write_bytes(b"not a png")
    with pytest.raises(InputError, match="cannot be decoded"):
        make_recording_cameras(root2, speed=0)[0].open()


def test_record_refuses_to_overwrite(tmp_path, small_stereo):
    root = _folder(tmp_path, small_stereo)
    with pytest.raises(InputError, match="already holds a recording"):
        _folder(tmp_path, small_stereo)
    assert (root / "recording.yaml").is_file()


# ------------------------------------------------------------------ live cameras
def test_live_camera_absent_at_start(stereo):
    cam = RealSenseCamera(stereo[0], "000000000000", reconnect_attempts=0)
    with pytest.raises(HardwareError, match="is not connected"):
        cam.open()


def test_live_camera_unplugged_mid_run(stereo):
    dev = FakeLiveDevice(stereo[0].width, stereo[0].height, frames=2, back_after=None)
    cam = RealSenseCamera(stereo[0], "123", reconnect_attempts=3, reconnect_wait_s=0.01, device=dev)
    cam.open()
    assert cam.read(1.0).index == 0 and cam.read(1.0).index == 1
    with pytest.raises(HardwareError, match="disconnected and did not come back within 3 attempts"):
        cam.read(1.0)


def test_live_camera_reconnects_after_a_usb_drop(stereo):
    dev = FakeLiveDevice(stereo[0].width, stereo[0].height, frames=2, back_after=2)
    cam = RealSenseCamera(stereo[0], "123", reconnect_attempts=5, reconnect_wait_s=0.01, device=dev)
    cam.open()
    stamps = [cam.read(1.0).t_s for _ in range(4)]
    assert cam.reconnects == 1 and dev.starts == 2 and len(stamps) == 4


def test_realsense_config_needs_serials_and_calibration(tmp_path):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="views"):
        RealSenseCamerasConfig()  # live cameras have no built-in views
    with pytest.raises(ValidationError, match="serial"):
        RealSenseCamerasConfig.model_validate({"views": [{"name": "left"}]})
    cfg = RealSenseCamerasConfig(views=[RealSenseViewConfig(name="left", serial="1", width=1280, height=720)])
    with pytest.raises(InputError, match="calibration is required"):
        make_cameras(cfg)
    from perception.cameras.calibration_file import save_calibration
    from tests.perception_rgb.conftest import make_calib

    save_calibration(tmp_path / "l.yaml", make_calib("left", [0.2, 0.9, 0.6], 640, 480))
    cfg = RealSenseCamerasConfig(views=[RealSenseViewConfig(name="left", serial="1", width=1280, height=720,
                                                              calibration=str(tmp_path / "l.yaml"))])
    with pytest.raises(InputError, match="is for 640x480"):
        make_cameras(cfg)
    with pytest.raises(InputError, match="does not exist"):
        make_cameras(cfg.model_copy(update={"views": [cfg.views[0].model_copy(update={"calibration": "/nope.yaml"})]}))
