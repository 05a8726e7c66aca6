"""FastSAM through ultralytics (imported only when chosen), prompted with a box next to the hand.

``perception.object.type: fastsam`` with ``perception.object.weights`` naming a FastSAM checkpoint
(FastSAM-s.pt or FastSAM-x.pt). Nothing is downloaded: the file must be there.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handover.errors import InputError, NotAvailableError, missing_file_reason
from handover.types import Mask
from perception.config import ObjectConfig
from perception.hands.base import HandDetection
from perception.objects.base import ObjectDetection, ObjectSegmenter, finish_mask, search_region


def _load_fastsam(cfg: ObjectConfig) -> Any:
    if not cfg.weights:
        raise NotAvailableError("perception.object.type fastsam needs perception.object.weights (a FastSAM-s.pt or "
                                "FastSAM-x.pt file); or use perception.object.type: grabcut, which needs no weights")
    path = Path(cfg.weights)
    if (why := missing_file_reason(path)) is not None:
        raise InputError(f"perception.object.weights: {path} {why} (nothing is downloaded; copy the "
                         f"FastSAM checkpoint there)")
    try:
        from ultralytics import FastSAM
    except ImportError:
        raise NotAvailableError("perception.object.type fastsam needs the ultralytics package, which is not installed: "
                                "pip install ultralytics (or use perception.object.type: grabcut)") from None
    try:
        return FastSAM(str(path))
    except Exception as exc:
        raise InputError(f"perception.object.weights: {path} is not a FastSAM checkpoint ({exc})") from None


class FastSAMObjects(ObjectSegmenter):
    def __init__(self, cfg: ObjectConfig, model: Any = None) -> None:
        self.cfg = cfg
        self.model = model if model is not None else _load_fastsam(cfg)

    def segment(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask) -> ObjectDetection | None:
        h, w = image.shape[:2]
        x0, y0, x1, y1 = search_region(hand.box, self.cfg.search_scale, w, h)
        results = self.model(np.ascontiguousarray(image[..., ::-1]), device=self.cfg.device, retina_masks=True,
                             imgsz=self.cfg.fastsam_imgsz, conf=self.cfg.fastsam_conf, iou=self.cfg.fastsam_iou,
                             bboxes=[[x0, y0, x1, y1]], verbose=False)
        if not results or results[0].masks is None or len(results[0].masks) == 0:
            return None
        masks = results[0].masks.data.cpu().numpy() > 0.5
        if masks.shape[1:] != (h, w):
            import cv2

            masks = np.stack([cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0 for m in masks])
        region = np.zeros((h, w), bool)
        region[y0:y1, x0:x1] = True
        # The mask that overlaps the search box most once the hand is taken out.
        scores = [np.count_nonzero(m & region & ~hand_mask) - np.count_nonzero(m & ~region) for m in masks]
        best = masks[int(np.argmax(scores))] & region
        hand_area = float(max(np.count_nonzero(hand_mask), 1))
        return finish_mask(best, hand_mask, hand_area, self.cfg.min_area_ratio, self.cfg.max_area_ratio,
                           ((x0 + x1) / 2, (y0 + y1) / 2))
