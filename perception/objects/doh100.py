"""A slot for the paper's 100DOH hand-object detector (Shan et al., "Understanding Human Hands in
Contact at Internet Scale"): it gives hand and in-contact object boxes, which would prompt the mask.

Not shipped: the detector needs its Faster R-CNN code and weights. A lab that has them implements
``Doh100Detector.detect`` (returning hand and object boxes per image) and sets
``perception.object.type: doh100`` with ``perception.object.weights``.
"""

from __future__ import annotations


import numpy as np
from numpy.typing import NDArray

from handover.errors import InputError, NotAvailableError, missing_file_reason
from handover.types import Box, Mask
from perception.config import ObjectConfig
from perception.hands.base import HandDetection
from perception.objects.base import ObjectDetection, ObjectSegmenter


class Doh100Detector(ObjectSegmenter):
    """Interface of the 100DOH backend: ``detect`` gives (hand box, object box) pairs in contact."""

    def __init__(self, cfg: ObjectConfig) -> None:
        if not cfg.weights:
            raise NotAvailableError("perception.object.type doh100 is not available: configure "
                                    "perception.object.weights with the 100DOH detector's checkpoint (and install its "
                                    "code); or use perception.object.type: grabcut")
        if (why := missing_file_reason(cfg.weights)) is not None:
            raise InputError(f"perception.object.weights: {cfg.weights} {why}")
        raise NotAvailableError("perception.object.type doh100: the 100DOH detector's code is not part of this "
                                "release; implement perception.objects.doh100.Doh100Detector.detect to plug it in")

    def detect(self, image: NDArray[np.uint8]) -> list[tuple[Box, Box]]:  # pragma: no cover - a slot
        raise NotImplementedError

    def segment(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask) -> ObjectDetection | None:  # pragma: no cover
        raise NotImplementedError
