"""The 100DOH hand-object detector: a random state dict in the released checkpoint's layout
(``faster_rcnn_1_8_132028.pth``: ``{"model": ..., "pooling_mode": ...}``), saved and loaded through
the real loader, run end to end on torchvision's detection ops.

The layout is built here independently of the backend: torchvision's ResNet-101 names the backbone
(conv1/bn1/layer1..3 are the reference's ``RCNN_base.0/1/4/5/6``, layer4 its ``RCNN_top.0``) and the
heads follow ddshan/hand_object_detector's lib/model (RPN with 12 anchors, 3 classes, the
extension_layer's contact/offset/side heads).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmarks.random_weights import authors_state_dict, save_checkpoint
from benchmarks.synthetic_hand import scene
from core.configbase import backend_config
from core.errors import InputError, NotAvailableError
from perception.config import HandConfig, ObjectConfig
from perception.hands.base import HandDetection, box_from_landmarks
from perception.hands.mask import hand_silhouette


def _torchvision_or_skip() -> None:
    try:
        import torchvision.ops  # noqa: F401
    except Exception as exc:  # ImportError, or "operator torchvision::nms does not exist" (a torch mismatch)
        pytest.skip(f"torchvision's detection ops cannot be imported beside this torch ({exc}); "
                    f"install the detectors as the README's 'Object backends' says")


def small_cfg(weights: str, **kw) -> ObjectConfig:
    # Small input and few proposals: ResNet-101 on 2 CPU cores; every score passes the tiny thresholds.
    base = dict(type="doh100", weights=weights, doh100_short_side_px=96, doh100_max_side_px=160, doh100_proposals=12,
                doh100_hand_thresh=1e-4, doh100_object_thresh=1e-4, doh100_min_hand_iou=0.0,
                min_area_ratio=0.001, max_area_ratio=100.0)
    base.update(kw)
    return backend_config(ObjectConfig, **base)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    _torchvision_or_skip()
    path = tmp_path_factory.mktemp("doh100") / "faster_rcnn_1_8_132028.pth"
    state = authors_state_dict(portable_bias=20.0)
    save_checkpoint(path, state)
    return path, state


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / u if u > 0 else 0.0


def test_the_released_layout_loads_and_detects_hands_linked_to_objects(checkpoint):
    from perception.objects.doh100 import OFFSET_SCALE_PX, Doh100Detector, load_doh100

    path, state = checkpoint
    net = load_doh100(str(path))
    own = net.state_dict()
    for key in ("RCNN_base.0.weight", "RCNN_base.6.22.conv3.weight", "RCNN_top.0.2.bn3.running_var",
                "RCNN_rpn.RPN_cls_score.weight", "extension_layer.hand_contact_state_layer.3.bias"):
        assert torch.equal(own[key], state[key]), key  # the file's tensors, not a fresh init
    img, _ = scene(160, 120, palm_px=25, wrist=(80.0, 95.0))
    found = Doh100Detector(small_cfg(str(path)), net=net).detect(img)
    assert found, "every score passes a 1e-4 threshold, so hands are found"
    scores = [d.hand_score for d in found]
    assert scores == sorted(scores, reverse=True)
    for i, d in enumerate(found):
        x0, y0, x1, y1 = d.hand_box
        assert 0 <= x0 <= x1 <= 160 and 0 <= y0 <= y1 <= 120  # back in image pixels
        assert d.side in ("left", "right")
        assert d.contact == "portable"  # the biased contact head: every hand holds something
        assert d.object_box is not None and 0 < d.object_score <= 1
        assert np.hypot(*d.offset_px) >= 0
        for e in found[i + 1:]:
            assert _iou(d.hand_box, e.hand_box) <= 0.3 + 1e-6  # per-class NMS at doh100_nms_iou
    # The link is the authors' rule: the object centre nearest the hand centre + the offset.
    d = found[0]
    target = 0.5 * (np.array(d.hand_box[:2]) + np.array(d.hand_box[2:])) + np.array(d.offset_px)
    objects = {e.object_box for e in found}
    nearest = min(objects, key=lambda b: np.hypot((b[0] + b[2]) / 2 - target[0], (b[1] + b[3]) / 2 - target[1]))
    assert d.object_box == nearest
    assert OFFSET_SCALE_PX == 1000.0


def test_a_checkpoint_of_another_layout_is_refused_naming_the_keys(checkpoint, tmp_path):
    from perception.objects.doh100 import load_doh100

    _, state = checkpoint
    broken = dict(state)
    del broken["RCNN_top.0.2.conv3.weight"]
    broken["RCNN_cls_score.weight"] = torch.zeros(81, 2048)  # a COCO head
    path = tmp_path / "other.pth"
    save_checkpoint(path, broken)
    with pytest.raises(InputError, match=r"perception.object.weights: .*missing RCNN_top.0.2.conv3.weight.*"
                                         r"wrong shape RCNN_cls_score.weight"):
        load_doh100(str(path))
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable torch checkpoint"):
        load_doh100(str(junk))
    with pytest.raises(InputError, match="does not exist"):
        load_doh100(str(tmp_path / "none.pth"))
    with pytest.raises(NotAvailableError, match="needs perception.object.weights"):
        load_doh100("")


def test_the_segmenter_takes_the_object_linked_to_the_mediapipe_hand(checkpoint):
    from perception.objects import make_object_segmenter

    path, _ = checkpoint
    img, lm = scene(160, 120, palm_px=25, wrist=(80.0, 95.0))
    hand = HandDetection(lm, None, "right", 0.9, box_from_landmarks(lm, 160, 120))
    hand_mask = hand_silhouette(lm, 160, 120, HandConfig())
    seg = make_object_segmenter(small_cfg(str(path)))
    det = seg.segment(img, hand, hand_mask)
    chosen = seg.pick(seg.last, hand)
    assert chosen is not None and chosen.object_box is not None
    assert chosen.hand_box == max((d.hand_box for d in seg.last), key=lambda b: _iou(b, hand.box))
    if det is not None:  # GrabCut on a random box may find nothing; what it finds obeys the box and the hand
        assert not np.any(det.mask & hand_mask)
        ys, xs = np.nonzero(det.mask)
        x0, y0, x1, y1 = chosen.object_box
        pad = max(4, int(0.25 * max(x1 - x0, y1 - y0))) + 1
        assert xs.min() >= x0 - pad and xs.max() <= x1 + pad and ys.min() >= y0 - pad and ys.max() <= y1 + pad
    # A MediaPipe hand elsewhere than every 100DOH hand: no pair, no object.
    strict = make_object_segmenter(small_cfg(str(path), doh100_min_hand_iou=0.99))
    assert strict.segment(img, hand, hand_mask) is None


def test_anchors_and_box_decoding_follow_the_reference():
    from perception.objects.doh100_net import decode_boxes, enlarge_rois, generate_anchors

    a = generate_anchors()
    assert a.shape == (12, 4)
    # py-faster-rcnn's generate_anchors about the (0, 0, 15, 15) cell, ratios 0.5/1/2 x scales 8..64.
    assert a[0].tolist() == [-84.0, -40.0, 99.0, 55.0]
    assert a[4].tolist() == [-56.0, -56.0, 71.0, 71.0]
    assert a[11].tolist() == [-344.0, -696.0, 359.0, 711.0]
    box = torch.tensor([[10.0, 20.0, 29.0, 59.0]])  # 20 x 40 with the +1 convention
    assert decode_boxes(box, torch.zeros(1, 4)).tolist() == [[10.0, 20.0, 30.0, 60.0]]
    moved = decode_boxes(box, torch.tensor([[0.5, -0.25, float(np.log(2.0)), 0.0]]))[0]
    assert moved.tolist() == pytest.approx([10.0, 10.0, 50.0, 50.0])  # centre (30, 30), 40 x 40
    grown = enlarge_rois(torch.tensor([[10.0, 10.0, 20.0, 30.0]]), 0.3, height=100, width=200)[0]
    assert grown.tolist() == pytest.approx([7.0, 4.0, 23.0, 36.0])
    # The reference clips x to the height (its im_info is (h, w)); the heads were trained so.
    assert enlarge_rois(torch.tensor([[10.0, 10.0, 20.0, 30.0]]), 0.3, height=21, width=200)[0, 2] == 21.0


def test_link_follows_the_offset_and_skips_hands_out_of_contact():
    from perception.objects.doh100 import link_objects

    hands = np.array([[100.0, 100.0, 140.0, 140.0], [300.0, 100.0, 340.0, 140.0]])
    objects = np.array([[150.0, 110.0, 170.0, 130.0], [40.0, 110.0, 60.0, 130.0]])  # right / left of hand 0
    left = np.array([[0.07, -1.0, 0.0], [0.07, -1.0, 0.0]])  # 70 px to the left
    assert link_objects(hands, np.array([3, 0]), left, objects) == [1, -1]
    right = np.array([[0.04, 1.0, 0.0], [0.04, 1.0, 0.0]])
    assert link_objects(hands, np.array([3, 1]), right, objects) == [0, 0]
    assert link_objects(hands, np.array([3, 3]), right, np.zeros((0, 4))) == [-1, -1]


def test_grabcut_in_a_box_finds_the_object_and_leaves_the_hand():
    from perception.objects.doh100 import grabcut_in_box

    img = np.full((120, 160, 3), (70, 80, 95), np.uint8)
    img[30:80, 60:100] = (30, 160, 60)  # the object
    hand = np.zeros((120, 160), bool)
    hand[60:90, 50:75] = True  # the hand holds its lower-left corner
    img[hand] = (224, 172, 140)
    mask = grabcut_in_box(img, (55.0, 25.0, 105.0, 85.0), hand, iterations=3, work_px=96)
    truth = np.zeros_like(hand)
    truth[30:80, 60:100] = True
    truth &= ~hand
    assert not np.any(mask & hand)
    assert np.count_nonzero(mask & truth) / np.count_nonzero(mask | truth) > 0.85
