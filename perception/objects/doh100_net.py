"""The 100DOH hand-object detector's network (Shan et al., CVPR 2020), laid out like its released
checkpoint ``faster_rcnn_1_8_132028.pth`` so that file's ``model`` state dict loads key for key.

Faster R-CNN on a ResNet-101 (Caffe-style bottlenecks: the stride sits on the first 1x1 conv; the
stem's max-pool has no padding and rounds up), conv1..layer3 as ``RCNN_base`` (stride 16, 1024
channels), an RPN with 4 scales x 3 ratios = 12 anchors per cell, RoI pooling to 7x7, layer4 as
``RCNN_top`` (averaged to 2048), the box classifier (background, targetobject, hand) with per-class
box deltas, and the three hand heads of ``extension_layer``: the contact state (5 classes, from the
RoI enlarged by 0.3 on each side), the hand-to-object offset (magnitude + unit vector, same input)
and the hand side (left/right, from the plain RoI).

The detection ops are torchvision's (``roi_align``/``roi_pool``/``nms``): no custom CUDA build.
torchvision's NMS measures boxes without the +1 pixel of the original code, which moves the
suppression threshold by well under a pixel for hand-sized boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

CLASSES = ("__background__", "targetobject", "hand")
OBJECT_CLASS, HAND_CLASS = 1, 2
ANCHOR_SCALES = (8, 16, 32, 64)  # the authors' demo sets these (not the library default 8, 16, 32)
ANCHOR_RATIOS = (0.5, 1.0, 2.0)
FEAT_STRIDE = 16
POOLING_SIZE = 7
BBOX_STDS = (0.1, 0.1, 0.2, 0.2)  # the deltas were trained normalised by these (means 0)
PIXEL_MEANS_BGR = (102.9801, 115.9465, 122.7717)
RPN_PRE_NMS, RPN_POST_NMS, RPN_NMS_IOU = 6000, 300, 0.7  # the reference's TEST settings
PAD_RATIO = 0.3  # the contact and offset heads look at the RoI grown by this on each side
CONTACT_STATES = ("none", "self", "other", "portable", "stationary")  # 100DOH's N, S, O, P, F


class Bottleneck(nn.Module):
    """ResNet bottleneck with the stride on conv1 (the Caffe ResNet the checkpoint was trained from)."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, stride=stride, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + (self.downsample(x) if self.downsample is not None else x))


def _stage(inplanes: int, planes: int, blocks: int, stride: int) -> nn.Sequential:
    down = nn.Sequential(nn.Conv2d(inplanes, planes * 4, 1, stride=stride, bias=False), nn.BatchNorm2d(planes * 4))
    layers = [Bottleneck(inplanes, planes, stride, down)]
    layers += [Bottleneck(planes * 4, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


class RPN(nn.Module):
    """The region proposal head (``RCNN_rpn``): 3x3 conv to 512, then fg/bg scores and box deltas."""

    def __init__(self, din: int = 1024, num_anchors: int = len(ANCHOR_SCALES) * len(ANCHOR_RATIOS)) -> None:
        super().__init__()
        self.num_anchors = num_anchors
        self.RPN_Conv = nn.Conv2d(din, 512, 3, 1, 1, bias=True)
        self.RPN_cls_score = nn.Conv2d(512, num_anchors * 2, 1, 1, 0)
        self.RPN_bbox_pred = nn.Conv2d(512, num_anchors * 4, 1, 1, 0)

    def forward(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(fg probabilities (N, A, H, W), box deltas (N, 4A, H, W))."""
        x = F.relu(self.RPN_Conv(feat))
        score = self.RPN_cls_score(x)
        n, c, h, w = score.shape
        # The reference's reshape: channels [0, A) are background and [A, 2A) foreground, and the
        # softmax runs over that pair for each anchor.
        prob = F.softmax(score.view(n, 2, c // 2 * h, w), dim=1).view(n, c, h, w)
        return prob[:, self.num_anchors:], self.RPN_bbox_pred(x)


class HandHeads(nn.Module):
    """``extension_layer``: contact state, hand-to-object offset and hand side."""

    def __init__(self, dim: int = 2048) -> None:
        super().__init__()
        self.hand_contact_state_layer = nn.Sequential(nn.Linear(dim, 32), nn.ReLU(), nn.Dropout(p=0.5),
                                                      nn.Linear(32, len(CONTACT_STATES)))
        self.hand_dydx_layer = nn.Linear(dim, 3)
        self.hand_lr_layer = nn.Linear(dim, 1)

    def forward(self, feat: torch.Tensor, feat_padded: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(contact logits (R, 5), [magnitude, unit dx, unit dy] (R, 3), right-hand probability (R,))."""
        contact = self.hand_contact_state_layer(feat_padded)
        raw = self.hand_dydx_layer(feat_padded)
        # Trained as 0.1 x the unit vector (the magnitude apart); undo the 0.1 here.
        unit = F.normalize(raw[:, 1:], p=2, dim=1)
        offset = torch.cat([raw[:, :1], unit], dim=1)
        side = torch.sigmoid(self.hand_lr_layer(feat)).squeeze(1)
        return contact, offset, side


class HandObjectNet(nn.Module):
    """The whole detector; attribute names are the checkpoint's state-dict prefixes."""

    def __init__(self, class_agnostic: bool = False, pooling_mode: str = "align") -> None:
        super().__init__()
        if pooling_mode not in ("align", "pool"):
            raise ValueError(f"pooling mode {pooling_mode!r} is not supported (align or pool)")
        self.pooling_mode = pooling_mode
        self.RCNN_base = nn.Sequential(
            nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False), nn.BatchNorm2d(64), nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=2, padding=0, ceil_mode=True),
            _stage(64, 64, 3, 1), _stage(256, 128, 4, 2), _stage(512, 256, 23, 2))
        self.RCNN_top = nn.Sequential(_stage(1024, 512, 3, 2))
        self.RCNN_rpn = RPN(1024)
        self.RCNN_cls_score = nn.Linear(2048, len(CLASSES))
        self.RCNN_bbox_pred = nn.Linear(2048, 4 if class_agnostic else 4 * len(CLASSES))
        self.extension_layer = HandHeads(2048)
        self.register_buffer("anchors", torch.from_numpy(generate_anchors()).float(), persistent=False)

    def _pool(self, feat: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
        from torchvision.ops import roi_align, roi_pool

        if self.pooling_mode == "align":
            # sampling_ratio 0 (adaptive) and aligned=False: the maskrcnn-benchmark op the reference used.
            pooled = roi_align(feat, rois, (POOLING_SIZE, POOLING_SIZE), 1.0 / FEAT_STRIDE, 0, aligned=False)
        else:
            pooled = roi_pool(feat, rois, (POOLING_SIZE, POOLING_SIZE), 1.0 / FEAT_STRIDE)
        return self.RCNN_top(pooled).mean(3).mean(2)

    def proposals(self, feat: torch.Tensor, height: int, width: int, post_nms: int = RPN_POST_NMS) -> torch.Tensor:
        """RPN proposals (R, 4) in input pixels: top 6000 by score, NMS 0.7, the best ``post_nms``."""
        from torchvision.ops import nms

        prob, deltas = self.RCNN_rpn(feat)
        h, w = prob.shape[2:]
        ys, xs = torch.meshgrid(torch.arange(h, device=feat.device), torch.arange(w, device=feat.device), indexing="ij")
        shifts = (torch.stack([xs, ys, xs, ys], dim=-1).reshape(-1, 1, 4) * FEAT_STRIDE).to(feat.dtype)
        anchors = (self.anchors.view(1, -1, 4) + shifts).reshape(-1, 4)  # ordered (y, x, anchor)
        boxes = decode_boxes(anchors, deltas.permute(0, 2, 3, 1).reshape(-1, 4))
        boxes = clip_boxes(boxes, height, width)
        scores = prob.permute(0, 2, 3, 1).reshape(-1)
        order = torch.argsort(scores, descending=True)[:RPN_PRE_NMS]
        boxes, scores = boxes[order], scores[order]
        keep = nms(boxes, scores, RPN_NMS_IOU)[:post_nms]
        return boxes[keep]

    @torch.no_grad()
    def forward(self, blob: torch.Tensor, post_nms: int = RPN_POST_NMS) -> "RawDetections":
        """One image (1, 3, H, W), mean-subtracted BGR: per-RoI class scores, boxes and hand heads.

        Blocks for the forward pass: the RoI head (layer4 per proposal) costs most; fewer
        proposals (``post_nms``) make it faster on a CPU at some recall.
        """
        height, width = blob.shape[2:]
        feat = self.RCNN_base(blob)
        rois = self.proposals(feat, height, width, post_nms)
        padded = enlarge_rois(rois, PAD_RATIO, height, width)
        zeros = rois.new_zeros((rois.shape[0], 1))
        pooled = self._pool(feat, torch.cat([zeros, rois], dim=1))
        pooled_padded = self._pool(feat, torch.cat([zeros, padded], dim=1))
        scores = F.softmax(self.RCNN_cls_score(pooled), dim=1)
        deltas = self.RCNN_bbox_pred(pooled).view(rois.shape[0], -1, 4) * rois.new_tensor(BBOX_STDS)
        boxes = torch.stack([clip_boxes(decode_boxes(rois, deltas[:, k]), height, width)
                             for k in range(deltas.shape[1])], dim=1)
        contact, offset, side = self.extension_layer(pooled, pooled_padded)
        return RawDetections(scores, boxes, contact.argmax(1), offset, side)


@dataclass(frozen=True)
class RawDetections:
    """Per RoI, in input pixels: class probabilities (R, 3), boxes (R, 3 or 1, 4), contact state (R,),
    [magnitude, unit dx, unit dy] (R, 3), right-hand probability (R,)."""

    scores: torch.Tensor
    boxes: torch.Tensor
    contact: torch.Tensor
    offset: torch.Tensor
    side: torch.Tensor


def generate_anchors(base_size: int = FEAT_STRIDE, ratios: tuple[float, ...] = ANCHOR_RATIOS,
                     scales: tuple[int, ...] = ANCHOR_SCALES) -> NDArray[np.float64]:
    """The py-faster-rcnn anchors (A, 4) about the cell (0, 0)..(15, 15): ratio-major, scale-minor order."""
    w = h = float(base_size)
    cx = cy = 0.5 * (base_size - 1)
    out = []
    for r in ratios:
        ws = np.round(np.sqrt(w * h / r))
        hs = np.round(ws * r)
        for s in scales:
            aw, ah = ws * s, hs * s
            out.append([cx - 0.5 * (aw - 1), cy - 0.5 * (ah - 1), cx + 0.5 * (aw - 1), cy + 0.5 * (ah - 1)])
    return np.asarray(out)


def decode_boxes(boxes: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Apply (dx, dy, dw, dh) deltas to (x0, y0, x1, y1) boxes, with the reference's +1 pixel widths."""
    widths = boxes[:, 2] - boxes[:, 0] + 1.0
    heights = boxes[:, 3] - boxes[:, 1] + 1.0
    cx = boxes[:, 0] + 0.5 * widths + deltas[:, 0] * widths
    cy = boxes[:, 1] + 0.5 * heights + deltas[:, 1] * heights
    pw = torch.exp(deltas[:, 2]) * widths
    ph = torch.exp(deltas[:, 3]) * heights
    return torch.stack([cx - 0.5 * pw, cy - 0.5 * ph, cx + 0.5 * pw, cy + 0.5 * ph], dim=1)


def clip_boxes(boxes: torch.Tensor, height: int, width: int) -> torch.Tensor:
    x = boxes[:, 0::2].clamp(0, width - 1)
    y = boxes[:, 1::2].clamp(0, height - 1)
    return torch.stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1]], dim=1)


def enlarge_rois(rois: torch.Tensor, ratio: float, height: int, width: int) -> torch.Tensor:
    """RoIs grown by ``ratio`` x their size on each side, clipped as the reference clips them.

    The reference clips x to the image height and y to its width (its im_info is (h, w)): the heads
    were trained on that, so it is kept; it only matters for boxes at the far right or bottom edge.
    """
    w = rois[:, 2] - rois[:, 0]
    h = rois[:, 3] - rois[:, 1]
    x0 = (rois[:, 0] - ratio * w).clamp(min=0)
    y0 = (rois[:, 1] - ratio * h).clamp(min=0)
    x1 = (rois[:, 2] + ratio * w).clamp(max=float(height))
    y1 = (rois[:, 3] + ratio * h).clamp(max=float(width))
    return torch.stack([x0, y0, x1, y1], dim=1)
