"""Visual hull on analytic shapes seen by two calibrated virtual cameras."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from core.configbase import backend_config
from perception.config import ReconstructionConfig, VisualHullConfig
from perception.geometry_utils import T_cam_frame, pixel_indices, project_points
from perception.reconstruction import gather_views, make_reconstructor
from perception.reconstruction.visual_hull import HullOccupancy, VisualHullReconstructor, VoxelGrid, carve
from core.types import transform_points
from tests.perception.synthetic import Scene, camera, make_scene, surface_points_wrist

# Measured two-view over-estimation (hull volume / true volume) with the default scene, 1 cm voxels:
# cylinder 2.15 (occlusion-aware) / 1.69 (plain), box 1.65 / 1.24. The bound leaves room for other poses.
VOLUME_BOUND = 2.5


def _carve(scene: Scene, **cfg) -> tuple[VisualHullReconstructor, HullOccupancy]:
    rec = VisualHullReconstructor(backend_config(ReconstructionConfig, **cfg))
    views, reason = gather_views(scene.frame, scene.obs)
    assert views, reason
    return rec, rec.carve(views, scene.T_base_wrist)


def _contained_within_a_voxel(occ: HullOccupancy, occupied: np.ndarray, pts: np.ndarray) -> float:
    ijk, inside = occ.grid.index_of(pts)
    grown = binary_dilation(occupied, structure=np.ones((3, 3, 3), bool))
    return float(np.mean(inside & grown[ijk[:, 0], ijk[:, 1], ijk[:, 2]]))


def _seen_in_every_view(scene: Scene, pts: np.ndarray, part: str) -> np.ndarray:
    seen = np.ones(len(pts), bool)
    for calib, view in zip(scene.calibs, scene.obs.views):
        mask = view.hand_mask if part == "hand" else view.object_mask
        uv, front = project_points(calib, T_cam_frame(calib, scene.T_base_wrist), pts)
        idx, inside = pixel_indices(uv, front, calib.width, calib.height)
        seen &= mask.ravel()[idx] & inside
    return seen


@pytest.mark.parametrize("scene_name", ["cup_scene", "box_scene"])
def test_hull_contains_true_shape_and_bounds_volume(scene_name: str, request: pytest.FixtureRequest) -> None:
    scene: Scene = request.getfixturevalue(scene_name)
    _, occ = _carve(scene)
    # The object hull (occlusion-aware) contains the whole object, up to a voxel.
    pts = surface_points_wrist(scene.object, 3000, seed=1)
    assert _contained_within_a_voxel(occ, occ.object, pts) == 1.0
    ratio = occ.volume_m3("object") / scene.object.volume_m3
    assert 0.9 < ratio < VOLUME_BOUND, ratio
    # The hand is carved with hand masks only (as the reference's outlier rule demands), so it
    # contains the part of the hand that every view sees; the object hides the rest.
    pts = surface_points_wrist(scene.hand, 3000, seed=2)
    seen = _seen_in_every_view(scene, pts, "hand")
    assert seen.mean() > 0.5
    # Points on the occlusion boundary can sit in a sliver thinner than a voxel: allow 1 %.
    assert _contained_within_a_voxel(occ, occ.hand, pts[seen]) > 0.99
    assert occ.volume_m3("hand") < VOLUME_BOUND * scene.hand.volume_m3


def test_plain_carving_is_tighter_than_occlusion_aware(cup_scene: Scene) -> None:
    _, aware = _carve(cup_scene, occlusion_aware=True)
    _, plain = _carve(cup_scene, occlusion_aware=False)
    assert np.all(aware.object[plain.object])  # plain carving is a subset
    assert plain.volume_m3("object") < aware.volume_m3("object")


def test_reconstruct_gives_wrist_frame_clouds_and_quality(cup_scene: Scene) -> None:
    # Masks only (the scene carries depth; tests/perception/test_depth_carving.py covers that path).
    res = make_reconstructor(VisualHullConfig(depth_carving=False)).reconstruct(cup_scene.frame, cup_scene.obs)
    assert res.ok, res.reason
    rec = res.reconstruction
    assert rec.backend == "visual_hull" and rec.t_s == cup_scene.frame.t_s
    assert set(rec.ious) == {"left/hand", "left/object", "right/hand", "right/object"}
    assert all(0.5 < v <= 1.0 for v in rec.ious.values()), rec.ious
    assert rec.quality == pytest.approx(sum(rec.ious.values()))
    assert rec.quality >= VisualHullConfig().keep_quality
    # The object cloud lies on the cup (within the hull's over-estimation), in the wrist frame.
    centre = cup_scene.object.T_wrist_shape[:3, 3]
    assert np.linalg.norm(rec.object_points_wrist.mean(axis=0) - centre) < 0.02
    base = rec.object_points_base
    assert np.allclose(base, rec.object_points_wrist @ rec.T_base_wrist[:3, :3].T + rec.T_base_wrist[:3, 3])


def test_single_view_and_three_views() -> None:
    one = make_scene()
    one = dataclasses.replace(one, obs=dataclasses.replace(one.obs, views=one.obs.views[:1]))
    res = make_reconstructor(VisualHullConfig()).reconstruct(one.frame, one.obs)
    assert res.ok, res.reason
    assert set(res.reconstruction.ious) == {"left/hand", "left/object"}

    two = make_scene()
    target = transform_points(two.T_base_wrist @ two.object.T_wrist_shape, np.zeros((1, 3)))[0]
    front = camera("front", target + np.array([-0.85, 0.0, 0.25]), target)
    three = make_scene(calibs=(*two.calibs, front))
    rec3 = make_reconstructor(VisualHullConfig()).reconstruct(three.frame, three.obs)
    assert rec3.ok, rec3.reason
    assert len(rec3.reconstruction.ious) == 6
    # A third view carves more: fewer object points than with two views.
    rec2 = make_reconstructor(VisualHullConfig()).reconstruct(two.frame, two.obs)
    assert len(rec3.reconstruction.object_points_wrist) < len(rec2.reconstruction.object_points_wrist)


@pytest.mark.parametrize("voxel_m", [0.01, 0.013, 0.02])
def test_coarse_to_fine_carving_equals_full_carving(cup_scene: Scene, voxel_m: float) -> None:
    views, _ = gather_views(cup_scene.frame, cup_scene.obs)
    grid = VoxelGrid(0.52, voxel_m)
    fast = carve(grid, views, cup_scene.T_base_wrist, coarse_to_fine=True)
    full = carve(grid, views, cup_scene.T_base_wrist, coarse_to_fine=False)
    assert np.array_equal(fast.hand, full.hand) and np.array_equal(fast.object, full.object)
    assert fast.object.any() and fast.hand.any()
