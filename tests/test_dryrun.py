"""The dry run: a recording folder through the real RGB chain, as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from perception.cameras.recording import record
from perception.config import CameraConfig, ScriptedCamerasConfig
from tests.perception_rgb.conftest import make_calib
from tests.perception_rgb.fakes import ArrayCamera
from benchmarks.synthetic_hand import scene

ROOT = Path(__file__).resolve().parent.parent
FRAMES = 12


def make_recording(tmp_path: Path) -> Path:
    calibs = [make_calib("left", np.array([0.0, 0.8, 0.7]), width=640, height=360, f=455.0),
              make_calib("right", np.array([0.0, -0.8, 0.7]), width=640, height=360, f=455.0)]
    cams = []
    for k, c in enumerate(calibs):
        imgs = [scene(640, 360, palm_px=60.0, wrist=(320.0 + 3 * i, 260.0), seed=i + 10 * k)[0] for i in range(FRAMES)]
        cams.append(ArrayCamera(c, imgs))
    cfg = ScriptedCamerasConfig(views=[CameraConfig(name=c.name, width=640, height=360) for c in calibs])
    out = tmp_path / "rec"
    summary = record(cfg, out, seconds=10.0, cameras=cams)
    assert summary.frames == FRAMES
    return out


def test_dry_run_processes_every_frame_and_ends_cleanly(tmp_path: Path) -> None:
    rec = make_recording(tmp_path)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "handover", "run", "--dry-run", "--recording", str(rec), "--out",
                        str(out)], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [json.loads(x) for x in (out / "observations.jsonl").read_text().splitlines()]
    assert len(lines) == FRAMES
    first = lines[0]
    assert set(first) >= {"frame", "t_s", "views", "object_centroid_base", "reprojection_px", "valid"}
    assert [v["name"] for v in first["views"]] == ["left", "right"]
    assert set(first["views"][0]) >= {"name", "hand", "hand_box", "object_box", "wrist_base"}
    assert (out / "overlay.mp4").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dry_run"]["observations"] == FRAMES
    assert summary["stopped_by"].endswith("end of stream")


def test_dry_run_with_a_missing_recording_is_exit_2(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "handover", "run", "--dry-run", "--recording", str(tmp_path / "nope"),
                        "--out", str(tmp_path / "run")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr


def test_a_frame_that_cannot_be_decoded_is_skipped_or_with_strict_ends_the_run(tmp_path: Path) -> None:
    calibs = [make_calib("left", np.array([0.0, 0.8, 0.7]), width=320, height=180, f=230.0),
              make_calib("right", np.array([0.0, -0.8, 0.7]), width=320, height=180, f=230.0)]
    cams = [ArrayCamera(c, [scene(320, 180, palm_px=40.0, seed=i)[0] for i in range(6)]) for c in calibs]
    cfg = ScriptedCamerasConfig(views=[CameraConfig(name=c.name, width=320, height=180) for c in calibs], record_format="png")
    rec = tmp_path / "rec"
    record(cfg, rec, seconds=10.0, cameras=cams)
    frames = sorted(p for p in rec.rglob("*.png") if "left" in str(p.relative_to(rec)))
    frames[3].write_bytes(b"not a png")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "handover", "run", "--dry-run", "--recording", str(rec), "--out",
                        str(out)], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"image {frames[3]} cannot be decoded; skipped" in r.stderr
    assert [json.loads(x)["frame"] for x in (out / "observations.jsonl").read_text().splitlines()] == list(range(5))
    strict = tmp_path / "strict"
    r = subprocess.run([sys.executable, "-m", "handover", "run", "--dry-run", "--strict", "--recording", str(rec),
                        "--out", str(strict)], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and f"image {frames[3]} cannot be decoded" in r.stderr
    assert len((strict / "observations.jsonl").read_text().splitlines()) == 3  # every frame before the bad one
    assert str(frames[3]) in json.loads((strict / "summary.json").read_text())["stopped_by"]
