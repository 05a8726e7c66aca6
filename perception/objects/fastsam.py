"""FastSAM through ultralytics (imported only when chosen), prompted with a box and the hand.

``perception.object.type: fastsam`` with ``perception.object.weights`` naming a FastSAM checkpoint
(FastSAM-s.pt or FastSAM-x.pt, as ultralytics saves them). Nothing is downloaded: the file must be
there, and ultralytics runs offline with auto-install off.

The prompt: the object box (the hand's search region here; 100DOH's linked object box when the
doh100 backend uses FastSAM for its masks) and the hand as background points (the wrist and the
palm centre), so ultralytics keeps the mask that best fits the box and the masks clear of the hand.
Of those, the mask with most pixels in the box (hand taken out) and fewest outside it is the object.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.errors import InputError, NotAvailableError, missing_file_reason
from core.types import Box, Mask
from perception.config import ObjectConfig
from perception.hands.base import WRIST, HandDetection
from perception.objects.base import ObjectDetection, ObjectSegmenter, finish_mask, search_region

log = logging.getLogger(__name__)

PALM = (0, 5, 9, 13, 17)  # wrist and knuckles: their mean is the palm centre


def require_ultralytics() -> Any:
    """The ultralytics module, offline; NotAvailableError naming the fix when it cannot be imported."""
    # Before the first import: ultralytics reads these once. No hub calls, no pip installs at run time.
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "False")
    try:
        import ultralytics
    except Exception as exc:  # ImportError, or torchvision not matching torch (RuntimeError)
        raise NotAvailableError(f"perception.object.type fastsam needs the ultralytics package, which cannot be "
                                f"imported ({exc}); install it with make (pip install --no-deps ultralytics and "
                                f"a torchvision matching torch), or use perception.object.type: grabcut") from None
    return ultralytics


def load_fastsam(weights: str, key: str = "perception.object.weights") -> Any:
    """A FastSAM model from the checkpoint at ``weights``; errors name ``key`` (the config key)."""
    if not weights:
        raise NotAvailableError(f"perception.object.type fastsam needs {key} (a FastSAM-s.pt or FastSAM-x.pt "
                                f"file); or use perception.object.type: grabcut, which needs no weights")
    path = Path(weights)
    if (why := missing_file_reason(path)) is not None:
        raise InputError(f"{key}: {path} {why} (nothing is downloaded; copy the FastSAM checkpoint there)")
    ultralytics = require_ultralytics()
    try:
        model = ultralytics.FastSAM(str(path))
    except Exception as exc:
        raise InputError(f"{key}: {path} is not a FastSAM checkpoint ({type(exc).__name__}: {exc})") from None
    if getattr(model, "task", None) != "segment":
        raise InputError(f"{key}: {path} is a {model.task} model, not a FastSAM (segment) checkpoint")
    return model


class FastSAMObjects(ObjectSegmenter):
    def __init__(self, cfg: ObjectConfig, model: Any = None) -> None:
        self.cfg = cfg
        self.model = model if model is not None else load_fastsam(cfg.weights)
        self.last_candidates = 0  # masks ultralytics returned for the latest prompt (for logs)

    def segment(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask) -> ObjectDetection | None:
        h, w = image.shape[:2]
        return self.segment_in_box(image, search_region(hand.box, self.cfg.search_scale, w, h), hand, hand_mask)

    def segment_in_box(self, image: NDArray[np.uint8], box: Box, hand: HandDetection,
                       hand_mask: Mask) -> ObjectDetection | None:
        """The object inside ``box`` (x0, y0, x1, y1 px): one FastSAM pass over the image (blocks)."""
        h, w = image.shape[:2]
        x0, y0 = int(max(0, np.floor(box[0]))), int(max(0, np.floor(box[1])))
        x1, y1 = int(min(w, np.ceil(box[2]))), int(min(h, np.ceil(box[3])))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        lm = hand.landmarks_px
        points = [[float(v) for v in lm[WRIST]], [float(v) for v in lm[list(PALM)].mean(axis=0)]]
        results = self.model(np.ascontiguousarray(image[..., ::-1]), device=self.cfg.device, retina_masks=True,
                             imgsz=self.cfg.fastsam_imgsz, conf=self.cfg.fastsam_conf, iou=self.cfg.fastsam_iou,
                             bboxes=[[x0, y0, x1, y1]], points=points, labels=[0, 0], verbose=False)
        self.last_candidates = 0 if not results or results[0].masks is None else len(results[0].masks)
        if self.last_candidates == 0:
            log.debug("fastsam: no mask for the prompt box %s", (x0, y0, x1, y1))
            return None
        masks = results[0].masks.data.cpu().numpy() > 0.5
        if masks.shape[1:] != (h, w):
            import cv2

            masks = np.stack([cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
                              for m in masks])
        region = np.zeros((h, w), bool)
        region[y0:y1, x0:x1] = True
        scores = [np.count_nonzero(m & region & ~hand_mask) - np.count_nonzero(m & ~region) for m in masks]
        best = masks[int(np.argmax(scores))] & region
        hand_area = float(max(np.count_nonzero(hand_mask), 1))
        return finish_mask(best, hand_mask, hand_area, self.cfg.min_area_ratio, self.cfg.max_area_ratio,
                           ((x0 + x1) / 2, (y0 + y1) / 2))
