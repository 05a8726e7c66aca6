"""``handover doctor`` checks every configured perception backend: the package imports, the weights
file exists and loads through the backend's real loader, and a failure names the key to set."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from perception.checks import backend_checks
from perception.config import PerceptionConfig

ROOT = Path(__file__).resolve().parents[2]


def _rows(**object_kw) -> dict[str, tuple[bool, str]]:
    cfg = PerceptionConfig(type="rgb", object=object_kw or {"type": "grabcut"})
    return {r.name: (r.ok, r.detail) for r in backend_checks(cfg)}


def test_the_default_rgb_backends_pass():
    pytest.importorskip("mediapipe")
    rows = _rows()
    assert rows["hand mediapipe"][0] and "mediapipe" in rows["hand mediapipe"][1]
    assert rows["object grabcut"] == (True, "GrabCut, no weights")


def test_missing_or_bad_weights_name_the_key(tmp_path):
    rows = _rows(type="fastsam")
    assert rows["object fastsam"][0] is False and "perception.object.weights" in rows["object fastsam"][1]
    rows = _rows(type="doh100", weights=str(tmp_path / "faster_rcnn_1_8_132028.pth"))
    ok, detail = rows["object doh100"]
    assert not ok and "perception.object.weights" in detail and "does not exist" in detail
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"junk")
    rows = _rows(type="doh100", weights=str(junk), fastsam_weights=str(tmp_path / "none.pt"))
    assert not rows["object doh100"][0]  # not readable, or no torchvision: either way it says what
    assert "perception.object.fastsam_weights" in rows["object doh100 masks (fastsam)"][1]
    cfg = PerceptionConfig(type="scripted", reconstruction={"type": "stereoho", "weights": str(junk)})
    (row,) = backend_checks(cfg)
    assert row.name == "reconstruction stereoho" and not row.ok
    assert "perception.reconstruction.weights" in row.detail


def test_a_loadable_100doh_checkpoint_passes(tmp_path):
    from benchmarks.random_weights import authors_state_dict, save_checkpoint
    from tests.perception_rgb.test_doh100 import _torchvision_or_skip

    _torchvision_or_skip()
    path = tmp_path / "faster_rcnn_1_8_132028.pth"
    save_checkpoint(path, authors_state_dict())
    ok, detail = _rows(type="doh100", weights=str(path))["object doh100"]
    assert ok and "loads" in detail


def test_doctor_prints_the_perception_rows_and_fails_on_a_missing_checkpoint(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "handover", "doctor", "--set", "perception.type=rgb",
                        "--set", "perception.object.type=doh100",
                        "--set", f"perception.object.weights={tmp_path / 'none.pth'}"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    assert "Traceback" not in r.stderr
    lines = r.stdout.splitlines()
    assert any(line.startswith("FAIL") and "object doh100" in line and "perception.object.weights" in line
               for line in lines), r.stdout
    assert any("hand mediapipe" in line for line in lines)
    assert r.returncode == 2  # a missing file is bad input, not a hardware fault
