"""FastSAM end to end: a randomly initialised FastSAM (YOLOv8-seg, one class) that ultralytics
builds from its own model definition and saves as a checkpoint, loaded by ``FastSAM(path)`` through
the backend, prompted with the search box and the hand through the real ultralytics call."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from benchmarks.random_weights import save_random_model
from benchmarks.synthetic_hand import scene
from core.errors import InputError
from perception.config import FastSAMObjectConfig, HandConfig
from perception.hands.base import HandDetection, box_from_landmarks
from perception.hands.mask import hand_silhouette
from perception.objects.base import search_region


def _ultralytics_or_skip(config_dir: Path):
    os.environ.setdefault("YOLO_CONFIG_DIR", str(config_dir))  # ultralytics writes its settings there
    os.environ.setdefault("YOLO_OFFLINE", "1")
    try:
        import ultralytics
    except Exception as exc:  # not installed, or torchvision not matching torch
        pytest.skip(f"ultralytics cannot be imported ({exc}); install the detectors as the README's 'Object backends' says")
    return ultralytics


@pytest.fixture(scope="module")
def fastsam_file(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fastsam")
    ultralytics = _ultralytics_or_skip(root / "settings")
    path = root / "FastSAM-rand.pt"
    save_random_model(ultralytics, path)
    return path


def _hand(width: int = 320, height: int = 240):
    img, lm = scene(width, height, palm_px=40, wrist=(150.0, 190.0))
    hand = HandDetection(lm, None, "right", 0.9, box_from_landmarks(lm, width, height))
    return img, hand, hand_silhouette(lm, width, height, HandConfig())


def test_a_random_fastsam_checkpoint_segments_through_ultralytics(fastsam_file):
    from perception.objects import make_object_segmenter

    # A random model's confidences are low: a low threshold keeps its masks as candidates.
    cfg = FastSAMObjectConfig(weights=str(fastsam_file), fastsam_imgsz=320, fastsam_conf=0.001,
                       min_area_ratio=0.001, max_area_ratio=100.0)
    seg = make_object_segmenter(cfg)
    assert type(seg.model).__name__ == "FastSAM" and seg.model.task == "segment"
    img, hand, hand_mask = _hand()
    det = seg.segment(img, hand, hand_mask)
    assert seg.last_candidates > 0  # the prompt left masks: the call went through ultralytics
    x0, y0, x1, y1 = search_region(hand.box, cfg.search_scale, 320, 240)
    assert det is not None  # seed 0's random model leaves masks that overlap the box beside the hand
    ys, xs = np.nonzero(det.mask)
    assert xs.min() >= x0 and xs.max() < x1 and ys.min() >= y0 and ys.max() < y1  # inside the prompt box
    assert not np.any(det.mask & hand_mask)
    assert det.box == (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
    # The same image gives the same answer (no hidden state between calls).
    again = seg.segment(img, hand, hand_mask)
    assert (det is None) == (again is None) and (det is None or np.array_equal(det.mask, again.mask))


def test_a_box_outside_the_image_gives_nothing(fastsam_file):
    from perception.objects.fastsam import FastSAMObjects

    seg = FastSAMObjects(FastSAMObjectConfig(weights=str(fastsam_file), fastsam_imgsz=160))
    img, hand, hand_mask = _hand()
    assert seg.segment_in_box(img, (400.0, 300.0, 500.0, 400.0), hand, hand_mask) is None


def test_a_checkpoint_of_another_task_or_no_checkpoint_is_refused(fastsam_file, tmp_path):
    from perception.objects.fastsam import load_fastsam

    import ultralytics

    detect = tmp_path / "yolo-detect.pt"
    save_random_model(ultralytics, detect, task="detect")
    with pytest.raises(InputError, match="perception.object.weights: .* not a FastSAM"):
        load_fastsam(str(detect))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="perception.object.fastsam_weights: .*is not a FastSAM checkpoint"):
        load_fastsam(str(junk), "perception.object.fastsam_weights")


def test_doh100_boxes_with_fastsam_masks_the_papers_pipeline(fastsam_file, tmp_path):
    pytest.importorskip("torchvision.ops")
    from perception.objects import make_object_segmenter
    from perception.objects.fastsam import FastSAMObjects
    from benchmarks.random_weights import authors_state_dict, save_checkpoint
    from tests.perception_rgb.test_doh100 import small_cfg

    ckpt = tmp_path / "faster_rcnn_1_8_132028.pth"
    save_checkpoint(ckpt, authors_state_dict(portable_bias=20.0))
    cfg = small_cfg(str(ckpt), fastsam_weights=str(fastsam_file), fastsam_imgsz=160, fastsam_conf=0.001)
    seg = make_object_segmenter(cfg)
    assert isinstance(seg.masker, FastSAMObjects)
    img, hand, hand_mask = _hand()
    det = seg.segment(img, hand, hand_mask)
    chosen = seg.pick(seg.last, hand)
    assert chosen is not None and chosen.object_box is not None
    assert seg.masker.last_candidates >= 0
    if det is not None:
        ys, xs = np.nonzero(det.mask)
        bx0, by0, bx1, by1 = chosen.object_box
        assert xs.min() >= np.floor(bx0) and xs.max() < np.ceil(bx1) and ys.min() >= np.floor(by0)
        assert not np.any(det.mask & hand_mask)
