"""The RGB chain on real and part-real footage: eval-perception, the wrist flags, the cue-based masks.

Data: tests/data/choc_handheld (a copy of ../shared/real/choc_handheld: rgb.png as a one-camera
recording, its glass mask (class 100) as 255), tests/data/lode_bottle (../shared/real/lode_bottle as
JPEGs, with colour-threshold masks of the green bottle), and benchmarks/footage.py's composite.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from handover.cli import main
from handover.config import load_config
from perception.config import PerceptionConfig
from perception.dry_run import observation_record
from perception.evaluation import evaluate
from perception.rgb import RGBObserver
from tests.perception_rgb.fakes import TruthHands
from tests.perception_rgb.test_hands_objects import MODEL, _scene

DATA = Path(__file__).resolve().parents[1] / "data"
REAL = Path(__file__).resolve().parents[2].parent / "shared" / "real"


def test_choc_handheld_glass_mask_against_its_ground_truth(tmp_path):
    res = evaluate(load_config(None, []), DATA / "choc_handheld", masks=DATA / "choc_handheld" / "masks",
                   out_dir=tmp_path)
    row = res.rows[0]
    assert row["cam_hand"] == 1 and row["cam_object"] == 1
    # Measured 0.11 (commit perc-a): the mask covers part of the glass; a wrong or empty mask gives 0.
    assert row["cam_iou"] >= 0.08
    assert {"frames.csv", "summary.json", "plots.png"} <= {p.name for p in tmp_path.iterdir()}


def test_lode_bottle_height_from_the_real_stereo_pair(tmp_path, capsys):
    rc = main(["eval-perception", "--recording", str(DATA / "lode_bottle"), "--masks",
               str(DATA / "lode_bottle" / "masks"), "--out", str(tmp_path)])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert abs(summary["ref_height_m_median"] - 0.295) <= 0.015
    assert summary["left_hand_rate"] == 0.0  # no hand in this pair: nothing is made up
    assert "ref_height_m_median" in capsys.readouterr().out


def test_eval_perception_bad_reference_is_input_error(tmp_path, capsys):
    bad = tmp_path / "ref.json"
    bad.write_text('[{"frame": 0, "centroid_base": [1, 2]}]')
    rc = main(["eval-perception", "--recording", str(DATA / "lode_bottle"), "--reference", str(bad),
               "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "centroid_base must be 3 finite numbers" in capsys.readouterr().err


def test_two_views_wrist_triangulated_and_a_disagreeing_view_reported(stereo):
    frame, truths, _ = _scene(stereo)
    # The right view's metric model is 60 % too big: its PnP puts the hand far behind the truth.
    models = {"left": MODEL, "right": MODEL * 1.6}
    obs_ = RGBObserver(PerceptionConfig(), hand_factory=lambda n: TruthHands(truths[n], models[n], 1280, 720))
    obs = obs_.observe(frame)
    assert obs.wrist_source == "triangulated"
    left, right = obs.views
    assert left.wrist_disagreement_m is not None and left.wrist_disagreement_m < 0.02
    assert right.wrist_disagreement_m > 0.10 and right.T_base_wrist is None  # reported, not used
    rec = observation_record(obs)
    assert rec["wrist_source"] == "triangulated" and rec["wrist_disagreeing_views"] == ["right"]
    assert rec["views"][1]["wrist_disagreement_m"] > 0.10


@pytest.mark.skipif(not (REAL / "lode_bottle").is_dir(), reason="../shared/real is not here")
def test_composite_handover_footage(tmp_path):
    """The composite of the real hand-held glass into the real stereo pair (benchmarks/footage.py)."""
    from benchmarks.footage import write_footage

    rec = write_footage(tmp_path / "rec", frames=16, empty_frames=0, real=REAL)
    res = evaluate(load_config(None, []), rec, rec / "reference.json", rec / "masks", write=False, heights=False)
    rows = res.rows
    assert sum(r["hand_all_views"] for r in rows) >= 0.7 * len(rows)
    assert sum(r["valid"] for r in rows) >= 0.3 * len(rows)
    assert res.summary["centroid_error_m_median"] <= 0.03
    errs = [r["centroid_error_m"] for r in rows if r["centroid_error_m"] is not None]
    assert np.median(errs) == pytest.approx(res.summary["centroid_error_m_median"])


def test_record_background_plate_and_the_observer_uses_it(tmp_path, capsys):
    """`handover record --background` on a recording source writes the median plate, which the
    observer reads from cameras.views[].background (a wrong size is bad input naming the key)."""
    rc = main(["record", "--background", "--frames", "1", "--out", str(tmp_path),
               "--set", "cameras.type=recording", "--set", f"cameras.recording={DATA / 'lode_bottle'}"])
    assert rc == 0
    plate = tmp_path / "background" / "left.png"
    assert plate.is_file() and "set cameras.views[0].background" in capsys.readouterr().out
    from perception.cameras.recording import load_recording
    from perception.config import CameraConfig
    from perception.rgb import load_plate

    calib = load_recording(DATA / "lode_bottle").cameras[0].calibration
    assert load_plate(plate, calib, "cameras.views[0].background").shape == (720, 1280, 3)
    obs_ = RGBObserver(PerceptionConfig(), [CameraConfig(name="left", background=str(DATA / "choc_handheld" / "cam" / "000000.png"))])
    from core.errors import InputError

    with pytest.raises(InputError, match=r"cameras.views\[0\].background: .* is 640x480 but camera left is 1280x720"):
        obs_._plate(calib)
