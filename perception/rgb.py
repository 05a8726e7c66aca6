"""The RGB observer: hand, wrist pose, object and the triangulation check on real camera images.

Per view (one loop over the views): MediaPipe hand -> landmark silhouette (hand mask) -> wrist pose
by PnP -> the held object's mask (excluding the hand). Across views: the wrist refined by
triangulating the landmarks when two or more views see the hand, and the paper's check - the
object-mask centroids triangulated, valid when they reproject within
``perception.triangulation.max_reprojection_px`` in every view. ``Observation.valid`` = a
hand-object pair in every view and the check passed.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from handover.errors import InputError
from handover.types import Box, CameraCalibration, CameraFrame, Mat4, Observation, StereoFrame, ViewObservation
from perception.config import CameraConfig, PerceptionConfig
from perception.hands import HandDetection, HandDetector, make_hand_detector
from perception.hands.mask import hand_silhouette
from perception.hands.pose import refine_wrist_by_triangulation, wrist_pose_pnp
from perception.objects import ObjectSegmenter, make_object_segmenter
from perception.observer import Observer
from perception.triangulation import triangulate_centroid

log = logging.getLogger(__name__)

STAGES = ("hand", "wrist pose", "object mask", "triangulation")


@dataclass
class ViewDetails:
    """What the observer found in one view, beyond the ``ViewObservation`` (for overlays and logs)."""

    camera: str
    hand: HandDetection | None = None
    wrist_pnp: Mat4 | None = None
    pnp_rms_px: float | None = None


class RGBObserver(Observer):
    """Hand and object perception on RGB images, one detector pair per view (created on first use).

    ``cfg``: the perception section; ``views``: the cameras' config (for each view's ``roi``).
    ``hand_factory`` / ``object_factory`` replace the configured backends (tests, other models).
    """

    def __init__(self, cfg: PerceptionConfig, views: Sequence[CameraConfig] = (), *,
                 hand_factory: Callable[[str], HandDetector] | None = None,
                 object_factory: Callable[[str], ObjectSegmenter] | None = None) -> None:
        self.cfg = cfg
        self._rois: dict[str, Box | None] = {v.name: (tuple(v.roi) if v.roi else None) for v in views}  # type: ignore[misc]
        self._hand_factory = hand_factory or (lambda name: make_hand_detector(cfg.hand, self._rois.get(name)))
        self._object_factory = object_factory or (lambda name: make_object_segmenter(cfg.object))
        self._hands: dict[str, HandDetector] = {}
        self._objects: dict[str, ObjectSegmenter] = {}
        self.timings_s: dict[str, float] = {}  # the last frame's time per stage (benchmark, logs)
        self.details: list[ViewDetails] = []  # the last frame's per-view details
        self.hand_points_base: np.ndarray | None = None  # the last fused 3-D landmarks (21, 3)

    @classmethod
    def from_config(cls, cfg: object) -> "RGBObserver":
        """From the whole ``HandoverConfig`` (perception and cameras sections)."""
        return cls(cfg.perception, cfg.cameras.views)  # type: ignore[attr-defined]

    def warm_up(self, names: Sequence[str]) -> None:
        """Load every view's models now (raises ``NotAvailableError`` for a missing backend at start)."""
        for n in names:
            self._detectors(n)

    def _detectors(self, name: str) -> tuple[HandDetector, ObjectSegmenter]:
        if name not in self._hands:
            self._hands[name] = self._hand_factory(name)
            self._objects[name] = self._object_factory(name)
        return self._hands[name], self._objects[name]

    # ------------------------------------------------------------------ one frame
    def observe(self, frame: StereoFrame) -> Observation:
        t = dict.fromkeys(STAGES, 0.0)
        views: list[ViewObservation] = []
        details: list[ViewDetails] = []
        for cam_frame, calib in zip(frame.frames, frame.calibrations):
            vo, det = self._observe_view(cam_frame, calib, t)
            views.append(vo)
            details.append(det)
        t0 = time.perf_counter()
        fused = self._fuse_wrist(frame.calibrations, views, details)
        t["wrist pose"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        tri = triangulate_centroid([(c, v.object_mask) for c, v in zip(frame.calibrations, views)],
                                   self.cfg.triangulation.max_reprojection_px)
        t["triangulation"] += time.perf_counter() - t0
        valid = bool(views) and all(v.has_pair for v in views) and tri.valid
        self.timings_s = t
        self.details = details
        return Observation(frame_index=frame.index, t_s=frame.t_s, views=tuple(views),
                           object_centroid_base=tri.point_base,
                           reprojection_px=tri.reprojection_px if tri.point_base is not None else (),
                           valid=valid, T_base_wrist=fused)

    def _observe_view(self, frame: CameraFrame, calib: CameraCalibration,
                      t: dict[str, float]) -> tuple[ViewObservation, ViewDetails]:
        image = frame.image
        if image.ndim != 3 or image.shape[:2] != (calib.height, calib.width):
            raise InputError(f"camera {calib.name}: image is {image.shape[1]}x{image.shape[0]} but its calibration "
                             f"is for {calib.width}x{calib.height}")
        hands, objects = self._detectors(calib.name)
        t0 = time.perf_counter()
        hand = hands.detect(image)
        hand_mask = hand_silhouette(hand.landmarks_px, calib.width, calib.height, self.cfg.hand) if hand else None
        t["hand"] += time.perf_counter() - t0
        det = ViewDetails(calib.name, hand)
        if hand is None or hand_mask is None:
            return ViewObservation(camera=calib.name), det
        t0 = time.perf_counter()
        if hand.world_m is not None:
            pose = wrist_pose_pnp(calib, hand.landmarks_px, hand.world_m, hand.handedness)
            if pose is not None:
                det.wrist_pnp, _, det.pnp_rms_px = pose
        t["wrist pose"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        obj = objects.segment(image, hand, hand_mask)
        t["object mask"] += time.perf_counter() - t0
        return ViewObservation(camera=calib.name, hand_box=hand.box, object_box=obj.box if obj else None,
                               hand_mask=hand_mask, object_mask=obj.mask if obj else None, T_base_wrist=det.wrist_pnp,
                               landmarks_px=hand.landmarks_px, handedness=hand.handedness), det

    def _fuse_wrist(self, calibs: Sequence[CameraCalibration], views: Sequence[ViewObservation],
                    details: Sequence[ViewDetails]) -> Mat4 | None:
        """Triangulated landmarks when two or more views see the hand; else the best single-view PnP."""
        seen = [i for i, d in enumerate(details) if d.hand is not None]
        self.hand_points_base = None
        if len(seen) >= 2:
            model = next((details[i].hand.world_m for i in seen if details[i].hand.world_m is not None), None)  # type: ignore[union-attr]
            votes = [details[i].hand.handedness for i in seen]  # type: ignore[union-attr]
            handedness = max(set(votes), key=votes.count)
            res = refine_wrist_by_triangulation([calibs[i] for i in seen],
                                                [details[i].hand.landmarks_px for i in seen],  # type: ignore[union-attr]
                                                model, handedness, self.cfg.hand.max_landmark_reprojection_px)
            if res is not None:
                self.hand_points_base = res[1]
                return res[0]
        poses = [(d.pnp_rms_px, d.wrist_pnp) for d in details if d.wrist_pnp is not None]
        if not poses:
            return None
        return min(poses, key=lambda p: p[0] if p[0] is not None else np.inf)[1]

    def reset(self) -> None:
        for h in self._hands.values():
            h.reset()
        for o in self._objects.values():
            o.reset()

    def close(self) -> None:
        for h in self._hands.values():
            h.close()
        for o in self._objects.values():
            o.close()
        self._hands.clear()
        self._objects.clear()
