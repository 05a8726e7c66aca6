"""The RGB observer: hand, wrist pose, object and the triangulation check on real camera images.

Per view: MediaPipe hand -> landmark silhouette (hand mask) -> the view's own wrist pose by PnP.
Across views: the wrist from the landmarks triangulated when two or more views see the hand
(``wrist_source`` "triangulated"); a view whose PnP wrist lies farther than
``perception.hand.max_wrist_disagreement_m`` from it is reported (``wrist_disagreement_m``) and its
pose dropped; only where one view sees the hand is its PnP used, flagged ``wrist_source`` "pnp"
(an 80 px hand gives PnP almost no depth). Then the held object: with ``object.type: cues`` each
view gives candidates all round the hand (``perception.objects.cues``, with the person, plate and
robot cues of that view) and the stereo cue picks one per view
(``perception.objects.stereo_select``); other backends give one mask per view. Finally the paper's
check - the object-mask centroids triangulated, valid when they reproject within
``perception.triangulation.max_reprojection_px`` in every view. ``Observation.valid`` = a
hand-object pair in every view and the check passed.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.types import Box, CameraCalibration, CameraFrame, Mat4, Observation, StereoFrame, ViewObservation
from perception.config import CameraConfig, PerceptionConfig
from perception.hands import HandDetection, HandDetector, make_hand_detector
from perception.hands.mask import hand_silhouette
from perception.hands.pose import refine_wrist_by_triangulation, wrist_pose_pnp
from perception.objects import ObjectDetection, ObjectSegmenter, make_object_segmenter
from perception.objects.cues import Candidate, CueObjects, ViewCues
from perception.observer import Observer
from perception.triangulation import mask_centroid, triangulate_centroid

log = logging.getLogger(__name__)

STAGES = ("hand", "wrist pose", "person", "robot", "object mask", "stereo choice", "triangulation")


@dataclass
class ViewDetails:
    """What the observer found in one view, beyond the ``ViewObservation`` (for overlays and logs)."""

    camera: str
    hand: HandDetection | None = None
    wrist_pnp: Mat4 | None = None
    pnp_rms_px: float | None = None
    hand_mask: np.ndarray | None = None
    candidates: tuple[Candidate, ...] = ()
    chosen: int | None = None


def load_plate(path: str | Path, calib: CameraCalibration, key: str) -> np.ndarray:
    """A background plate (RGB) for one view. Raises ``InputError`` naming ``key`` when it is unusable."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{key}: {path} is not a readable image (the empty cell's plate from "
                         f"`handover record --background`)")
    if img.shape[:2] != (calib.height, calib.width):
        raise InputError(f"{key}: {path} is {img.shape[1]}x{img.shape[0]} but camera {calib.name} is "
                         f"{calib.width}x{calib.height}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _centroid_in_box(view: ViewObservation) -> tuple[float, float] | None:
    """The object mask's centroid, its moments taken inside its box only (the same figure as over
    the whole image, without scanning a 1280x720 mask)."""
    if view.object_mask is None or view.object_box is None:
        return None
    x0, y0, x1, y1 = (int(v) for v in view.object_box)
    c = mask_centroid(view.object_mask[y0:y1 + 1, x0:x1 + 1])
    return (c[0] + x0, c[1] + y0) if c is not None else None


class RGBObserver(Observer):
    """Hand and object perception on RGB images, one detector pair per view (created on first use).

    ``cfg``: the perception section; ``views``: the cameras' config (each view's ``roi`` and
    ``background``); ``recording``: a recording folder whose ``background/<camera>.png`` is the plate
    of a view without ``background``; ``robot_in_view``: the images show the robot (live cameras), so
    its gripper is excluded from the object at the pose given to ``set_robot_pose``.
    ``hand_factory`` / ``object_factory`` replace the configured backends (tests, other models).
    """

    def __init__(self, cfg: PerceptionConfig, views: Sequence[CameraConfig] = (), *,
                 hand_factory: Callable[[str], HandDetector] | None = None,
                 object_factory: Callable[[str], ObjectSegmenter] | None = None,
                 recording: str | Path = "", robot_in_view: bool = False) -> None:
        self.cfg = cfg
        self._rois: dict[str, Box | None] = {v.name: (tuple(v.roi) if v.roi else None) for v in views}  # type: ignore[misc]
        self._plate_paths: dict[str, tuple[Path, str]] = {}
        for i, v in enumerate(views):
            if v.background:
                self._plate_paths[v.name] = (Path(v.background), f"cameras.views[{i}].background")
        self._recording = Path(recording) if recording else None
        self._hand_factory = hand_factory or (lambda name: make_hand_detector(cfg.hand, self._rois.get(name)))
        self._object_factory = object_factory or (lambda name: make_object_segmenter(cfg.object))
        self._hands: dict[str, HandDetector] = {}
        self._objects: dict[str, ObjectSegmenter] = {}
        self._plates: dict[str, np.ndarray | None] = {}
        self._persons: dict[str, object] = {}
        self.robot_in_view = robot_in_view
        self._T_base_tcp: Mat4 | None = None
        self._epi_turn: dict[str, int] = {}
        # One thread per view for its hand (hand.parallel_views): a view's MediaPipe graphs are built
        # and run on that thread, and the views run at once.
        self._view_threads: dict[str, ThreadPoolExecutor] = {}
        self.timings_s: dict[str, float] = {}  # the last frame's time per stage (benchmark, logs)
        self.details: list[ViewDetails] = []  # the last frame's per-view details
        self.hand_points_base: np.ndarray | None = None  # the last fused 3-D landmarks (21, 3)

    @classmethod
    def from_config(cls, cfg: object) -> "RGBObserver":
        """From the whole ``HandoverConfig`` (perception and cameras sections)."""
        cams = cfg.cameras  # type: ignore[attr-defined]
        return cls(cfg.perception, cams.views, recording=cams.recording if cams.type == "recording" else "",  # type: ignore[attr-defined]
                   robot_in_view=cams.type == "realsense")

    def warm_up(self, names: Sequence[str]) -> None:
        """Load every view's models now (raises ``NotAvailableError`` for a missing backend at start)."""
        for n in names:
            self._detectors(n)
        if self._person_on():
            # Only check that the model is there: the selfie graph is built on the thread that runs it
            # (built on the main thread and run on the perception worker, it crashed the process).
            from perception.objects.person import _selfie_module

            _selfie_module()

    def set_robot_pose(self, T_base_tcp: Mat4 | None) -> None:
        """The measured tool pose of this frame (the robot cue; ignored unless ``robot_in_view``)."""
        self._T_base_tcp = T_base_tcp

    def _detectors(self, name: str) -> tuple[HandDetector, ObjectSegmenter]:
        if name not in self._hands:
            self._hands[name] = self._hand_factory(name)
            self._objects[name] = self._object_factory(name)
        return self._hands[name], self._objects[name]

    def _person_on(self) -> bool:
        return self.cfg.object.type == "cues" and self.cfg.object.cue_person

    def _person(self, name: str):  # noqa: ANN202 - PersonSegmenter, imported lazily (mediapipe)
        if name not in self._persons:
            from perception.objects.person import PersonSegmenter

            self._persons[name] = PersonSegmenter(self.cfg.object.person_every_frames, phase=len(self._persons))
        return self._persons[name]

    def _plate(self, calib: CameraCalibration) -> np.ndarray | None:
        if calib.name not in self._plates:
            entry = self._plate_paths.get(calib.name)
            if entry is None and self._recording is not None:
                path = self._recording / "background" / f"{calib.name}.png"
                entry = (path, f"recording {self._recording}: background/{calib.name}.png") if path.is_file() else None
            self._plates[calib.name] = load_plate(entry[0], calib, entry[1]) if entry else None
        return self._plates[calib.name]

    # ------------------------------------------------------------------ one frame
    def observe(self, frame: StereoFrame) -> Observation:
        t = dict.fromkeys(STAGES, 0.0)
        calibs = frame.calibrations
        details = self._hand_views(frame, t)
        self._epipolar_search(frame, details, t)
        t0 = time.perf_counter()
        fused, source, disagreement = self._fuse_wrist(calibs, details)
        t["wrist pose"] += time.perf_counter() - t0
        objects = self._objects_all(frame, details, t)
        views: list[ViewObservation] = []
        for d, obj, dis in zip(details, objects, disagreement):
            if d.hand is None or d.hand_mask is None:
                views.append(ViewObservation(camera=d.camera))
                continue
            rejected = dis is not None and dis > self.cfg.hand.max_wrist_disagreement_m
            hand_mask = d.hand_mask & ~obj.mask if obj is not None else d.hand_mask  # the two never overlap
            views.append(ViewObservation(camera=d.camera, hand_box=d.hand.box, object_box=obj.box if obj else None,
                                         hand_mask=hand_mask, object_mask=obj.mask if obj else None,
                                         T_base_wrist=None if rejected else d.wrist_pnp,
                                         landmarks_px=d.hand.landmarks_px, handedness=d.hand.handedness,
                                         wrist_disagreement_m=dis))
            if rejected:
                log.info("camera %s: its PnP wrist is %.2f m from the triangulated one (not used)", d.camera, dis)
        t0 = time.perf_counter()
        tri = triangulate_centroid([(c, _centroid_in_box(v)) for c, v in zip(calibs, views)],
                                   self.cfg.triangulation.max_reprojection_px)
        t["triangulation"] += time.perf_counter() - t0
        valid = bool(views) and all(v.has_pair for v in views) and tri.valid
        self.timings_s = t
        self.details = details
        return Observation(frame_index=frame.index, t_s=frame.t_s, views=tuple(views),
                           object_centroid_base=tri.point_base,
                           reprojection_px=tri.reprojection_px if tri.point_base is not None else (),
                           valid=valid, T_base_wrist=fused, wrist_source=source)

    def _hand_views(self, frame: StereoFrame, t: dict[str, float]) -> list[ViewDetails]:
        """Every view's hand, the views at once on their own threads where ``hand.parallel_views``
        (each stage's time is then the slowest view's). Blocks until all are done; re-raises."""
        pairs = list(zip(frame.frames, frame.calibrations))
        if not self.cfg.hand.parallel_views or len(pairs) < 2:
            return [self._hand_view(f, c, t) for f, c in pairs]
        per_view = [dict.fromkeys(STAGES, 0.0) for _ in pairs]
        futures = []
        for (f, c), tv in zip(pairs, per_view):
            if c.name not in self._view_threads:
                self._view_threads[c.name] = ThreadPoolExecutor(1, thread_name_prefix=f"hand-{c.name}")
            futures.append(self._view_threads[c.name].submit(self._hand_view, f, c, tv))
        details = [fut.result() for fut in futures]
        for stage in STAGES:
            t[stage] += max(tv[stage] for tv in per_view)
        return details

    def _hand_view(self, frame: CameraFrame, calib: CameraCalibration, t: dict[str, float]) -> ViewDetails:
        image = frame.image
        if image.ndim != 3 or image.shape[:2] != (calib.height, calib.width):
            raise InputError(f"camera {calib.name}: image is {image.shape[1]}x{image.shape[0]} but its calibration "
                             f"is for {calib.width}x{calib.height}")
        hands, _ = self._detectors(calib.name)
        t0 = time.perf_counter()
        hand = hands.detect(image)
        t["hand"] += time.perf_counter() - t0
        return self._with_hand(calib, hand, t)

    def _with_hand(self, calib: CameraCalibration, hand: HandDetection | None, t: dict[str, float]) -> ViewDetails:
        t0 = time.perf_counter()
        hand_mask = hand_silhouette(hand.landmarks_px, calib.width, calib.height, self.cfg.hand) if hand else None
        t["hand"] += time.perf_counter() - t0
        det = ViewDetails(calib.name, hand, hand_mask=hand_mask)
        if hand is None:
            return det
        t0 = time.perf_counter()
        if hand.world_m is not None:
            pose = wrist_pose_pnp(calib, hand.landmarks_px, hand.world_m, hand.handedness)
            if pose is not None:
                det.wrist_pnp, _, det.pnp_rms_px = pose
        t["wrist pose"] += time.perf_counter() - t0
        return det

    def _epipolar_search(self, frame: StereoFrame, details: list[ViewDetails], t: dict[str, float]) -> None:
        """Views without a hand, where another has one: search crops along that hand's epipolar line."""
        seen = [d for d in details if d.hand is not None]
        n = self.cfg.hand.epipolar_crops_per_frame
        if not seen or len(seen) == len(details) or n <= 0:
            return
        from perception.hands.epipolar import epipolar_regions

        src = max(seen, key=lambda d: d.hand.score)  # type: ignore[union-attr]
        src_calib = next(c for c in frame.calibrations if c.name == src.camera)
        for i, (f, c) in enumerate(zip(frame.frames, frame.calibrations)):
            d = details[i]
            det = self._hands.get(c.name)
            if d.hand is not None or not hasattr(det, "detect_in") or not getattr(det, "search_due", True):
                continue
            t0 = time.perf_counter()
            regions = epipolar_regions(src_calib, src.hand, c, self.cfg.hand)  # type: ignore[arg-type]
            k = self._epi_turn.get(c.name, 0)
            pick = [regions[(k + j) % len(regions)] for j in range(min(n, len(regions)))] if regions else []
            self._epi_turn[c.name] = k + len(pick)
            guess = self._predicted_region(c, src.hand)  # type: ignore[arg-type]
            if guess is not None and pick:  # where the last triangulated hand projects: first, in one of the n
                pick = [guess] + [r for r in pick if r != guess][: n - 1]
            hand = det.detect_in(f.image, pick)  # type: ignore[union-attr]
            t["hand"] += time.perf_counter() - t0
            if hand is not None:
                details[i] = self._with_hand(c, hand, t)

    def _predicted_region(self, calib: CameraCalibration, seen: HandDetection) -> tuple[int, int, int, int] | None:
        """A crop round the last frame's triangulated hand projected into this view (sized as the
        hand the other view sees), or None when there is none or it projects outside."""
        if self.hand_points_base is None:
            return None
        from perception.hands.mediapipe_hands import square_region
        from perception.triangulation import project_base_points

        centre = np.nanmean(self.hand_points_base, axis=0)
        if not np.all(np.isfinite(centre)):
            return None
        px, front = project_base_points(calib, centre[None])
        u, v = px[0]
        if not front[0] or not (0 <= u < calib.width and 0 <= v < calib.height):
            return None
        side = max(self.cfg.hand.min_crop_px, self.cfg.hand.crop_scale * seen.size_px)
        return square_region(float(u), float(v), side, calib.width, calib.height)

    def _objects_all(self, frame: StereoFrame, details: Sequence[ViewDetails],
                     t: dict[str, float]) -> list[ObjectDetection | None]:
        """The object per view: the cue backend's candidates chosen together, or each backend's own mask."""
        out: list[ObjectDetection | None] = [None] * len(details)
        cue_views: list[int] = []
        for i, (f, c, d) in enumerate(zip(frame.frames, frame.calibrations, details)):
            if d.hand is None or d.hand_mask is None:
                seg = self._objects.get(c.name)
                if isinstance(seg, CueObjects):
                    seg.update_track(None, None)
                continue
            seg = self._detectors(c.name)[1]
            if not isinstance(seg, CueObjects):
                t0 = time.perf_counter()
                out[i] = seg.segment(f.image, d.hand, d.hand_mask)
                t["object mask"] += time.perf_counter() - t0
                continue
            cues = self._cues(f, c, t)
            t0 = time.perf_counter()
            d.candidates = tuple(seg.candidates(f.image, d.hand, d.hand_mask, cues))
            t["object mask"] += time.perf_counter() - t0
            cue_views.append(i)
        if not cue_views:
            return out
        from perception.objects.stereo_select import choose_pair

        t0 = time.perf_counter()
        centre = np.nanmean(self.hand_points_base, axis=0) if self.hand_points_base is not None else None
        chosen = choose_pair([frame.calibrations[i] for i in cue_views], [details[i].candidates for i in cue_views],
                             self.cfg.object, self.cfg.triangulation.max_reprojection_px, centre)
        for i, k in zip(cue_views, chosen):
            d = details[i]
            seg = self._objects[d.camera]
            d.chosen = k
            cand = d.candidates[k] if k is not None else None
            out[i] = cand.mask() if cand is not None else None
            seg.update_track(d.hand, cand if out[i] is not None else None)  # type: ignore[union-attr]
        t["stereo choice"] += time.perf_counter() - t0
        return out

    def _cues(self, frame: CameraFrame, calib: CameraCalibration, t: dict[str, float]) -> ViewCues:
        cues = ViewCues(image_size=(calib.width, calib.height))
        ocfg = self.cfg.object
        if ocfg.cue_background:
            cues.background = self._plate(calib)
        if ocfg.cue_person:
            t0 = time.perf_counter()
            cues.person_prob = self._person(calib.name).prob(frame.image)
            t["person"] += time.perf_counter() - t0
        if ocfg.cue_robot and self.robot_in_view and self._T_base_tcp is not None:
            from perception.objects.robot_mask import gripper_mask

            t0 = time.perf_counter()
            cues.robot_mask = gripper_mask(calib, self._T_base_tcp)
            t["robot"] += time.perf_counter() - t0
        return cues

    def _fuse_wrist(self, calibs: Sequence[CameraCalibration], details: Sequence[ViewDetails]
                    ) -> tuple[Mat4 | None, str, list[float | None]]:
        """(wrist, source, each view's PnP distance from the triangulated wrist): triangulated landmarks
        when two or more views see the hand; else the one view's PnP, flagged "pnp"."""
        seen = [i for i, d in enumerate(details) if d.hand is not None]
        self.hand_points_base = None
        disagreement: list[float | None] = [None] * len(details)
        if len(seen) >= 2:
            model = next((details[i].hand.world_m for i in seen if details[i].hand.world_m is not None), None)  # type: ignore[union-attr]
            votes = [details[i].hand.handedness for i in seen]  # type: ignore[union-attr]
            handedness = max(set(votes), key=votes.count)
            res = refine_wrist_by_triangulation([calibs[i] for i in seen],
                                                [details[i].hand.landmarks_px for i in seen],  # type: ignore[union-attr]
                                                model, handedness, self.cfg.hand.max_landmark_reprojection_px)
            if res is not None:
                self.hand_points_base = res[1]
                for i in seen:
                    T = details[i].wrist_pnp
                    if T is not None:
                        disagreement[i] = float(np.linalg.norm(T[:3, 3] - res[0][:3, 3]))
                return res[0], "triangulated", disagreement
        poses = [(d.pnp_rms_px, d.wrist_pnp) for d in details if d.wrist_pnp is not None]
        if not poses:
            return None, "", disagreement
        return min(poses, key=lambda p: p[0] if p[0] is not None else np.inf)[1], "pnp", disagreement

    def reset(self) -> None:
        for ps in self._persons.values():
            ps.reset()  # type: ignore[attr-defined]
        for h in self._hands.values():
            h.reset()
        for o in self._objects.values():
            o.reset()

    def close(self) -> None:
        for pool in self._view_threads.values():
            pool.shutdown(wait=True)
        self._view_threads.clear()
        for ps in self._persons.values():
            ps.close()  # type: ignore[attr-defined]
        self._persons.clear()
        for h in self._hands.values():
            h.close()
        for o in self._objects.values():
            o.close()
        self._hands.clear()
        self._objects.clear()
