"""A slot for FrankMocap's hand module (Rong et al.), the paper's hand-pose model.

Not shipped: it needs its code, SMPL-X/MANO models and weights. A lab that has them implements
``FrankMocapHands.detect`` (21 landmarks in MediaPipe's order, metric 3-D joints for ``world_m``)
and sets ``perception.hand.type: frankmocap`` with ``perception.hand.weights``.
"""

from __future__ import annotations


import numpy as np
from numpy.typing import NDArray

from handover.errors import InputError, NotAvailableError, missing_file_reason
from perception.config import HandConfig
from perception.hands.base import HandDetection, HandDetector


class FrankMocapHands(HandDetector):
    def __init__(self, cfg: HandConfig) -> None:
        if not cfg.weights:
            raise NotAvailableError("perception.hand.type frankmocap is not available: configure perception.hand.weights "
                                    "with FrankMocap's hand checkpoint (and install its code); or use "
                                    "perception.hand.type: mediapipe")
        if (why := missing_file_reason(cfg.weights)) is not None:
            raise InputError(f"perception.hand.weights: {cfg.weights} {why}")
        raise NotAvailableError("perception.hand.type frankmocap: FrankMocap's code is not part of this release; "
                                "implement perception.hands.frankmocap.FrankMocapHands.detect to plug it in")

    def detect(self, image: NDArray[np.uint8]) -> HandDetection | None:  # pragma: no cover - a slot
        raise NotImplementedError
