"""The cue-based object candidates and the stereo choice (perception/objects/cues.py, stereo_select.py)."""

from __future__ import annotations

import cv2
import numpy as np

from perception.config import CuesObjectConfig, HandConfig
from perception.hands.base import HandDetection, box_from_landmarks
from perception.hands.mask import hand_silhouette
from perception.objects.cues import Candidate, CueObjects, ViewCues
from perception.objects.stereo_select import choose_pair
from perception.triangulation import project_base_points
from benchmarks.synthetic_hand import draw_hand


def _hand_with_cup_beside(seed: int = 0):
    """A drawn hand (fingers up) with a blue cup beside the palm, not beyond the fingertips."""
    rng = np.random.default_rng(seed)
    img = np.clip(np.full((480, 640, 3), (200, 200, 205), np.float64) + rng.normal(0, 3, (480, 640, 3)), 0, 255)
    img = img.astype(np.uint8)
    cup = (262, 300)  # left of the palm, level with the knuckles' base
    cv2.ellipse(img, cup, (14, 22), 0, 0, 360, (40, 60, 200), -1)
    lm = draw_hand(img, (320.0, 340.0), 40.0)
    hand = HandDetection(lm, None, "right", 0.9, box_from_landmarks(lm, 640, 480))
    return img, hand, hand_silhouette(lm, 640, 480, HandConfig()), np.array(cup, float)


def test_a_cup_beside_the_hand_is_found_all_round_and_not_beyond_the_fingertips():
    img, hand, hand_mask, cup = _hand_with_cup_beside()
    ring = CueObjects(CuesObjectConfig()).candidates(img, hand, hand_mask, ViewCues())
    assert ring and np.linalg.norm(np.asarray(ring[0].centroid_px) - cup) < 6.0
    det = ring[0].mask()
    assert det is not None and det.mask.shape == (480, 640) and det.mask[300, 262]  # the full-image mask
    disc = CueObjects(CuesObjectConfig(cue_ring=False)).candidates(img, hand, hand_mask, ViewCues())
    assert not disc or np.linalg.norm(np.asarray(disc[0].centroid_px) - cup) > 15.0


def test_the_tracked_position_follows_the_hand():
    img, hand, hand_mask, cup = _hand_with_cup_beside()
    seg = CueObjects(CuesObjectConfig())
    best = seg.candidates(img, hand, hand_mask, ViewCues())[0]
    seg.update_track(hand, best)
    shifted = HandDetection(hand.landmarks_px + 30.0, None, "right", 0.9,
                            tuple(v + 30.0 for v in hand.box))  # type: ignore[arg-type]
    c, r = seg.predicted(shifted)
    np.testing.assert_allclose(c, np.asarray(best.centroid_px) + 30.0, atol=1e-6)
    for _ in range(CuesObjectConfig().track_frames + 1):
        seg.update_track(None, None)
    assert seg.predicted(shifted) is None


def test_the_stereo_choice_takes_the_pair_that_is_one_object(stereo):
    """Each view's cheapest candidate is a distractor; only the true pair triangulates with a
    consistent size near the hand."""
    cup, arm = np.array([0.6, 0.0, 0.35]), np.array([0.6, 0.25, 0.55])
    cands = []
    for k, calib in enumerate(stereo):
        uv = project_base_points(calib, np.array([cup, arm]))[0]
        depth = (calib.T_cam_base @ np.append(cup, 1.0))[2]
        area = np.pi * (0.5 * 0.07 * calib.K[0, 0] / depth) ** 2  # a 7 cm cup
        other = uv[1] + (40.0 if k else -40.0)  # a distractor that does not triangulate onto the arm
        cands.append([Candidate((0, 0, 1, 1), np.zeros((1, 1), bool), tuple(other), 5000.0, 0.2),
                      Candidate((0, 0, 1, 1), np.zeros((1, 1), bool), tuple(uv[0]), area, 0.9)])
    cfg = CuesObjectConfig()
    assert choose_pair(stereo, cands, cfg, 5.0, hand_centre_base=cup + 0.05) == [1, 1]
    assert choose_pair(stereo, cands, CuesObjectConfig(cue_stereo=False), 5.0) == [0, 0]


def test_the_robot_cue_masks_the_gripper_and_keeps_it_out_of_the_candidates(stereo):
    """The gripper box projected from the tool pose covers the TCP's pixel; a candidate under it is dropped."""
    from perception.objects.robot_mask import gripper_mask

    calib = stereo[0]
    T = np.eye(4)
    T[:3, 3] = [0.6, 0.0, 0.35]
    mask = gripper_mask(calib, T)
    u, v = project_base_points(calib, T[:3, 3][None])[0][0]
    assert mask[int(round(v)), int(round(u))] and 0 < mask.mean() < 0.2
    behind = T.copy()
    behind[:3, 3] = calib.T_base_cam[:3, 3] - 0.5 * calib.T_base_cam[:3, 2]  # behind the camera
    assert not gripper_mask(calib, behind).any()

    img, hand, hand_mask, cup = _hand_with_cup_beside()
    robot = np.zeros((480, 640), bool)
    robot[270:330, 240:285] = True  # the gripper over the cup
    cands = CueObjects(CuesObjectConfig()).candidates(img, hand, hand_mask, ViewCues(robot_mask=robot))
    assert not cands or np.linalg.norm(np.asarray(cands[0].centroid_px) - cup) > 15.0
