"""The paper's hand-object detector, 100DOH (Shan et al., "Understanding Human Hands in Contact at
Internet Scale"), as the object backend: ``perception.object.type: doh100``.

``perception.object.weights`` names the authors' released checkpoint ``faster_rcnn_1_8_132028.pth``
(``{"model": state dict, "pooling_mode": ..., ...}``; see ``doh100_net`` for the layout). Per image
the detector gives hands (box, contact state, hand side, offset to the held object) and objects;
each hand in contact is linked to the object whose centre lies nearest the end of its offset (the
authors' rule). The segmenter takes the 100DOH hand that best overlaps the hand found by MediaPipe,
its linked object box, and segments inside that box: with FastSAM when
``perception.object.fastsam_weights`` names a FastSAM checkpoint (the paper's pipeline), otherwise
with GrabCut initialised from the box. Needs torchvision (its detection ops); nothing is downloaded.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.errors import InputError, NotAvailableError, missing_file_reason
from core.types import Box, Mask
from perception.config import ObjectConfig
from perception.hands.base import HandDetection
from perception.objects.base import ObjectDetection, ObjectSegmenter, finish_mask
from perception.objects.doh100_net import CONTACT_STATES, HAND_CLASS, OBJECT_CLASS, PIXEL_MEANS_BGR, HandObjectNet

log = logging.getLogger(__name__)

OFFSET_SCALE_PX = 1000.0  # the offset head's magnitude x this is the hand-to-object distance (px)
_CACHE: dict[tuple[str, str], Any] = {}  # (path, device) -> loaded net: the views share one model
_CACHE_LOCK = threading.Lock()


@dataclass(frozen=True)
class HandObject:
    """One detected hand (image pixels) and, when it is in contact, the object it is linked to."""

    hand_box: Box
    hand_score: float
    contact: str  # "none" | "self" | "other" | "portable" | "stationary"
    side: str  # "left" | "right"
    offset_px: tuple[float, float]  # from the hand box centre towards the object
    object_box: Box | None
    object_score: float


def require_torchvision() -> None:
    """Raises NotAvailableError naming the fix when torchvision (its detection ops) cannot be imported."""
    try:
        import torchvision.ops  # noqa: F401
    except Exception as exc:  # ImportError, or a torch/torchvision build mismatch (RuntimeError)
        raise NotAvailableError(
            f"perception.object.type doh100 needs torchvision's detection ops, which cannot be imported ({exc}); "
            f"install the torchvision that matches this torch (make installs the pair), or use "
            f"perception.object.type: grabcut") from None


def load_doh100(path: str | Path, device: str = "cpu") -> Any:
    """The 100DOH network with the checkpoint's weights, in eval mode on ``device``.

    Raises NotAvailableError (no weights configured, no torchvision) or InputError (missing file,
    not a checkpoint, or a state dict of another layout: the first differing keys are named).
    """
    if not str(path):
        raise NotAvailableError("perception.object.type doh100 needs perception.object.weights: the 100DOH "
                                "checkpoint faster_rcnn_1_8_132028.pth (nothing is downloaded); or use "
                                "perception.object.type: grabcut, which needs no weights")
    path = Path(path)
    if (why := missing_file_reason(path)) is not None:
        raise InputError(f"perception.object.weights: {path} {why} (copy the 100DOH checkpoint "
                         f"faster_rcnn_1_8_132028.pth there)")
    require_torchvision()
    key = (str(path.resolve()), device)
    with _CACHE_LOCK:
        if key not in _CACHE:
            _CACHE[key] = _build(path, device)
        return _CACHE[key]


def _build(path: Path, device: str) -> Any:
    import torch

    try:
        # weights_only: a checkpoint is data (tensors, numbers, strings), never code to run.
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(f"perception.object.weights: {path} is not a readable torch checkpoint ({exc})") from None
    state = ckpt.get("model") if isinstance(ckpt, dict) else None
    if not isinstance(state, dict):
        raise InputError(f"perception.object.weights: {path} has no 'model' state dict (is it the 100DOH "
                         f"checkpoint faster_rcnn_1_8_132028.pth?)")
    state = {k.removeprefix("module."): v for k, v in state.items()}  # saved from DataParallel
    pooling = str(ckpt.get("pooling_mode", "align"))
    agnostic = state.get("RCNN_bbox_pred.weight", torch.empty(0)).shape[:1] == (4,)
    try:
        net = HandObjectNet(class_agnostic=agnostic, pooling_mode=pooling)
    except ValueError as exc:
        raise InputError(f"perception.object.weights: {path}: {exc}") from None
    _load_state(net, state, path)
    return net.to(device).eval()


def _load_state(net: Any, state: dict[str, Any], path: Path) -> None:
    own = net.state_dict()
    # BatchNorm's num_batches_tracked counters came with torch 0.4.1; either way they are unused.
    optional = {k for k in own if k.endswith("num_batches_tracked")}
    missing = sorted(set(own) - set(state) - optional)
    extra = sorted(k for k in set(state) - set(own) if not k.endswith("num_batches_tracked"))
    wrong = sorted(k for k in set(own) & set(state) if tuple(own[k].shape) != tuple(state[k].shape))
    if missing or extra or wrong:
        parts = [f"{name} {', '.join(keys[:3])}{' ...' if len(keys) > 3 else ''}"
                 for name, keys in (("missing", missing), ("unexpected", extra), ("wrong shape", wrong)) if keys]
        raise InputError(f"perception.object.weights: {path} is not a 100DOH ResNet-101 checkpoint "
                         f"({'; '.join(parts)})")
    net.load_state_dict({k: v for k, v in state.items() if k in own}, strict=False)


class Doh100Detector:
    """Hands and objects in one image. ``detect`` blocks for one forward pass (seconds on a CPU)."""

    def __init__(self, cfg: ObjectConfig, net: Any = None) -> None:
        self.cfg = cfg
        self.net = net if net is not None else load_doh100(cfg.weights, cfg.device)

    def _blob(self, image_rgb: NDArray[np.uint8]) -> tuple[Any, float]:
        import torch

        h, w = image_rgb.shape[:2]
        scale = self.cfg.doh100_short_side_px / min(h, w)
        if round(scale * max(h, w)) > self.cfg.doh100_max_side_px:
            scale = self.cfg.doh100_max_side_px / max(h, w)
        bgr = image_rgb[..., ::-1].astype(np.float32) - np.asarray(PIXEL_MEANS_BGR, np.float32)
        bgr = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        blob = torch.from_numpy(np.ascontiguousarray(bgr.transpose(2, 0, 1)))[None]
        return blob.to(self.cfg.device), scale

    def detect(self, image_rgb: NDArray[np.uint8]) -> list[HandObject]:
        """Hands above ``doh100_hand_thresh`` (best first) with their linked objects."""
        blob, scale = self._blob(image_rgb)
        raw = self.net(blob, self.cfg.doh100_proposals)
        hands = _class_dets(raw, HAND_CLASS, self.cfg.doh100_hand_thresh, self.cfg.doh100_nms_iou, scale)
        objects = _class_dets(raw, OBJECT_CLASS, self.cfg.doh100_object_thresh, self.cfg.doh100_nms_iou, scale)
        obj_boxes = objects[0]
        links = link_objects(hands[0], hands[2], hands[3], obj_boxes)
        out = []
        for i in range(len(hands[0])):
            mag, ux, uy = (float(v) for v in hands[3][i])
            j = links[i]
            out.append(HandObject(
                hand_box=tuple(float(v) for v in hands[0][i]), hand_score=float(hands[1][i]),
                contact=CONTACT_STATES[int(hands[2][i])], side="right" if hands[4][i] > 0.5 else "left",
                offset_px=(OFFSET_SCALE_PX * mag * ux, OFFSET_SCALE_PX * mag * uy),
                object_box=tuple(float(v) for v in obj_boxes[j]) if j >= 0 else None,
                object_score=float(objects[1][j]) if j >= 0 else 0.0))
        return out


def _class_dets(raw: Any, cls: int, thresh: float, nms_iou: float,
                scale: float) -> tuple[NDArray[np.float64], ...]:
    """One class's detections, best first, after NMS: boxes (image px), scores, contact, offset, side."""
    import torch
    from torchvision.ops import nms

    scores = raw.scores[:, cls]
    idx = torch.nonzero(scores > thresh).flatten()
    boxes = raw.boxes[:, 0 if raw.boxes.shape[1] == 1 else cls]
    if idx.numel():
        idx = idx[torch.argsort(scores[idx], descending=True)]
        idx = idx[nms(boxes[idx], scores[idx], nms_iou)]
    pick = [t[idx].detach().cpu().double().numpy() for t in (boxes, scores, raw.contact, raw.offset, raw.side)]
    pick[0] = pick[0].reshape(-1, 4) / scale
    return tuple(pick)


def link_objects(hand_boxes: NDArray[np.float64], contact: NDArray[np.float64], offset: NDArray[np.float64],
                 object_boxes: NDArray[np.float64]) -> list[int]:
    """For each hand, the index of its object or -1: a hand in contact (state > 0) takes the object
    whose box centre lies nearest its centre + 1000 x magnitude x unit offset (the authors' rule)."""
    if len(object_boxes) == 0:
        return [-1] * len(hand_boxes)
    centres = 0.5 * (object_boxes[:, :2] + object_boxes[:, 2:])
    out = []
    for box, state, (mag, ux, uy) in zip(hand_boxes, contact, offset):
        if state <= 0:
            out.append(-1)
            continue
        target = np.array([(box[0] + box[2]) / 2 + OFFSET_SCALE_PX * mag * ux,
                           (box[1] + box[3]) / 2 + OFFSET_SCALE_PX * mag * uy])
        out.append(int(np.argmin(np.sum((centres - target) ** 2, axis=1))))
    return out


def box_iou(a: Box, b: Box) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def grabcut_in_box(image_rgb: NDArray[np.uint8], box: Box, hand_mask: Mask, iterations: int,
                   work_px: int) -> NDArray[np.bool_]:
    """GrabCut initialised from a box (outside: background, the hand: definite background), at most
    ``work_px`` big around the box; the full-size foreground mask (all False when it degenerates)."""
    h, w = image_rgb.shape[:2]
    bx0, by0, bx1, by1 = (int(round(v)) for v in box)
    pad = max(4, int(0.25 * max(bx1 - bx0, by1 - by0)))
    x0, y0, x1, y1 = max(0, bx0 - pad), max(0, by0 - pad), min(w, bx1 + pad), min(h, by1 + pad)
    full = np.zeros((h, w), bool)
    if x1 - x0 < 8 or y1 - y0 < 8 or bx1 - bx0 < 2 or by1 - by0 < 2:
        return full
    s = min(1.0, work_px / max(x1 - x0, y1 - y0))
    sw, sh = max(8, int(round((x1 - x0) * s))), max(8, int(round((y1 - y0) * s)))
    crop = cv2.resize(image_rgb[y0:y1, x0:x1], (sw, sh), interpolation=cv2.INTER_AREA)
    gc = np.full((sh, sw), cv2.GC_BGD, np.uint8)
    r0, r1 = int((by0 - y0) * s), int(np.ceil((by1 - y0) * s))
    c0, c1 = int((bx0 - x0) * s), int(np.ceil((bx1 - x0) * s))
    gc[r0:r1, c0:c1] = cv2.GC_PR_FGD
    hand_small = cv2.resize(hand_mask[y0:y1, x0:x1].astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST)
    gc[hand_small > 0] = cv2.GC_BGD
    if not np.any(gc == cv2.GC_PR_FGD):
        return full
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # the same image gives the same mask
    try:
        cv2.grabCut(cv2.cvtColor(crop, cv2.COLOR_RGB2BGR), gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # a degenerate colour model (a flat box)
        return full
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
    full[y0:y1, x0:x1] = cv2.resize(fg, (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST) > 0
    return full


class Doh100Objects(ObjectSegmenter):
    """The object held by the MediaPipe hand: 100DOH's linked object box, segmented inside."""

    def __init__(self, cfg: ObjectConfig, detector: Doh100Detector | None = None, masker: Any = None) -> None:
        self.cfg = cfg
        self.detector = detector or Doh100Detector(cfg)
        if masker is None and cfg.fastsam_weights:
            from perception.objects.fastsam import FastSAMObjects, load_fastsam

            masker = FastSAMObjects(cfg, load_fastsam(cfg.fastsam_weights, "perception.object.fastsam_weights"))
        self.masker = masker
        self.last: list[HandObject] = []  # the latest detections, for logs and overlays

    def pick(self, found: list[HandObject], hand: HandDetection) -> HandObject | None:
        """The detected hand with a linked object that best overlaps the MediaPipe hand (None below
        ``doh100_min_hand_iou``)."""
        linked = [d for d in found if d.object_box is not None]
        if not linked:
            return None
        best = max(linked, key=lambda d: box_iou(d.hand_box, hand.box))
        return best if box_iou(best.hand_box, hand.box) >= self.cfg.doh100_min_hand_iou else None

    def segment(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask) -> ObjectDetection | None:
        self.last = self.detector.detect(image)
        chosen = self.pick(self.last, hand)
        if chosen is None or chosen.object_box is None:
            log.debug("doh100: %d hands, none with a linked object over the MediaPipe hand", len(self.last))
            return None
        if self.masker is not None:
            return self.masker.segment_in_box(image, chosen.object_box, hand, hand_mask)
        mask = grabcut_in_box(image, chosen.object_box, hand_mask, self.cfg.grabcut_iterations, self.cfg.work_px)
        x0, y0, x1, y1 = chosen.object_box
        hand_area = float(max(np.count_nonzero(hand_mask), 1))
        det = finish_mask(mask, hand_mask, hand_area, self.cfg.min_area_ratio, self.cfg.max_area_ratio,
                          ((x0 + x1) / 2, (y0 + y1) / 2))
        return ObjectDetection(det.box, det.mask, chosen.object_score) if det is not None else None
