"""Dry runs are lossless: every frame before a bad one is processed, a bad frame is skipped with a
warning naming its file (or ends the run, exit 2, with ``strict``), and every frame with a partner
within the sync tolerance is paired, whatever the two recordings' frame rates.

The recording cameras, their threads, the stereo sync and the runtime are the real ones; only the
perceiver is a stand-in that notes what it was given (the RGB chain is tested in test_dryrun.py).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from handover.app import Runtime
from handover.cell import Cell
from handover.config import load_config
from core.errors import ExitCode, InputError
from core.geometry import pose_from_vector
from handover.records import RunRecords
from core.types import HandoverTarget, Mat4, StereoFrame
from perception.cameras.factory import make_cameras
from perception.cameras.recording import recording_entry, write_recording_yaml
from perception.pipeline import Perceiver
from tests.fakes import FakeArm, FakeGripper
from tests.perception_rgb.conftest import make_calib

W, H = 64, 48


class NotingPerceiver(Perceiver):
    """Notes the camera frame indices of every stereo frame; slower than reading, like the chain."""

    def __init__(self) -> None:
        self.seen: list[tuple[int, ...]] = []

    def process(self, frame: StereoFrame, T_base_tcp: Mat4) -> HandoverTarget:
        time.sleep(0.003)
        self.seen.append(tuple(f.index for f in frame.frames))
        return HandoverTarget(t_s=frame.t_s, frame_index=frame.index, valid=False, reason="test")


def image(i: int) -> np.ndarray:
    return np.full((H, W, 3), i % 256, np.uint8)


def write_recording(root: Path, counts: dict[str, int], fps: dict[str, float], *, video: bool,
                    timestamps: bool = True) -> Path:
    root.mkdir(parents=True)
    entries = []
    for k, (name, n) in enumerate(counts.items()):
        calib = make_calib(name, np.array([0.0, 0.8 - 1.6 * k, 0.7]), width=W, height=H, f=50.0)
        if video:
            import imageio.v2 as iio

            with iio.get_writer(str(root / f"{name}.mp4"), format="FFMPEG", fps=fps[name], codec="libx264",
                                macro_block_size=2, pixelformat="yuv420p") as w:
                for i in range(n):
                    w.append_data(image(i))
            source = f"{name}.mp4"
        else:
            (root / name).mkdir()
            for i in range(n):
                cv2.imwrite(str(root / name / f"{i:06d}.png"), image(i))
            source = name
        extra = {}
        if timestamps:
            (root / f"{name}.timestamps.txt").write_text("".join(f"{i / fps[name]:.6f}\n" for i in range(n)))
            extra["timestamps"] = f"{name}.timestamps.txt"
        entries.append(recording_entry(calib, source, **extra))
    write_recording_yaml(root, min(fps.values()), entries)
    return root


def dry_run(tmp_path: Path, rec: Path, *extra: str,
            strict: bool = False) -> tuple[ExitCode | BaseException, NotingPerceiver, dict]:
    cfg = load_config(None, ["cameras.type=recording", f"cameras.recording={rec}", "perception.type=scripted",
                             "robot.type=sim", "gripper.type=sim", "run.trials=1000",
                             "cameras.playback_speed=0", f"cameras.strict_recording={str(strict).lower()}", *extra])
    cameras = make_cameras(cfg.cameras)  # as build_cell makes them
    perceiver = NotingPerceiver()
    cell = Cell(arm=FakeArm(pose_from_vector(cfg.task.home_pose)), gripper=FakeGripper(), cameras=cameras,
                perceiver=perceiver)
    out = tmp_path / "run"
    records = RunRecords(out, cfg, command="dry-run test")
    rt = Runtime(cfg, cell, records, lossless=True, end_of_stream_ok=True)
    try:
        result: ExitCode | BaseException = asyncio.run(rt.run())
    except InputError as exc:
        result = exc
    records.close()
    return result, perceiver, json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("video", [True, False], ids=["videos", "image-folders"])
def test_every_frame_with_a_partner_is_paired(tmp_path: Path, video: bool) -> None:
    """91 frames at 30 fps and 30 at 10 fps: each of the 30 has a partner at the same instant."""
    rec = write_recording(tmp_path / "rec", {"left": 91, "right": 30}, {"left": 30.0, "right": 10.0}, video=video)
    code, perceiver, summary = dry_run(tmp_path, rec)
    assert code == ExitCode.OK
    assert summary["cameras"]["frames_per_camera"] == {"left": 91, "right": 30}
    assert summary["cameras"]["stereo_frames"] == 30
    assert perceiver.seen == [(3 * j, j) for j in range(30)]  # each with its own partner, in order


def write_bad_frame(rec: Path, name: str, index: int) -> Path:
    bad = sorted((rec / name).iterdir())[index]
    bad.write_bytes(b"not a png")
    return bad


def test_a_bad_frame_is_skipped_with_a_warning_naming_its_file(tmp_path: Path,
                                                               caplog: pytest.LogCaptureFixture) -> None:
    rec = write_recording(tmp_path / "rec", {"left": 60, "right": 60}, {"left": 30.0, "right": 30.0}, video=False)
    bad = write_bad_frame(rec, "left", 45)
    with caplog.at_level(logging.WARNING):
        code, perceiver, summary = dry_run(tmp_path, rec)
    assert code == ExitCode.OK
    assert perceiver.seen == [(i, i) for i in range(60) if i != 45]  # all but the bad one, none lost
    assert summary["cameras"]["stereo_frames"] == 59
    assert any(str(bad) in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records)


def test_strict_ends_at_a_bad_frame_after_processing_every_frame_before_it(tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "rec", {"left": 60, "right": 60}, {"left": 30.0, "right": 30.0}, video=False)
    bad = write_bad_frame(rec, "left", 45)
    err, perceiver, summary = dry_run(tmp_path, rec, strict=True)
    assert isinstance(err, InputError) and str(bad) in str(err)
    assert perceiver.seen[:45] == [(i, i) for i in range(45)]
    assert str(bad) in summary["stopped_by"] and "camera left: camera left" not in summary["stopped_by"]


def test_a_dry_run_is_done_when_its_recording_ends_even_after_aborted_trials(tmp_path: Path) -> None:
    """Nobody to hand to in a recording: trials abort on the no-pair rule; the run still ends at
    the end of the recording, exit 0, every frame processed."""
    rec = write_recording(tmp_path / "rec", {"left": 40, "right": 40}, {"left": 10.0, "right": 10.0}, video=False)
    code, perceiver, summary = dry_run(tmp_path, rec, "task.no_object_timeout_s=0.05", "cameras.playback_speed=1")
    assert code == ExitCode.OK
    assert summary["trials"] and summary["trials"][0]["outcome"] == "aborted"
    assert perceiver.seen == [(i, i) for i in range(40)]
