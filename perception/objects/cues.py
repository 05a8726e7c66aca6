"""The default object backend (``object.type: cues``): candidate masks all round the hand, per view.

The landmarks of a small or occluded hand are often wrong, and a cup held from the side lies beside
the hand's box as often as beyond the fingertips, so nothing here trusts "where the fingers point".
In the hand's search region (``object.search_scale`` x its box, at most ``object.work_px``), a
GrabCut mask is built from the cues a static two-camera cell has:

- definite background: the region's border, the hand silhouette (dilated: it is drawn from the
  landmarks), the robot's gripper projected through the calibration (``robot_mask``), pixels equal
  to the background plate (``cameras.views[].background``) and pixels the person segmentation
  calls background (MediaPipe's selfie model: the person *with what they hold* is foreground for
  it, so it can only separate the person and the cup from the room, never the cup from the hand);
- probable foreground: a ring all round the hand silhouette (``object.cue_ring``; off: the old
  disc beyond the fingertips), pixels that differ from the plate, and the object's last position
  relative to the hand (temporal tracking, ``object.cue_tracking``);
- probable background elsewhere.

Each connected component of GrabCut's foreground outside the hand is a ``Candidate``, with a cost
from its own view: its size against the hand's, its distance to the hand, the part of it along the
forearm (beyond the wrist), the part of its outline on the region's border (an arm or a body runs
out of the region, a held cup does not), and, where those cues are on, its person probability, the
part that differs from the plate, and its distance to the tracked position. The views' candidates
are then chosen together by ``perception.objects.stereo_select.choose_pair``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import Mask
from perception.config import ObjectConfig
from perception.hands.base import MIDDLE_MCP, WRIST, HandDetection
from perception.hands.mask import palm_length_px
from perception.objects.base import ObjectDetection, ObjectSegmenter, mask_box, search_region
from perception.objects.grabcut import grip_seed

log = logging.getLogger(__name__)

Region = tuple[int, int, int, int]
SKIN_Y_SIGMA = 14.0  # brightness deviation floor of the skin model (8-bit): shading and highlights


@dataclass
class ViewCues:
    """What the observer knows about one view besides its image (each None where that cue is off or absent)."""

    background: NDArray[np.uint8] | None = None  # the empty cell's plate, RGB, the image's size
    person_prob: NDArray[np.float32] | None = None  # person probability, any size (covering the whole image)
    image_size: tuple[int, int] = (0, 0)  # (width, height) of the image person_prob covers
    robot_mask: NDArray[np.bool_] | None = None  # the robot's projection, the image's size


@dataclass(frozen=True)
class Candidate:
    """One object candidate in one view: its mask inside ``region`` (work resolution) and summary figures."""

    region: Region
    small: NDArray[np.bool_]  # the component at work resolution, the region's size scaled
    centroid_px: tuple[float, float]  # full-image pixels
    area_px: float  # full-image pixels
    cost: float  # this view's own cost (lower is better)

    image_size: tuple[int, int] = (0, 0)  # (width, height)

    def mask(self) -> ObjectDetection | None:
        """The full-image mask (the palm's core already removed), or None when nothing is left."""
        w, h = self.image_size
        x0, y0, x1, y1 = self.region
        full = np.zeros((h, w), bool)
        window = cv2.resize(self.small.astype(np.uint8), (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST) > 0
        full[y0:y1, x0:x1] = window
        box = mask_box(window)  # in the region only: a full-image scan costs milliseconds
        if box is not None:
            box = (box[0] + x0, box[1] + y0, box[2] + x0, box[3] + y0)
        return ObjectDetection(box, full, score=float(np.exp(-self.cost))) if box is not None else None


def _disc(shape: tuple[int, int], centre: NDArray[np.float64], radius: float) -> NDArray[np.bool_]:
    out = np.zeros(shape, np.uint8)
    cv2.circle(out, (int(round(centre[0])), int(round(centre[1]))), max(1, int(round(radius))), 1, -1)
    return out > 0


def _kernel(r: int) -> NDArray[np.uint8]:
    r = max(1, int(r))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


class CueObjects(ObjectSegmenter):
    """One view's cue-based candidates; keeps the tracked object position (relative to the hand)."""

    def __init__(self, cfg: ObjectConfig) -> None:
        self.cfg = cfg
        self._track: tuple[NDArray[np.float64], float] | None = None  # (offset / hand size, radius / hand size)
        self._missed = 0
        self._image_size = (0, 0)

    def reset(self) -> None:
        self._track = None
        self._missed = 0

    # ----------------------------------------------------------------- tracking
    def predicted(self, hand: HandDetection) -> tuple[NDArray[np.float64], float] | None:
        """Where the tracked object should be now (full pixels) and its radius, from the hand's box."""
        if self._track is None or not self.cfg.cue_tracking:
            return None
        offset, radius = self._track
        x0, y0, x1, y1 = hand.box
        size = max(x1 - x0, y1 - y0, 1.0)
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2]) + offset * size, radius * size

    def update_track(self, hand: HandDetection | None, chosen: Candidate | None) -> None:
        """Remember the chosen candidate relative to the hand; forget it after ``track_frames`` misses."""
        if hand is not None and chosen is not None:
            x0, y0, x1, y1 = hand.box
            size = max(x1 - x0, y1 - y0, 1.0)
            offset = (np.asarray(chosen.centroid_px) - np.array([(x0 + x1) / 2, (y0 + y1) / 2])) / size
            self._track = (offset, float(np.sqrt(chosen.area_px / np.pi)) / size)
            self._missed = 0
            return
        self._missed += 1
        if self._missed > self.cfg.track_frames:
            self._track = None

    # ----------------------------------------------------------------- candidates
    def segment(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask) -> ObjectDetection | None:
        """The single best candidate of this view (no stereo choice, no cues beyond the image)."""
        cands = self.candidates(image, hand, hand_mask, ViewCues())
        return min(cands, key=lambda c: c.cost).mask() if cands else None

    def candidates(self, image: NDArray[np.uint8], hand: HandDetection, hand_mask: Mask,
                   cues: ViewCues) -> list[Candidate]:
        """The candidates of one view, cheapest first (at most ``object.max_candidates``)."""
        h, w = image.shape[:2]
        self._image_size = (w, h)
        region = search_region(hand.box, self.cfg.search_scale, w, h)
        x0, y0, x1, y1 = region
        if x1 - x0 < 8 or y1 - y0 < 8:
            return []
        scale = min(1.0, self.cfg.work_px / max(x1 - x0, y1 - y0))
        sw, sh = max(8, int(round((x1 - x0) * scale))), max(8, int(round((y1 - y0) * scale)))
        sx, sy = sw / (x1 - x0), sh / (y1 - y0)
        crop = cv2.resize(image[y0:y1, x0:x1], (sw, sh), interpolation=cv2.INTER_AREA)
        hand_small = cv2.resize(hand_mask[y0:y1, x0:x1].astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST)
        lm = (hand.landmarks_px - np.array([x0, y0])) * np.array([sx, sy])
        palm = palm_length_px(lm)
        hand_d = cv2.dilate(hand_small, _kernel(round(0.08 * palm))) > 0
        core = _palm_core((sh, sw), lm, palm)
        if self.cfg.cue_skin:
            # The hand as seen: skin-coloured pixels near the drawn silhouette (whose capsules miss
            # or overrun a small hand); the drawn fingers over non-skin pixels are the held object.
            near = cv2.dilate(hand_small, _kernel(round(0.35 * palm))) > 0
            skin = near & skin_pixels(crop, core, lm)
            hand_d = skin | core
        sure_bg, seed = self._priors(crop, hand_d, core, lm, palm, region, (sx, sy), cues, hand)
        if self.cfg.cue_skin:
            seed |= (hand_small > 0) & ~hand_d
        gc = np.full((sh, sw), cv2.GC_PR_BGD, np.uint8)
        gc[seed & ~sure_bg] = cv2.GC_PR_FGD
        gc[sure_bg] = cv2.GC_BGD
        if not np.any(gc == cv2.GC_PR_FGD):
            return []
        if not self.cfg.cue_grabcut:
            fg = cv2.morphologyEx((gc == cv2.GC_PR_FGD).astype(np.uint8), cv2.MORPH_OPEN, _kernel(1))
            fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, _kernel(1))
            return self._components(fg, hand_small > 0, core, lm, palm, region, (sx, sy), cues, hand)
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        cv2.setRNGSeed(0)  # GrabCut's k-means initialisation: the same image gives the same mask
        try:
            cv2.grabCut(cv2.cvtColor(crop, cv2.COLOR_RGB2BGR), gc, None, bgd, fgd, self.cfg.grabcut_iterations,
                        cv2.GC_INIT_WITH_MASK)
        except cv2.error:  # a degenerate colour model (e.g. a flat region)
            return []
        # The fingers' capsules are drawn from the landmarks and often cover the held object (fingers
        # wrapped round a cup): only the palm's core is never the object, GrabCut's colours decide the rest.
        fg = (((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)) & ~(hand_d if self.cfg.cue_skin else core)).astype(np.uint8)
        return self._components(fg, hand_small > 0, core, lm, palm, region, (sx, sy), cues, hand)

    def _priors(self, crop: NDArray[np.uint8], hand_d: NDArray[np.bool_], core: NDArray[np.bool_],
                lm: NDArray[np.float64], palm: float, region: Region, s: tuple[float, float], cues: ViewCues,
                hand: HandDetection) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(definite background, probable-foreground seed) at work resolution."""
        sh, sw = crop.shape[:2]
        sure_bg = (hand_d if self.cfg.cue_skin else core).copy()
        b = max(1, int(0.03 * max(sw, sh)))
        sure_bg[:b, :] = sure_bg[-b:, :] = True
        sure_bg[:, :b] = sure_bg[:, -b:] = True
        if self.cfg.cue_ring:
            # Sized by the hand's box as well as the palm length: squeezed landmarks give a tiny palm.
            x0, y0, x1, y1 = hand.box
            size = max(palm, 0.5 * max(x1 - x0, y1 - y0) * s[0])
            ring = cv2.dilate(hand_d.astype(np.uint8), _kernel(round(0.45 * size))) > 0
            seed = ring & ~hand_d & ~_like_border(crop, b)
        else:
            centre, radius = grip_seed(lm)
            seed = _disc((sh, sw), centre, radius)
        plate = self._plate_diff(crop, region, cues)
        if plate is not None:
            sure_bg |= plate < self.cfg.background_diff
            seed |= (plate >= 2 * self.cfg.background_diff) & (cv2.dilate(seed.astype(np.uint8), _kernel(3)) > 0)
        person = self._person(region, (sw, sh), cues, hand_d)
        if person is not None:
            sure_bg |= person < self.cfg.person_min_prob
        if cues.robot_mask is not None:
            x0, y0, x1, y1 = region
            sure_bg |= cv2.resize(cues.robot_mask[y0:y1, x0:x1].astype(np.uint8), (sw, sh),
                                  interpolation=cv2.INTER_NEAREST) > 0
        pred = self.predicted(hand)
        if pred is not None:
            c, r = pred
            x0, y0 = region[0], region[1]
            seed |= _disc((sh, sw), (c - np.array([x0, y0])) * np.array(s), 0.7 * r * s[0])
        return sure_bg, seed

    def _plate_diff(self, crop: NDArray[np.uint8], region: Region, cues: ViewCues) -> NDArray[np.float32] | None:
        if cues.background is None or not self.cfg.cue_background:
            return None
        x0, y0, x1, y1 = region
        sh, sw = crop.shape[:2]
        plate = cv2.resize(cues.background[y0:y1, x0:x1], (sw, sh), interpolation=cv2.INTER_AREA)
        a = cv2.GaussianBlur(crop, (3, 3), 0).astype(np.int16)
        bpl = cv2.GaussianBlur(plate, (3, 3), 0).astype(np.int16)
        return np.abs(a - bpl).max(axis=2).astype(np.float32)

    def _person(self, region: Region, size: tuple[int, int], cues: ViewCues,
                hand_d: NDArray[np.bool_] | None = None) -> NDArray[np.float32] | None:
        """The person probability over the region; None where the cue is off or does not see the hand
        itself as the person (the model failed here: a hand without a body, an odd view)."""
        if cues.person_prob is None or not self.cfg.cue_person:
            return None
        prob = person_crop(cues.person_prob, region, size, cues.image_size)
        if hand_d is not None and np.any(hand_d) and float(prob[hand_d].mean()) < 0.5:
            return None
        return prob

    def _components(self, fg: NDArray[np.uint8], hand_small: NDArray[np.bool_], core: NDArray[np.bool_],
                    lm: NDArray[np.float64], palm: float, region: Region, s: tuple[float, float], cues: ViewCues,
                    hand: HandDetection) -> list[Candidate]:
        n, labels, stats, cents = cv2.connectedComponentsWithStats(fg, connectivity=8)
        if n <= 1:
            return []
        sh, sw = fg.shape
        hand_area = float(max(np.count_nonzero(hand_small), 1))
        order = np.argsort(-stats[1:, cv2.CC_STAT_AREA])[: 2 * self.cfg.max_candidates] + 1
        hand_dist = cv2.distanceTransform((~hand_small).astype(np.uint8), cv2.DIST_L2, 3)
        forearm = _forearm((sh, sw), lm, palm)
        border = np.zeros((sh, sw), bool)
        b = max(1, int(0.03 * max(sw, sh))) + 1
        border[:b, :] = border[-b:, :] = True
        border[:, :b] = border[:, -b:] = True
        person = self._person(region, (sw, sh), cues, hand_small)
        pred = self.predicted(hand)
        x0, y0 = region[0], region[1]
        out: list[Candidate] = []
        for k in order:
            area = float(stats[k, cv2.CC_STAT_AREA])
            ratio = area / hand_area
            if not (self.cfg.min_area_ratio <= ratio <= self.cfg.max_area_ratio):
                continue
            comp = labels == k
            cost = 0.4 * abs(np.log(ratio / 0.4))
            cost += 1.5 * float(hand_dist[comp].min()) / max(palm, 1.0)
            # Most of it under the drawn fingers: more likely the fingers themselves than what they hold.
            cost += 1.5 * max(0.0, float(np.count_nonzero(comp & hand_small)) / area - 0.6)
            cost += 2.0 * float(np.count_nonzero(comp & forearm)) / area
            outline = comp & ~(cv2.erode(comp.astype(np.uint8), _kernel(1)) > 0)
            cost += 3.0 * float(np.count_nonzero(outline & border)) / max(float(np.count_nonzero(outline)), 1.0)
            if person is not None:
                cost += 1.0 - float(person[comp].mean())
            c_full = (cents[k] + 0.5) / np.array(s) - 0.5 + np.array([x0, y0])
            if pred is not None:
                c, r = pred
                cost += 0.8 * min(float(np.linalg.norm(c_full - c)) / max(2.0 * r, 1.0), 3.0)
            out.append(Candidate(region, comp, (float(c_full[0]), float(c_full[1])), area / (s[0] * s[1]), cost,
                                 image_size=self._image_size))
        out.sort(key=lambda c: c.cost)
        return out[: self.cfg.max_candidates]


def _like_border(crop: NDArray[np.uint8], b: int, k: int = 3, max_dist: float = 18.0) -> NDArray[np.bool_]:
    """Pixels whose colour (Lab) is within ``max_dist`` of one of ``k`` clusters of the region's border
    (the background or the body around the hand): such ring pixels are no object seed."""
    lab = cv2.cvtColor(crop, cv2.COLOR_RGB2LAB).astype(np.float32)
    edge = np.concatenate([lab[:b].reshape(-1, 3), lab[-b:].reshape(-1, 3), lab[:, :b].reshape(-1, 3),
                           lab[:, -b:].reshape(-1, 3)])
    if len(edge) < k:
        return np.zeros(crop.shape[:2], bool)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 1.0)
    cv2.setRNGSeed(0)
    _, _, centres = cv2.kmeans(edge, k, None, crit, 1, cv2.KMEANS_PP_CENTERS)
    d = np.min(np.linalg.norm(lab.reshape(-1, 1, 3) - centres[None], axis=2), axis=1)
    return d.reshape(crop.shape[:2]) < max_dist


def skin_pixels(crop: NDArray[np.uint8], core: NDArray[np.bool_], lm: NDArray[np.float64],
                max_sigma: float = 2.5) -> NDArray[np.bool_]:
    """Pixels whose colour (YCrCb) is within ``max_sigma`` robust deviations of the hand's own skin,
    sampled in the palm's core and at the landmarks (the median keeps a few misplaced ones out).
    Brightness counts too, with a wider floor (shading): a white cup and a brown hand can share chroma."""
    ycc = cv2.cvtColor(crop, cv2.COLOR_RGB2YCrCb).astype(np.float32)
    sh, sw = crop.shape[:2]
    idx = np.clip(np.round(lm).astype(int), 0, [sw - 1, sh - 1])
    sample = np.concatenate([ycc[core], ycc[idx[:, 1], idx[:, 0]]])
    med = np.median(sample, axis=0)
    mad = np.median(np.abs(sample - med), axis=0) * 1.4826
    sigma = np.maximum(mad, np.array([SKIN_Y_SIGMA, 4.0, 4.0], np.float32))
    d = np.abs(ycc - med) / sigma
    return np.all(d < max_sigma, axis=2)


def _palm_core(shape: tuple[int, int], lm: NDArray[np.float64], palm: float) -> NDArray[np.bool_]:
    """The palm polygon (wrist and knuckles) shrunk by a tenth of the palm: skin, never the object."""
    out = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(out, cv2.convexHull(np.round(lm[[0, 1, 5, 9, 13, 17]]).astype(np.int32)), 1)
    r = int(round(0.1 * palm))
    if r > 0:
        out = cv2.erode(out, _kernel(r))
    return out > 0


def _forearm(shape: tuple[int, int], lm: NDArray[np.float64], palm: float) -> NDArray[np.bool_]:
    """A capsule from the wrist away from the middle knuckle (where the forearm and sleeve are)."""
    d = lm[WRIST] - lm[MIDDLE_MCP]
    n = float(np.linalg.norm(d))
    out = np.zeros(shape, np.uint8)
    if n < 1e-6:
        return out > 0
    a = lm[WRIST] + 0.25 * palm * d / n
    b = lm[WRIST] + 3.0 * palm * d / n
    cv2.line(out, tuple(int(v) for v in np.round(a)), tuple(int(v) for v in np.round(b)), 1,
             max(1, int(round(0.9 * palm))))
    return out > 0


def person_crop(prob: NDArray[np.float32], region: Region, size: tuple[int, int],
                image_size: tuple[int, int]) -> NDArray[np.float32]:
    """The person probability over ``region`` (pixels of an image of ``image_size`` = (w, h)), resized to ``size``."""
    ph, pw = prob.shape
    iw, ih = image_size
    x0, y0, x1, y1 = region
    fx, fy = (pw / iw, ph / ih) if iw and ih else (1.0, 1.0)
    a0, b0 = int(np.floor(x0 * fx)), int(np.floor(y0 * fy))
    a1, b1 = max(a0 + 1, int(np.ceil(x1 * fx))), max(b0 + 1, int(np.ceil(y1 * fy)))
    return cv2.resize(prob[b0:b1, a0:a1], size, interpolation=cv2.INTER_LINEAR)


__all__ = ["Candidate", "CueObjects", "ViewCues", "person_crop"]
