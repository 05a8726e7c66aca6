"""Perception from the simulator's ground truth: the ``sim`` backend of ``perception.observer``.

Each view's hand and object masks and boxes come from the segmentation render attached to the
frame (``CameraFrame.truth``), the wrist pose from the hand's true pose. The validity check is the
real one: the object-mask centroids are triangulated (``perception.triangulation``) and must
reproject within ``max_reprojection_px`` in every view, with a hand-object pair in every view.
``object_centroid_base`` is the true object centre (so downstream errors are not perception's).
"""

from __future__ import annotations

import numpy as np

from core.types import Observation, StereoFrame, ViewObservation
from perception.observer import Observer
from perception.triangulation import triangulate_centroid


class GroundTruthObserver(Observer):
    def __init__(self, max_reprojection_px: float = 5.0, *, use_triangulation: bool = True) -> None:
        self.max_reprojection_px = max_reprojection_px
        self.use_triangulation = use_triangulation

    def observe(self, frame: StereoFrame) -> Observation:
        views: list[ViewObservation] = []
        centres = []
        wrists = []
        for f in frame.frames:
            tr = f.truth
            if tr is None:
                raise ValueError(f"camera {f.camera}: the frame carries no ground truth (not a simulated camera)")
            hb, ob = tr.get("hand_box"), tr.get("object_box")
            views.append(ViewObservation(
                camera=f.camera, hand_box=hb, object_box=ob,
                hand_mask=tr.get("hand_mask") if hb is not None else None,
                object_mask=tr.get("object_mask") if ob is not None else None,
                T_base_wrist=tr.get("T_base_wrist") if hb is not None else None))
            if tr.get("object_centre_base") is not None:
                centres.append(np.asarray(tr["object_centre_base"], dtype=np.float64))
            if hb is not None and tr.get("T_base_wrist") is not None:
                wrists.append(np.asarray(tr["T_base_wrist"], dtype=np.float64))
        pairs = bool(views) and all(v.has_pair for v in views)
        reproj: tuple[float, ...] = ()
        ok = pairs
        if self.use_triangulation and pairs and len(views) >= 2:
            tri = triangulate_centroid([(c, v.object_mask) for c, v in zip(frame.calibrations, views)],
                                       self.max_reprojection_px)
            reproj = tri.reprojection_px
            ok = tri.valid
        centroid = np.mean(centres, axis=0) if (centres and pairs) else None
        # The views' capture instants differ by the sync skew at most: take the newest wrist pose.
        wrist = wrists[-1] if wrists else None
        return Observation(frame_index=frame.index, t_s=frame.t_s, views=tuple(views),
                           object_centroid_base=centroid, reprojection_px=reproj, valid=bool(ok),
                           T_base_wrist=wrist)
