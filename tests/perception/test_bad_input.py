"""Bad input to the reconstruction: a clear error or an empty result that says why, never a crash."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.configbase import backend_config
from perception.config import (DepthReconstructionConfig, GraspConfig, ReconstructionConfig, StereoHOReconstructionConfig,
                               VisualHullConfig)
from perception.grasps import AntipodalPlanner
from perception.reconstruction import (
    BackendUnavailableError,
    ReconstructionInputError,
    make_reconstructor,
)
from tests.perception.synthetic import Scene

BACKENDS = ["visual_hull", "depth"]


def _with_view(scene: Scene, i: int, **changes) -> Scene:
    views = list(scene.obs.views)
    views[i] = dataclasses.replace(views[i], **changes)
    return dataclasses.replace(scene, obs=dataclasses.replace(scene.obs, views=tuple(views)))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "changes, reason",
    [
        ({"hand_mask": np.zeros((480, 640), bool)}, "camera 'right': empty hand mask"),
        ({"object_mask": np.zeros((480, 640), bool)}, "camera 'right': empty object mask"),
        ({"object_mask": None}, "camera 'right': no object mask"),
    ],
)
def test_missing_or_empty_mask_gives_a_reason(cup_scene: Scene, backend: str, changes, reason: str) -> None:
    scene = _with_view(cup_scene, 1, **changes)
    res = make_reconstructor(backend_config(ReconstructionConfig, type=backend)).reconstruct(scene.frame, scene.obs)
    assert not res.ok and res.reason == reason


@pytest.mark.parametrize("backend", BACKENDS)
def test_mask_of_the_wrong_size_is_an_input_error(cup_scene: Scene, backend: str) -> None:
    scene = _with_view(cup_scene, 0, hand_mask=np.ones((240, 320), bool))
    with pytest.raises(ReconstructionInputError, match=r"camera 'left': hand mask has shape \(240, 320\), expected \(480, 640\)"):
        make_reconstructor(backend_config(ReconstructionConfig, type=backend)).reconstruct(scene.frame, scene.obs)


def test_view_without_calibration_is_an_input_error(cup_scene: Scene) -> None:
    scene = _with_view(cup_scene, 0, camera="middle")
    with pytest.raises(ReconstructionInputError, match="view 'middle' has no calibration"):
        make_reconstructor(VisualHullConfig()).reconstruct(scene.frame, scene.obs)


@pytest.mark.parametrize("backend", BACKENDS)
def test_nan_or_non_rigid_wrist_pose_gives_a_reason(cup_scene: Scene, backend: str) -> None:
    nan = cup_scene.T_base_wrist.copy()
    nan[1, 3] = np.nan
    views = tuple(dataclasses.replace(v, T_base_wrist=nan) for v in cup_scene.obs.views)
    obs = dataclasses.replace(cup_scene.obs, T_base_wrist=nan, views=views)
    rec = make_reconstructor(backend_config(ReconstructionConfig, type=backend))
    res = rec.reconstruct(cup_scene.frame, obs)
    assert not res.ok and "not a finite rigid transform" in res.reason
    scaled = cup_scene.T_base_wrist.copy()
    scaled[:3, :3] *= 2.0
    views = tuple(dataclasses.replace(v, T_base_wrist=None) for v in cup_scene.obs.views)
    res = rec.reconstruct(cup_scene.frame, dataclasses.replace(cup_scene.obs, T_base_wrist=scaled, views=views))
    assert not res.ok and "not a finite rigid transform" in res.reason
    res = rec.reconstruct(cup_scene.frame, dataclasses.replace(cup_scene.obs, T_base_wrist=None, views=views))
    assert not res.ok and res.reason == "no wrist pose in the observation"


def test_fused_pose_missing_falls_back_to_a_view_pose(cup_scene: Scene) -> None:
    obs = dataclasses.replace(cup_scene.obs, T_base_wrist=None)
    assert make_reconstructor(VisualHullConfig()).reconstruct(cup_scene.frame, obs).ok


def test_masks_that_do_not_intersect_give_a_reason(cup_scene: Scene) -> None:
    # The right view's masks moved far away: the rays of the two views do not meet.
    right = cup_scene.obs.views[1]
    scene = _with_view(cup_scene, 1, hand_mask=np.roll(right.hand_mask, 250, axis=1),
                       object_mask=np.roll(right.object_mask, 250, axis=1))
    res = make_reconstructor(VisualHullConfig()).reconstruct(scene.frame, scene.obs)
    assert not res.ok and "points after mask outlier removal" in res.reason


def test_no_views_gives_a_reason(cup_scene: Scene) -> None:
    obs = dataclasses.replace(cup_scene.obs, views=())
    res = make_reconstructor(VisualHullConfig()).reconstruct(cup_scene.frame, obs)
    assert not res.ok and res.reason == "the observation has no views"


def test_wrong_depth_size_is_an_input_error(cup_scene: Scene) -> None:
    frames = (dataclasses.replace(cup_scene.frame.frames[0], depth_m=np.ones((10, 10), np.float32)),
              cup_scene.frame.frames[1])
    frame = dataclasses.replace(cup_scene.frame, frames=frames)
    with pytest.raises(ReconstructionInputError, match="depth image"):
        make_reconstructor(DepthReconstructionConfig()).reconstruct(frame, cup_scene.obs)


def test_factory_backends() -> None:
    assert make_reconstructor(VisualHullConfig()).name == "visual_hull"
    assert make_reconstructor(DepthReconstructionConfig()).name == "depth"
    # stereoho is a real backend: with no weights key it loads the shipped weights; a checkpoint
    # that is not there says which key to set.
    assert make_reconstructor(StereoHOReconstructionConfig()).name == "stereoho"
    with pytest.raises(Exception, match=r"perception\.reconstruction\.weights"):
        make_reconstructor(StereoHOReconstructionConfig(weights="/nonexistent/stereoho.pt"))


def test_config_rejects_inconsistent_sizes() -> None:
    with pytest.raises(ValueError, match="voxel_m"):
        VisualHullConfig(cube_m=0.1, voxel_m=0.05)
    with pytest.raises(ValueError, match="grasp_depth_m"):
        GraspConfig(grasp_depth_m=0.05, finger_depth_m=0.04)


def test_no_grasp_inside_the_hand_when_the_hand_fills_the_scene(cup_scene: Scene) -> None:
    rec = make_reconstructor(VisualHullConfig()).reconstruct(cup_scene.frame, cup_scene.obs).reconstruction
    # The hand cloud made dense around the whole object: every grasp box holds a hand point.
    obj = rec.object_points_wrist
    hand = np.vstack([rec.hand_points_wrist, obj])
    gs = AntipodalPlanner(GraspConfig()).plan(obj, hand)
    assert len(gs) == 0 and "clearance box" in gs.reason and gs.rejected_by_hand > 0
