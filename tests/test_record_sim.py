"""The simulated cell through ``handover record`` and ``handover doctor``: the same factories as a run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from perception.cameras.recording import load_recording
from sim.cell import default_calibration

ROOT = Path(__file__).resolve().parent.parent
SMALL_VIEWS = "cameras.views=[{name: left, width: 320, height: 240, fps: 10}, {name: right, width: 320, height: 240, fps: 10}]"


def cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "handover", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_record_the_simulated_cell_and_dry_run_it_back(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    r = cli("record", "--out", str(rec), "--seconds", "3", "--set", "cameras.type=sim", "--set", SMALL_VIEWS,
            "--set", "cameras.record_format=png")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    info = load_recording(rec)
    assert info.names == ["left", "right"]
    for cam in info.cameras:
        # The MuJoCo cell's own calibration, as its renders were made with.
        truth = default_calibration(cam.calibration.name, 320, 240)
        np.testing.assert_allclose(cam.calibration.K, truth.K)
        np.testing.assert_allclose(cam.calibration.T_base_cam, truth.T_base_cam, atol=1e-9)
    left = sorted((rec / "left").glob("*.png"))
    right = sorted((rec / "right").glob("*.png"))
    assert len(left) == len(right) >= 5  # paired frames only, both views of every exposure
    image = cv2.imread(str(left[-1]))
    assert image.shape == (240, 320, 3) and float(image.std()) > 10.0  # a rendered scene, not a blank frame
    stamps = np.loadtxt(rec / "left.timestamps.txt")
    np.testing.assert_allclose(stamps, np.loadtxt(rec / "right.timestamps.txt"))  # one exposure, both views

    out = tmp_path / "run"
    r = cli("run", "--dry-run", "--recording", str(rec), "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    observations = (out / "observations.jsonl").read_text().splitlines()
    assert len(observations) == len(left)  # lossless: every recorded frame was perceived
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"].endswith("end of stream")


def test_doctor_checks_the_simulated_cell_by_reading_its_cameras() -> None:
    r = cli("doctor", "--set", SMALL_VIEWS)
    assert r.returncode == 0, r.stdout + r.stderr[-2000:]
    rows = {line[6:].split()[0] + " " + line[6:].split()[1]: line for line in r.stdout.splitlines()}
    assert "sim camera delivers 320x240 frames" in rows["camera left"]
    assert "sim camera delivers 320x240 frames" in rows["camera right"]
    assert "MuJoCo cell with red_cup: physics at" in rows["sim world"]


def test_doctor_fails_a_simulated_cell_with_a_real_arm() -> None:
    r = cli("doctor", "--set", "robot.type=ur_rtde", "--set", "robot.host=127.0.0.1")
    assert r.returncode == 3 and "Traceback" not in r.stderr
    assert any(line.startswith("FAIL") and "robot.type sim" in line for line in r.stdout.splitlines())
