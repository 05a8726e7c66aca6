"""Depth in recordings, as a dry run reads them: the depth folder's PNGs (mm) matched to their frames,
bad depth images refused, and the depth baseline and depth carving run on a librealsense recording
played through the dry run's own camera factory."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from handover.config import HandoverConfig
from handover.dryrun import dry_run_config
from core.errors import InputError
from core.types import CameraCalibration, CameraFrame, Observation, StereoFrame, ViewObservation
from perception.cameras.base import EndOfStream
from perception.cameras.factory import make_cameras
from perception.cameras.recording import RecordingWriter, make_recording_cameras, recording_entry, write_recording_yaml
from perception.config import CameraConfig, DepthReconstructionConfig, VisualHullConfig
from perception.reconstruction.factory import make_reconstructor
from tests.perception_rgb.rs_recordings import FX, FY, colour_frames, depth_frames, write_realsense_recording

pytest.importorskip("pyrealsense2")
W, H = 160, 120


def _calib(name: str = "left") -> CameraCalibration:
    """The recording's own pinhole (rs_recordings' intrinsics), camera 1 m above the base looking down."""
    K = np.array([[FX, 0.0, W / 2], [0.0, FY, H / 2], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical z down the base's -z
    T[:3, 3] = [0.0, 0.0, 1.0]
    return CameraCalibration(name=name, K=K, dist=np.zeros(5), width=W, height=H, T_base_cam=T)


def _read_all(cam) -> list[CameraFrame]:
    cam.open()
    out = []
    try:
        while True:
            try:
                out.append(cam.read(2.0))
            except EndOfStream:
                return out
    finally:
        cam.close()


def test_depth_pngs_belong_to_the_frame_they_are_named_after(tmp_path: Path) -> None:
    """A frame recorded without depth must not shift every later depth image onto the wrong frame."""
    calib = _calib()
    w = RecordingWriter(tmp_path, [calib], 30.0, fmt="png", depth=True)
    for i, (img, d) in enumerate(zip(colour_frames(4, W, H), depth_frames(4, W, H))):
        depth_m = None if i == 1 else d.astype(np.float32) / 1000.0  # the camera gave no depth for frame 1
        f = CameraFrame("left", i, i / 30.0, img, depth_m=depth_m)
        w.write(StereoFrame(i, i / 30.0, (f,), (calib,)))
    w.close()
    got = _read_all(make_recording_cameras(tmp_path, speed=0)[0])
    assert len(got) == 4 and got[1].depth_m is None
    for i in (0, 2, 3):
        np.testing.assert_allclose(got[i].depth_m[H // 2, W // 2], (700 + 10 * i) / 1000.0, atol=1e-6)


@pytest.mark.parametrize("bad,match", [
    (np.zeros((H, W), np.uint8), "cannot be decoded as a 16-bit depth PNG"),
    (np.zeros((H // 2, W // 2), np.uint16), "depth image 000000.png is 80x60 but its calibration is for 160x120"),
])
def test_a_bad_depth_image_is_a_clear_input_error(tmp_path: Path, bad: np.ndarray, match: str) -> None:
    calib = _calib()
    w = RecordingWriter(tmp_path, [calib], 30.0, fmt="png", depth=True)
    f = CameraFrame("left", 0, 0.0, colour_frames(1, W, H)[0], depth_m=np.ones((H, W), np.float32))
    w.write(StereoFrame(0, 0.0, (f,), (calib,)))
    w.close()
    cv2.imwrite(str(tmp_path / "left_depth" / "000000.png"), bad)
    # --strict: the run ends on it, naming the file.
    cam = make_recording_cameras(tmp_path, speed=0, strict=True)[0]
    cam.open()
    with pytest.raises(InputError, match=match):
        cam.read(1.0)
    cam.close()
    # Otherwise the frame is skipped (a warning names it) and the recording goes on to its end.
    cam = make_recording_cameras(tmp_path, speed=0)[0]
    cam.open()
    with pytest.raises(EndOfStream):
        cam.read(1.0)
    assert cam.skipped == 1
    cam.close()


def _db3_recording(root: Path) -> Path:
    root.mkdir()
    calibs = [_calib("left"), _calib("right")]
    for c in calibs:
        write_realsense_recording(root / f"{c.name}.db3", colour_frames(3, W, H), depth_frames(3, W, H),
                                  serial=f"SER{c.name}")
    write_recording_yaml(root, 30.0, [recording_entry(c, f"{c.name}.db3") for c in calibs])
    return root


def _observation(frame: StereoFrame) -> Observation:
    """Masks on the depth frames' box (the object, 0.7 m away) and on the wall above it (the hand)."""
    obj = np.zeros((H, W), bool)
    obj[H // 3 + 3: 2 * H // 3 - 3, W // 3 + 5: 2 * W // 3 - 3] = True
    hand = np.zeros((H, W), bool)
    hand[25:35, 70:90] = True
    T_wrist = np.eye(4)
    T_wrist[:3, 3] = [0.0, 0.0, 0.15]
    views = tuple(ViewObservation(camera=f.camera, hand_box=(0, 0, 1, 1), object_box=(0, 0, 1, 1), hand_mask=hand,
                                  object_mask=obj, T_base_wrist=T_wrist) for f in frame.frames)
    return Observation(frame.index, frame.t_s, views, valid=True, T_base_wrist=T_wrist)


def test_depth_baseline_and_carving_on_a_realsense_recording(tmp_path: Path) -> None:
    rec = _db3_recording(tmp_path / "rec")
    base = HandoverConfig()
    views = [CameraConfig(name=n, width=W, height=H) for n in ("left", "right")]
    cfg = dry_run_config(base.model_copy(update={"cameras": base.cameras.model_copy(update={"views": views})}), str(rec))
    cams = make_cameras(cfg.cameras.model_copy(update={"playback_speed": 0.0}))  # the dry run's cameras
    played = [_read_all(c) for c in cams]
    assert [len(p) for p in played] == [3, 3]
    frame = StereoFrame(0, 0.0, (played[0][0], played[1][0]), (_calib("left"), _calib("right")))
    assert all(f.depth_m is not None for f in frame.frames)
    obs = _observation(frame)
    # The depth baseline: the object mask's pixels back-projected at their recorded depth, 0.7 m
    # below the camera at z = 1 m, i.e. at z = 0.3 m in the base frame.
    depth = make_reconstructor(DepthReconstructionConfig(min_points=4, cube_m=0.8, voxel_m=0.02)).reconstruct(frame, obs)
    assert depth.reconstruction is not None, depth.reason
    obj_base = depth.reconstruction.object_points_base
    assert len(obj_base) >= 20
    np.testing.assert_allclose(np.median(obj_base[:, 2]), 0.3, atol=0.006)
    # Depth carving: the visual hull with the recorded depth carves the free space in front of the
    # object, so no object point is left nearer the camera than the measured surface.
    hull = make_reconstructor(VisualHullConfig(min_points=4, cube_m=0.8, voxel_m=0.02)).reconstruct(frame, obs)
    no_depth = StereoFrame(0, 0.0, tuple(dataclasses.replace(f, depth_m=None) for f in frame.frames), frame.calibrations)
    plain = make_reconstructor(VisualHullConfig(min_points=4, cube_m=0.8, voxel_m=0.02)).reconstruct(no_depth, obs)
    assert hull.reconstruction is not None and plain.reconstruction is not None
    top_carved = hull.reconstruction.object_points_base[:, 2].max()
    top_plain = plain.reconstruction.object_points_base[:, 2].max()
    assert top_carved <= 0.3 + 0.02 < top_plain
