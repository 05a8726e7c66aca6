"""Depth baseline on synthetic z-depth images rendered from the analytic shapes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from perception.config import DepthReconstructionConfig, VisualHullConfig
from perception.reconstruction import make_reconstructor
from tests.perception.synthetic import Scene, sdf_wrist

VOXEL_M = VisualHullConfig().voxel_m


@pytest.mark.parametrize("scene_name", ["cup_scene", "box_scene"])
def test_depth_backend_reproduces_the_visible_surface(scene_name: str, request: pytest.FixtureRequest) -> None:
    scene: Scene = request.getfixturevalue(scene_name)
    res = make_reconstructor(DepthReconstructionConfig()).reconstruct(scene.frame, scene.obs)
    assert res.ok, res.reason
    rec = res.reconstruction
    assert rec.backend == "depth"
    # One point per voxel, the mean of the pixels in it: on the surface to well under a voxel.
    d_obj = np.abs(sdf_wrist(scene.object, rec.object_points_wrist))
    d_hand = np.abs(sdf_wrist(scene.hand, rec.hand_points_wrist))
    assert np.percentile(d_obj, 95) < 0.2 * VOXEL_M and d_obj.max() < 0.5 * VOXEL_M
    assert np.percentile(d_hand, 95) < 0.2 * VOXEL_M and d_hand.max() < 0.5 * VOXEL_M
    assert len(rec.object_points_wrist) >= 20
    assert set(rec.ious) == {"left/hand", "left/object", "right/hand", "right/object"}


def test_depth_backend_without_depth_says_why(cup_scene: Scene) -> None:
    frames = tuple(dataclasses.replace(f, depth_m=None) for f in cup_scene.frame.frames)
    frame = dataclasses.replace(cup_scene.frame, frames=frames)
    res = make_reconstructor(DepthReconstructionConfig()).reconstruct(frame, cup_scene.obs)
    assert not res.ok and "no view gives depth" in res.reason


def test_depth_backend_with_one_depth_camera(cup_scene: Scene) -> None:
    """The paper's DB: depth from the left camera only, checked against both views' masks."""
    frames = (cup_scene.frame.frames[0], dataclasses.replace(cup_scene.frame.frames[1], depth_m=None))
    frame = dataclasses.replace(cup_scene.frame, frames=frames)
    res = make_reconstructor(DepthReconstructionConfig()).reconstruct(frame, cup_scene.obs)
    assert res.ok, res.reason
    assert np.abs(sdf_wrist(cup_scene.object, res.reconstruction.object_points_wrist)).max() < 0.5 * VOXEL_M


def test_invalid_depth_readings_are_ignored(cup_scene: Scene) -> None:
    frames = []
    for f in cup_scene.frame.frames:
        depth = f.depth_m.copy()
        depth[::2] = np.nan  # dropped readings
        depth[1::4] = 0.0  # "no data" in RealSense's convention
        frames.append(dataclasses.replace(f, depth_m=depth))
    frame = dataclasses.replace(cup_scene.frame, frames=tuple(frames))
    res = make_reconstructor(DepthReconstructionConfig()).reconstruct(frame, cup_scene.obs)
    assert res.ok, res.reason
    assert np.all(np.isfinite(res.reconstruction.object_points_wrist))
    assert np.abs(sdf_wrist(cup_scene.object, res.reconstruction.object_points_wrist)).max() < 0.5 * VOXEL_M
