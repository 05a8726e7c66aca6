"""MediaPipe Hands (the models ship in the mediapipe wheel) with a crop search for small hands.

A person 1-2 m from a 1280x720 camera shows a hand of ~60 px; MediaPipe's palm detector sees the
whole frame at 192x192, where that hand is ~10 px and is missed. So the detector runs on crops:

1. tracking: a square crop around the last detection (``crop_scale`` x the hand's size, at least
   ``min_crop_px``), kept still while the hand stays well inside it (so MediaPipe's own landmark
   tracking stays valid) and re-centred otherwise; a lost hand keeps its crop for ``track_frames``.
   One video-mode graph does all of it: while it holds the hand a call runs only the landmark model
   (the steady state, one call per view per frame); when it drops the hand it holds nothing, so the
   same crop given to it again runs its palm detector there (the retry), and a hand found by the
   search below is picked up by its palm detector on the next frame. Its graph is never restarted
   (``reset`` closes it and rebuilds the models: about as costly as three tracked calls);
2. search, when the crop does not hold the hand (while a lost hand's crop is kept, only every
   ``search_every_frames`` frames): the view's region of interest (``cameras.views[].roi``) or the
   full frame, then ``tiles_per_frame`` tiles of a grid of overlapping ``tile_px`` squares, taken
   round robin over the frames (so a small hand anywhere is found within a few frames at a bounded
   cost per frame).

MediaPipe labels handedness as if the image were mirrored (a selfie camera); the cameras here are
not, so the label is swapped unless ``hand.mirrored_input`` is set.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.errors import NotAvailableError
from core.types import Box
from perception.config import HandConfig
from perception.hands.base import HandDetection, HandDetector, box_from_landmarks

log = logging.getLogger(__name__)

Region = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), integer pixels


def _hands_module() -> Any:
    try:
        from mediapipe.python.solutions import hands as mp_hands
    except ImportError as exc:
        raise NotAvailableError(f"hand.type mediapipe needs mediapipe 0.10.14 ({exc}); install it with: "
                                f"pip install --no-deps mediapipe==0.10.14 (see the Makefile)") from None
    return mp_hands


def tile_regions(width: int, height: int, tile_px: int, overlap: float = 0.25) -> list[Region]:
    """Overlapping square tiles covering the image (one tile when the image is no bigger)."""
    side = int(min(tile_px, width, height))
    step = max(1, int(side * (1.0 - overlap)))

    def starts(n: int) -> list[int]:
        s = list(range(0, max(n - side, 0) + 1, step))
        if s[-1] + side < n:
            s.append(n - side)
        return s

    return [(x, y, x + side, y + side) for y in starts(height) for x in starts(width)]


def square_region(cx: float, cy: float, side: float, width: int, height: int) -> Region:
    """A square of ``side`` around (cx, cy), shifted (not shrunk) to lie inside the image where it fits."""
    s = int(round(min(side, width, height)))
    x0 = int(round(cx - s / 2))
    y0 = int(round(cy - s / 2))
    x0 = min(max(x0, 0), width - s)
    y0 = min(max(y0, 0), height - s)
    return x0, y0, x0 + s, y0 + s


class MediaPipeHands(HandDetector):
    """One view's hand detector. Not thread-safe: one instance per view, used from one thread."""

    def __init__(self, cfg: HandConfig, roi: Box | None = None) -> None:
        mp_hands = _hands_module()
        self.cfg = cfg
        self.roi = roi
        common = dict(max_num_hands=cfg.max_hands, model_complexity=cfg.model_complexity,
                      min_detection_confidence=cfg.min_detection_confidence)
        # Tracking runs MediaPipe in video mode on a (mostly still) crop; search in image mode.
        self._tracker = mp_hands.Hands(static_image_mode=False, min_tracking_confidence=cfg.min_tracking_confidence,
                                       **common)
        self._searcher = mp_hands.Hands(static_image_mode=True, **common)
        self._crop: Region | None = None
        self._tracking = False  # the video-mode graph holds a hand (its next call runs landmarks only)
        self._lost = 0
        self._tile = 0
        self._closed = False
        self.last: HandDetection | None = None
        self.calls = 0  # MediaPipe invocations (for the benchmark)

    # ------------------------------------------------------------------ search
    def detect(self, image: NDArray[np.uint8]) -> HandDetection | None:
        h, w = image.shape[:2]
        if self._crop is not None:
            held = self._tracking
            det = self._track(image)
            if det is None and held:
                # A small hand is often dropped by the video-mode tracker for one frame. Having
                # dropped it, the graph holds no hand, so the same crop again runs its palm detector
                # there (one extra call on a miss only, and no graph restart).
                det = self._track(image)
            if det is not None:
                self._follow(det, w, h)
                return det
            self._lost += 1
            if self._lost > self.cfg.track_frames or self.last is None:
                self._crop = None
                self.last = None
        if not self.search_due:
            return None
        for region in self._search_regions(w, h):
            det = self._run(self._searcher, image, region)
            if det is not None:
                self._start_tracking(det, w, h)
                return det
        return None

    @property
    def search_due(self) -> bool:
        """Whether this frame's wide search runs: always when nothing is tracked; while a lost hand's
        crop is kept, on its first lost frame and then every ``hand.search_every_frames``."""
        return self._crop is None or (self._lost - 1) % self.cfg.search_every_frames == 0

    def _track(self, image: NDArray[np.uint8]) -> HandDetection | None:
        assert self._crop is not None
        det = self._run(self._tracker, image, self._crop)
        self._tracking = det is not None
        return det

    def _start_tracking(self, det: HandDetection, w: int, h: int) -> None:
        """A hand found by the image-mode search: the tracker takes it up in a crop around it."""
        if self._tracking:  # it holds another hand, in another crop's coordinates (rare: see detect_in)
            self._tracker.reset()
            self._tracking = False
        self._crop = None
        self._follow(det, w, h)

    def detect_in(self, image: NDArray[np.uint8], regions: list[Region]) -> HandDetection | None:
        """Search only these regions (image mode); a hand found there is tracked from now on.

        The observer passes crops along the epipolar line of a hand another view sees: a small hand
        the tiles miss is found in the first frames."""
        h, w = image.shape[:2]
        for region in regions:
            det = self._run(self._searcher, image, region)
            if det is not None:
                self._start_tracking(det, w, h)
                return det
        return None

    def _search_regions(self, w: int, h: int) -> list[Region]:
        regions: list[Region] = []
        if self.roi is not None:
            x0, y0, x1, y1 = self.roi
            regions.append((max(0, int(x0)), max(0, int(y0)), min(w, int(x1)), min(h, int(y1))))
        elif self.cfg.full_frame:
            regions.append((0, 0, w, h))
        if self.cfg.tiles_per_frame > 0:
            bx0, by0, bx1, by1 = regions[0] if (self.roi is not None and regions) else (0, 0, w, h)
            tiles = [(x0 + bx0, y0 + by0, x1 + bx0, y1 + by0)
                     for x0, y0, x1, y1 in tile_regions(bx1 - bx0, by1 - by0, self.cfg.tile_px)]
            if len(tiles) > 1 or not regions:
                for _ in range(min(self.cfg.tiles_per_frame, len(tiles))):
                    regions.append(tiles[self._tile % len(tiles)])
                    self._tile += 1
        return regions

    def _follow(self, det: HandDetection, w: int, h: int) -> None:
        """Keep the tracking crop still while the hand is well inside it; re-centre it otherwise."""
        self.last = det
        self._lost = 0
        x0, y0, x1, y1 = det.box
        cx, cy, size = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0, 1.0)
        want = max(self.cfg.min_crop_px, self.cfg.crop_scale * size)
        crop = self._crop
        if crop is not None:
            side = crop[2] - crop[0]
            ccx, ccy = (crop[0] + crop[2]) / 2, (crop[1] + crop[3]) / 2
            inside = x0 >= crop[0] + 0.1 * side and x1 <= crop[2] - 0.1 * side and \
                y0 >= crop[1] + 0.1 * side and y1 <= crop[3] - 0.1 * side
            near = abs(cx - ccx) < 0.2 * side and abs(cy - ccy) < 0.2 * side
            if inside and near and 0.7 * want <= side <= 1.4 * want:
                return
        self._crop = square_region(cx, cy, want, w, h)

    # ------------------------------------------------------------------ one MediaPipe call
    def _run(self, hands: Any, image: NDArray[np.uint8], region: Region) -> HandDetection | None:
        x0, y0, x1, y1 = region
        crop = np.ascontiguousarray(image[y0:y1, x0:x1])
        if crop.shape[0] < 16 or crop.shape[1] < 16:
            return None
        self.calls += 1
        res = hands.process(crop)
        if not res.multi_hand_landmarks:
            return None
        ch, cw = crop.shape[:2]
        best: HandDetection | None = None
        for i, lms in enumerate(res.multi_hand_landmarks):
            px = np.array([[lm.x * cw + x0, lm.y * ch + y0] for lm in lms.landmark], dtype=np.float64)
            world = None
            if res.multi_hand_world_landmarks and i < len(res.multi_hand_world_landmarks):
                world = np.array([[lm.x, lm.y, lm.z] for lm in res.multi_hand_world_landmarks[i].landmark],
                                 dtype=np.float64)
            label, score = "right", 0.0
            if res.multi_handedness and i < len(res.multi_handedness):
                c = res.multi_handedness[i].classification[0]
                label, score = c.label.lower(), float(c.score)
            if not self.cfg.mirrored_input:
                label = {"left": "right", "right": "left"}.get(label, label)
            det = HandDetection(px, world, label, score, box_from_landmarks(px, image.shape[1], image.shape[0]))
            if best is None or self._prefer(det, best):
                best = det
        return best

    def _prefer(self, a: HandDetection, b: HandDetection) -> bool:
        """With several hands: the one nearest the tracked hand, else the configured one, else the bigger."""
        if self.last is not None:
            la = np.linalg.norm(a.landmarks_px[0] - self.last.landmarks_px[0])
            lb = np.linalg.norm(b.landmarks_px[0] - self.last.landmarks_px[0])
            return bool(la < lb)
        if self.cfg.prefer != "any" and (a.handedness == self.cfg.prefer) != (b.handedness == self.cfg.prefer):
            return a.handedness == self.cfg.prefer
        return a.size_px > b.size_px

    def reset(self) -> None:
        self._crop = None
        self.last = None
        self._lost = 0
        if not self._closed and self._tracking:
            self._tracker.reset()
        self._tracking = False

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._tracker.close()
            self._searcher.close()
