"""Hands, wrist pose, object masks, the RGB observer and the optional backends."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError, NotAvailableError
from core.types import CameraFrame, StereoFrame
from perception.config import Doh100ObjectConfig, FastSAMObjectConfig, HandConfig, PerceptionConfig
from perception.hands.base import box_from_landmarks
from perception.hands.mask import hand_silhouette
from perception.hands.pose import refine_wrist_by_triangulation, wrist_frame_from_points, wrist_pose_pnp
from perception.rgb import RGBObserver
from perception.triangulation import project_base_points
from tests.perception_rgb.fakes import TruthHands
from benchmarks.synthetic_hand import CANONICAL, draw_hand

# A metric hand model (m) in its own frame: the canonical landmarks with some depth.
PALM_M = 0.09
MODEL = np.column_stack([CANONICAL[:, 0] * PALM_M, CANONICAL[:, 1] * PALM_M,
                         0.01 * np.sin(np.arange(21))])


def posed_hand(T_base_model: np.ndarray) -> np.ndarray:
    return MODEL @ T_base_model[:3, :3].T + T_base_model[:3, 3]


def hand_pose() -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.4, 1.2]).as_matrix()
    T[:3, 3] = [0.62, 0.03, 0.36]
    return T


def test_pnp_recovers_the_wrist_pose(stereo):
    pts = posed_hand(hand_pose())
    truth = wrist_frame_from_points(pts, "right")
    for calib in stereo:
        px = project_base_points(calib, pts)[0]
        T, base, rms = wrist_pose_pnp(calib, px, MODEL, "right")
        assert rms < 1e-3
        np.testing.assert_allclose(T, truth, atol=1e-5)


def test_two_view_refinement_fixes_a_wrong_scale(stereo):
    pts = posed_hand(hand_pose())
    truth = wrist_frame_from_points(pts, "right")
    px = [project_base_points(c, pts)[0] for c in stereo]
    # PnP with a model 20 % too big puts the hand too far away; triangulation does not care.
    T_pnp, _, _ = wrist_pose_pnp(stereo[0], px[0], MODEL * 1.2, "right")
    assert np.linalg.norm(T_pnp[:3, 3] - truth[:3, 3]) > 0.05
    px[1][12] += 40.0  # one bad landmark in one view is dropped and filled from the model
    T, pts3 = refine_wrist_by_triangulation(stereo, px, MODEL * 1.2, "right", 12.0)
    np.testing.assert_allclose(T, truth, atol=1e-4)


def test_wrist_frame_convention():
    T = wrist_frame_from_points(MODEL, "right")
    assert np.allclose(T[:3, 3], MODEL[0]) and T[:3, 0] @ (MODEL[9] - MODEL[0]) > 0
    # the right hand's palm normal flips for the mirrored (left) hand
    mirrored = MODEL * np.array([-1.0, 1.0, 1.0])
    assert np.allclose(wrist_frame_from_points(mirrored, "left")[:3, 2] * [-1, 1, 1], T[:3, 2], atol=1e-9)
    assert wrist_frame_from_points(np.zeros((21, 3)), "right") is None


def test_silhouette_covers_the_drawn_hand():
    img = np.zeros((400, 400, 3), np.uint8)
    lm = draw_hand(img, (200, 330), 80.0)
    drawn = np.any(img > 0, axis=2)
    drawn[int(lm[0, 1]) + 5:] = False  # not the forearm
    mask = hand_silhouette(lm, 400, 400, HandConfig())
    inter = np.count_nonzero(mask & drawn)
    assert inter / np.count_nonzero(drawn) > 0.8 and inter / np.count_nonzero(mask) > 0.7


def test_mediapipe_loads_and_sees_no_hand_in_an_empty_image():
    from perception.hands.mediapipe_hands import MediaPipeHands

    det = MediaPipeHands(HandConfig())
    try:
        assert det.detect(np.zeros((720, 1280, 3), np.uint8)) is None
        assert det.calls >= 1
    finally:
        det.close()


def test_mediapipe_finds_a_small_hand_in_tiles():
    """A ~60 px hand in 1280x720: missed on the full frame, found by the tile search, then tracked."""
    from perception.hands.mediapipe_hands import MediaPipeHands, tile_regions

    img = np.full((720, 1280, 3), (70, 80, 95), np.uint8)
    lm = draw_hand(img, (300.0, 400.0), 30.0)
    assert len(tile_regions(1280, 720, 400)) == 12
    det = MediaPipeHands(HandConfig())
    try:
        found = None
        for _ in range(14):  # 12 tiles round robin: the hand is found within one sweep
            found = det.detect(img)
            if found is not None:
                break
        assert found is not None and np.abs(found.landmarks_px - lm).mean() < 6.0
        calls = det.calls
        assert det.detect(img) is not None and det.calls == calls + 1  # tracked in its crop: one call
    finally:
        det.close()



def _count_palm_calls(det) -> list[int]:
    """Wrap the image-mode searcher (palm detector, then landmarks): its calls are counted."""
    counted: list[int] = []
    real = det._searcher.process
    det._searcher.process = lambda image: (counted.append(1), real(image))[1]  # type: ignore[method-assign]
    return counted


def test_mediapipe_tracks_with_one_landmark_call_a_frame_and_no_palm_detector():
    """The steady state is one call per frame, the landmark model alone on the region from the last
    landmarks; a hand lost for a frame is taken up again from its crop by the palm detector."""
    from perception.hands.mediapipe_hands import MediaPipeHands

    img = np.full((720, 1280, 3), (70, 80, 95), np.uint8)
    lm = draw_hand(img, (300.0, 400.0), 30.0)
    blank = np.full_like(img, (70, 80, 95))
    det = MediaPipeHands(HandConfig())
    try:
        for _ in range(14):
            if det.detect(img) is not None:
                break
        assert det.detect(img) is not None  # a tile hit: the palm detector again in the crop round it
        palm = _count_palm_calls(det)
        calls = det.calls
        for _ in range(4):
            found = det.detect(img)
            assert found is not None and np.abs(found.landmarks_px - lm).mean() < 6.0
        assert det.calls == calls + 4 and palm == []  # tracked: one landmark call a frame
        assert det.detect(blank) is None  # lost for a frame: searched, the crop kept
        calls = det.calls
        found = det.detect(img)
        assert found is not None and det.calls == calls + 1  # taken up again from the crop in one call
        assert np.abs(found.landmarks_px - lm).mean() < 6.0
    finally:
        det.close()


def test_mediapipe_follows_a_moving_hand_without_the_palm_detector():
    """The tracked region lives in full-image pixels: a small hand crossing the image (the old video
    mode lost it whenever its crop was re-centred) is followed by one landmark call a frame."""
    from perception.hands.mediapipe_hands import MediaPipeHands

    bg = np.full((720, 1280, 3), (70, 80, 95), np.uint8)
    det = MediaPipeHands(HandConfig())
    try:
        img = bg.copy()
        draw_hand(img, (300.0, 400.0), 30.0)
        for _ in range(14):
            if det.detect(img) is not None:
                break
        assert det.detect(img) is not None
        palm = _count_palm_calls(det)
        calls, errors = det.calls, []
        for k in range(1, 16):  # 12 px a frame: 180 px, out of any crop the hand started in
            img = bg.copy()
            lm = draw_hand(img, (300.0 + 12.0 * k, 400.0 - 4.0 * k), 30.0)
            found = det.detect(img)
            assert found is not None
            errors.append(float(np.abs(found.landmarks_px - lm).mean()))
        assert palm == [] and det.calls - calls <= 2 * 15  # at most the wider retry
        assert max(errors) < 6.0
    finally:
        det.close()


def test_landmark_region_matches_mediapipes_own():
    """``roi_from_landmarks`` is MediaPipe's HandLandmarksToRect + its tracking graph's transform:
    the same rect as the one its video-mode graph computes from the same landmarks."""
    from mediapipe.python.solution_base import SolutionBase

    from perception.hands.landmark_roi import roi_from_landmarks

    img = np.full((480, 480, 3), (70, 80, 95), np.uint8)
    draw_hand(img, (230.0, 330.0), 60.0, angle_rad=0.5)
    graph = SolutionBase(binary_graph_path="mediapipe/modules/hand_landmark/hand_landmark_tracking_cpu.binarypb",
                         side_inputs={"model_complexity": 0, "num_hands": 1, "use_prev_landmarks": True},
                         outputs=["multi_hand_landmarks", "hand_rects_from_landmarks"])
    try:
        out = graph.process(img)
        assert out.multi_hand_landmarks
        px = np.array([[p.x * 480, p.y * 480] for p in out.multi_hand_landmarks[0].landmark])
        rect = out.hand_rects_from_landmarks[0]
        roi = roi_from_landmarks(px)
        assert abs(roi.cx - rect.x_center * 480) < 0.05 and abs(roi.cy - rect.y_center * 480) < 0.05
        assert abs(roi.side - rect.width * 480) < 0.05 and abs(roi.side - rect.height * 480) < 0.05
        assert abs(roi.rotation - rect.rotation) < 1e-4
    finally:
        graph.close()


def test_mediapipe_rate_limits_the_wide_search_while_a_lost_hands_crop_is_kept():
    """Lost: the crop every frame, the full frame and a tile on the first lost frame and then every
    ``search_every_frames``; once the crop is given up (``track_frames``), the search every frame."""
    from perception.hands.mediapipe_hands import MediaPipeHands

    img = np.full((720, 1280, 3), (70, 80, 95), np.uint8)
    draw_hand(img, (300.0, 400.0), 30.0)
    blank = np.full_like(img, (70, 80, 95))
    cfg = HandConfig(search_every_frames=2, track_frames=3)
    det = MediaPipeHands(cfg)
    try:
        for _ in range(14):
            if det.detect(img) is not None:
                break
        assert det.detect(img) is not None and det.detect(img) is not None
        per_frame = []
        for _ in range(5):
            calls = det.calls
            assert det.detect(blank) is None
            per_frame.append(det.calls - calls)
        # dropped: the region + the wider region + the crop + full frame + tile; then the crop
        # only; crop + search; the 4th lost frame gives the crop up (track_frames 3) and searches;
        # then the search alone
        assert per_frame == [5, 1, 3, 3, 2]
    finally:
        det.close()

def _scene(stereo):
    """Two rendered views of a drawn hand holding a red box; landmarks from a posed 3-D hand."""
    T = np.eye(4)
    T[:3, 3] = [0.6, 0.0, 0.35]
    pts = posed_hand(T)
    frames, truths = [], {}
    obj_centre = pts[[4, 8]].mean(axis=0) + np.array([0.0, 0.0, 0.0])
    for c in stereo:
        img = np.full((c.height, c.width, 3), (60, 70, 80), np.uint8)
        px = project_base_points(c, pts)[0]
        u, v = project_base_points(c, obj_centre[None])[0][0]
        import cv2

        cv2.circle(img, (int(u), int(v)), 28, (200, 30, 30), -1)
        hand = hand_silhouette(px, c.width, c.height, HandConfig())
        img[hand] = (224, 172, 140)
        frames.append(CameraFrame(c.name, 0, 0.0, img))
        truths[c.name] = px
    return StereoFrame(0, 0.0, tuple(frames), tuple(stereo)), truths, obj_centre



def test_observer_runs_the_views_hands_at_once_with_the_same_result(stereo):
    """hand.parallel_views: each view's hand on its own thread (the same thread every frame, where its
    detector was built), the observation the same as one view after the other."""
    import threading

    frame, truths, _ = _scene(stereo)
    out = {}
    for parallel in (False, True):
        cfg = PerceptionConfig()
        cfg = cfg.model_copy(update={"hand": cfg.hand.model_copy(update={"parallel_views": parallel})})
        threads: dict[str, set[str]] = {}

        class Recording(TruthHands):
            def detect(self, image):  # noqa: ANN001, ANN202
                threads.setdefault(self.name, set()).add(threading.current_thread().name)
                return super().detect(image)

        def factory(name: str) -> TruthHands:
            det = Recording(truths[name], MODEL, 1280, 720)
            det.name = name  # type: ignore[attr-defined]
            return det

        obs_ = RGBObserver(cfg, hand_factory=factory)
        try:
            out[parallel] = [obs_.observe(frame) for _ in range(3)]
        finally:
            obs_.close()
        if parallel:
            assert all(len(v) == 1 for v in threads.values())  # one thread per view, every frame
            assert len(set().union(*threads.values())) == 2 and threading.main_thread().name not in threads["left"]
    for a, b in zip(out[False], out[True]):
        assert a.valid == b.valid and np.allclose(a.object_centroid_base, b.object_centroid_base)
        assert all(np.array_equal(va.object_mask, vb.object_mask) for va, vb in zip(a.views, b.views))

def test_observer_finds_the_pair_and_passes_the_check(stereo):
    frame, truths, centre = _scene(stereo)
    obs_ = RGBObserver(PerceptionConfig(), hand_factory=lambda name: TruthHands(truths[name], MODEL, 1280, 720))
    obs = obs_.observe(frame)
    assert all(v.has_pair for v in obs.views) and obs.valid
    assert max(obs.reprojection_px) <= 5.0
    assert np.linalg.norm(obs.object_centroid_base - centre) < 0.03
    for v in obs.views:
        assert not np.any(v.object_mask & v.hand_mask)
    assert obs.T_base_wrist is not None and obs.wrist_source == "triangulated"
    assert set(obs_.timings_s) == {"hand", "wrist pose", "person", "robot", "object mask", "stereo choice", "triangulation"}


def test_observer_without_a_hand_in_one_view(stereo):
    frame, truths, _ = _scene(stereo)
    truths["right"] = None
    obs = RGBObserver(PerceptionConfig(), hand_factory=lambda n: TruthHands(truths[n], MODEL, 1280, 720)).observe(frame)
    assert not obs.valid and obs.views[1].hand_box is None and obs.object_centroid_base is None
    assert obs.T_base_wrist is not None and obs.wrist_source == "pnp"  # the left view's PnP, flagged


def test_observer_rejects_an_image_of_the_wrong_size(stereo):
    frame, truths, _ = _scene(stereo)
    bad = StereoFrame(0, 0.0, (CameraFrame("left", 0, 0.0, np.zeros((480, 640, 3), np.uint8)), frame.frames[1]),
                      frame.calibrations)
    with pytest.raises(InputError, match="is 640x480 but its calibration is for 1280x720"):
        RGBObserver(PerceptionConfig(), hand_factory=lambda n: TruthHands(None, None, 1280, 720)).observe(bad)


def test_optional_backends_say_what_to_configure(tmp_path):
    from perception.objects import make_object_segmenter

    with pytest.raises(NotAvailableError, match="perception.object.weights"):
        make_object_segmenter(FastSAMObjectConfig())
    w = tmp_path / "FastSAM-s.pt"
    w.write_bytes(b"x")
    # Without ultralytics: which package; with it: the file is not a checkpoint.
    with pytest.raises(InputError, match="needs the ultralytics package|is not a FastSAM checkpoint"):
        make_object_segmenter(FastSAMObjectConfig(weights=str(w)))
    with pytest.raises(InputError, match="does not exist"):
        make_object_segmenter(FastSAMObjectConfig(weights=str(tmp_path / "none.pt")))
    for cfg in (FastSAMObjectConfig(weights=str(tmp_path)), Doh100ObjectConfig(weights=str(tmp_path))):
        with pytest.raises(InputError, match=r"perception\.object\.weights: .* is a folder, not a file"):
            make_object_segmenter(cfg)
    with pytest.raises(NotAvailableError, match="needs perception.object.weights"):
        make_object_segmenter(Doh100ObjectConfig())
    # FrankMocap is not offered (no placeholder): the config says which values are.
    with pytest.raises(ValueError, match="mediapipe"):
        HandConfig(type="frankmocap")


def test_box_from_landmarks_is_clipped():
    assert box_from_landmarks(np.array([[-5.0, 2.0], [50.0, 700.0]]), 100, 100) == (0.0, 0.0, 99.0, 99.0)
