from __future__ import annotations

import json

import cv2
import numpy as np

from perception.config import PerceptionConfig
from perception.dry_run import ObservationLog, read_ply, write_ply
from perception.overlay import OverlayWriter
from perception.rgb import RGBObserver
from tests.perception_rgb.fakes import TruthHands
from tests.perception_rgb.test_hands_objects import MODEL, _scene


def _observe(stereo):
    frame, truths, _ = _scene(stereo)
    obs = RGBObserver(PerceptionConfig(), hand_factory=lambda n: TruthHands(truths[n], MODEL, 1280, 720)).observe(frame)
    return frame, obs


def test_observation_log_lines(tmp_path, stereo):
    frame, obs = _observe(stereo)
    with ObservationLog(tmp_path / "observations.jsonl") as log:
        log.write(obs)
        log.write(obs)
    lines = [json.loads(x) for x in (tmp_path / "observations.jsonl").read_text().splitlines()]
    assert len(lines) == 2
    rec = lines[0]
    assert set(rec) >= {"frame", "t_s", "views", "object_centroid_base", "reprojection_px", "valid"}
    assert rec["valid"] is True and len(rec["object_centroid_base"]) == 3 and len(rec["reprojection_px"]) == 2
    v = rec["views"][0]
    assert set(v) == {"name", "hand", "hand_box", "object_box", "wrist_base", "wrist_disagreement_m"} and len(v["hand_box"]) == 4
    from core.types import Observation, ViewObservation

    empty = Observation(3, 1.0, (ViewObservation("left"),))
    rec = ObservationLog(tmp_path / "b.jsonl").write(empty)
    assert rec["views"][0]["hand_box"] is None and rec["object_centroid_base"] is None and rec["valid"] is False


def test_ply_roundtrip(tmp_path):
    pts = np.random.default_rng(0).normal(size=(50, 3))
    write_ply(tmp_path / "a.ply", pts)
    np.testing.assert_allclose(read_ply(tmp_path / "a.ply"), pts, atol=1e-6)
    write_ply(tmp_path / "b.ply", np.zeros((0, 3)))
    assert read_ply(tmp_path / "b.ply").shape == (0, 3)


def test_overlays_mp4_and_png(tmp_path, stereo):
    frame, obs = _observe(stereo)
    png = OverlayWriter(tmp_path / "png", fmt="png")
    img = png.write(frame, obs, {"object": obs.object_centroid_base.reshape(1, 3)})
    assert img.shape == (360, 1280, 3) and (tmp_path / "png" / "000000.png").is_file()
    mp4 = OverlayWriter(tmp_path / "overlay.mp4", fmt="mp4")
    for _ in range(3):
        mp4.write(frame, obs)
    mp4.close()
    cap = cv2.VideoCapture(str(tmp_path / "overlay.mp4"))
    assert cap.read()[0]
    cap.release()
