"""The person cue: MediaPipe's selfie segmentation (the landscape model ships in the mediapipe wheel).

It separates the person *and what they hold* from the room (wall, table, chair); it counts a held
cup as part of the person, so it can never separate the cup from the hand, only rule out the room.
It runs on the frame downscaled to the model's 256x144 input, once every
``object.person_every_frames`` frames per view (the views take turns), and the last mask is reused
in between, widened a little (the person moves between updates).
"""

from __future__ import annotations

import logging
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.errors import NotAvailableError

log = logging.getLogger(__name__)

INPUT_SIZE = (256, 144)  # the landscape model's input (w, h)


def _selfie_module() -> Any:
    try:
        from mediapipe.python.solutions import selfie_segmentation
    except ImportError as exc:
        raise NotAvailableError(f"object.cue_person needs mediapipe 0.10.14 ({exc}); install it (see the Makefile) "
                                f"or set perception.object.cue_person: false") from None
    return selfie_segmentation


class PersonSegmenter:
    """One view's person probability map (144x256, float32 0..1). Not thread-safe: one per view."""

    def __init__(self, every_frames: int = 2, phase: int = 0) -> None:
        self._model = _selfie_module().SelfieSegmentation(model_selection=1)
        self.every_frames = max(1, int(every_frames))
        self._count = phase
        self._last: NDArray[np.float32] | None = None
        self.calls = 0

    def prob(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """The person probability of an RGB image (at the model's resolution); reuses the last one between runs."""
        run = self._last is None or self._count % self.every_frames == 0
        self._count += 1
        if not run:
            return self._last  # type: ignore[return-value]
        small = cv2.resize(image, INPUT_SIZE, interpolation=cv2.INTER_AREA)
        res = self._model.process(np.ascontiguousarray(small))
        self.calls += 1
        mask = np.asarray(res.segmentation_mask, dtype=np.float32)
        if self.every_frames > 1:  # stale between runs: widen by the motion of a few frames
            mask = cv2.dilate(mask, np.ones((5, 5), np.uint8))
        self._last = mask
        return mask

    def reset(self) -> None:
        self._last = None

    def close(self) -> None:
        try:
            self._model.close()
        except Exception:  # closing twice or after a failed start: nothing left to release
            log.debug("selfie segmentation close failed", exc_info=True)
