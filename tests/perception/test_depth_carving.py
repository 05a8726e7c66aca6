"""Visual hull with depth carving: free space in front of trusted depth readings is carved away.

The cell's two side cameras (at (0.05, +-0.80, 0.70) looking at (0.6, 0, 0.35), ~100 deg apart)
see a box as a rhombus three times its width; aligned depth carves it back to the box. Readings
through glass (far beyond the wrist cube) and missing readings must change nothing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from core.configbase import backend_config
from perception.config import ReconstructionConfig, VisualHullConfig
from perception.reconstruction import gather_views
from perception.reconstruction.visual_hull import DepthCarving, HullOccupancy, VisualHullReconstructor, carve
from tests.perception.synthetic import (
    CONTACT_GAP_M,
    HAND_BOX_M,
    Box,
    Scene,
    camera,
    make_scene,
    pose,
    surface_points_wrist,
)

CELL_TARGET_M = np.array([0.6, 0.0, 0.35])
CELL_EYES_M = {"left": np.array([0.05, 0.80, 0.70]), "right": np.array([0.05, -0.80, 0.70])}
# The sim's wrist at handover location 1: turned to face the robot (wrist x, y = base -x, -y), z up.
CELL_T_BASE_WRIST = pose((0.0, 0.0, np.pi), (0.655, -0.01, 0.304))
TEA_BOX_M = (0.125, 0.07, 0.13)  # depth x, width y (the gripper's closing axis), height z
VOXEL_M = VisualHullConfig().voxel_m
# The width is measured above this height in the wrist frame: lower down, object voxels that sit
# against the palm's sides (kept by occlusion-aware carving) are as wide as the hand.
ABOVE_PALM_M = HAND_BOX_M[2] / 2 + 0.03


def _cell_box_scene(y_offset_m: float = 0.0) -> Scene:
    """The tea box on the palm, seen by the cell's two cameras, with exact depth."""
    centre = (0.05, y_offset_m, HAND_BOX_M[2] / 2 + CONTACT_GAP_M + TEA_BOX_M[2] / 2)
    calibs = tuple(camera(name, eye, CELL_TARGET_M) for name, eye in CELL_EYES_M.items())
    return make_scene(Box(TEA_BOX_M, pose(xyz=centre)), T_base_wrist=CELL_T_BASE_WRIST, calibs=calibs,
                      with_depth=True)


@pytest.fixture(scope="module")
def cell_box() -> Scene:
    return _cell_box_scene()


def _with_depth(scene: Scene, depth_of: dict[str, np.ndarray | None]) -> Scene:
    """The scene with the named views' depth images replaced (None: the view has no depth)."""
    frames = tuple(dataclasses.replace(f, depth_m=depth_of.get(f.camera, f.depth_m)) for f in scene.frame.frames)
    return dataclasses.replace(scene, frame=dataclasses.replace(scene.frame, frames=frames))


def _carve(scene: Scene, **cfg: object) -> HullOccupancy:
    views, reason = gather_views(scene.frame, scene.obs)
    assert views, reason
    return VisualHullReconstructor(backend_config(ReconstructionConfig, **cfg)).carve(views, scene.T_base_wrist)


def _width_y_m(occ: HullOccupancy) -> float:
    """Extent along the wrist y axis of the object voxels above the palm, voxels counted whole."""
    i, j, k = np.nonzero(occ.object)
    y = occ.grid.axis_m[j[occ.grid.axis_m[k] > ABOVE_PALM_M]]
    return float(y.max() - y.min() + occ.grid.voxel_m)


def _contained(occ: HullOccupancy, scene: Scene) -> float:
    """Fraction of the object's surface within one voxel of the object hull."""
    ijk, inside = occ.grid.index_of(surface_points_wrist(scene.object, 3000, seed=1))
    grown = binary_dilation(occ.object, structure=np.ones((3, 3, 3), bool))
    return float(np.mean(inside & grown[ijk[:, 0], ijk[:, 1], ijk[:, 2]]))


@pytest.mark.parametrize("y_offset_m", [0.0, 0.005])  # faces on voxel centres / between them
def test_depth_carves_the_two_view_rhombus_back_to_the_box(y_offset_m: float) -> None:
    scene = _cell_box_scene(y_offset_m)
    silhouettes = _carve(scene, depth_carving=False)
    with_depth = _carve(scene)
    true_w = TEA_BOX_M[1]
    # Silhouettes alone: the rhombus, too wide for the 2F-85 (85 mm).
    assert _width_y_m(silhouettes) > true_w + 0.1
    # With depth: within two voxels of the truth, and the box still inside the hull.
    assert abs(_width_y_m(with_depth) - true_w) <= 2 * VOXEL_M + 1e-6, _width_y_m(with_depth)
    assert _contained(with_depth, scene) == 1.0
    assert with_depth.volume_m3("object") < 0.75 * silhouettes.volume_m3("object")
    # Carving only removes: depth never adds a voxel the silhouettes had carved.
    assert not np.any(with_depth.object & ~silhouettes.object)
    assert not np.any(with_depth.hand & ~silhouettes.hand)


def test_depth_carving_keeps_the_default_scenes_inside_the_hull(cup_scene: Scene, box_scene: Scene) -> None:
    for scene in (cup_scene, box_scene):
        occ = _carve(scene)
        assert _contained(occ, scene) == 1.0
        assert occ.volume_m3("object") <= _carve(scene, depth_carving=False).volume_m3("object")


def test_readings_through_glass_carve_nothing_of_it(cell_box: Scene) -> None:
    """Object pixels read the background 2.5 m away (inside depth_max_m, far beyond the cube)."""
    silhouettes = _carve(cell_box, depth_carving=False)
    glass, glass_on_hand = {}, {}
    for f, view in zip(cell_box.frame.frames, cell_box.obs.views):
        through = np.where(view.object_mask, np.float32(2.5), f.depth_m)
        glass[f.camera] = np.where(view.hand_mask, np.float32(0.0), through)  # no reading on the hand
        glass_on_hand[f.camera] = through  # the hand is read as it is
    occ = _carve(_with_depth(cell_box, glass))
    np.testing.assert_array_equal(occ.object, silhouettes.object)
    np.testing.assert_array_equal(occ.hand, silhouettes.hand)
    # With the hand's true readings the free space in front of the hand goes, but the glass stays.
    occ = _carve(_with_depth(cell_box, glass_on_hand))
    assert _contained(occ, cell_box) == 1.0
    assert _width_y_m(occ) == pytest.approx(_width_y_m(silhouettes))


@pytest.mark.parametrize("bad", [0.0, np.nan, 0.05, 3.5])  # none, NaN, below depth_min_m, above depth_max_m
def test_invalid_readings_carve_nothing(cell_box: Scene, bad: float) -> None:
    silhouettes = _carve(cell_box, depth_carving=False)
    frames = {f.camera: np.full_like(f.depth_m, np.float32(bad)) for f in cell_box.frame.frames}
    occ = _carve(_with_depth(cell_box, frames))
    np.testing.assert_array_equal(occ.object, silhouettes.object)
    np.testing.assert_array_equal(occ.hand, silhouettes.hand)


def test_switch_off_and_views_without_depth(cell_box: Scene) -> None:
    silhouettes = _carve(cell_box, depth_carving=False)
    no_depth = _carve(_with_depth(cell_box, {"left": None, "right": None}))
    np.testing.assert_array_equal(no_depth.object, silhouettes.object)
    # One view with depth carves what it sees; the other carves with its masks only.
    one = _carve(_with_depth(cell_box, {"right": None}))
    both = _carve(cell_box)
    assert both.volume_m3("object") <= one.volume_m3("object") < silhouettes.volume_m3("object")
    assert not np.any(one.object & ~silhouettes.object)


def test_carve_with_and_without_coarse_to_fine_agree(cell_box: Scene) -> None:
    views, _ = gather_views(cell_box.frame, cell_box.obs)
    depth = DepthCarving.from_config(VisualHullConfig())
    assert depth is not None
    fine = carve(VisualHullReconstructor(VisualHullConfig()).grid, views, cell_box.T_base_wrist,
                 coarse_to_fine=False, depth=depth)
    coarse = _carve(cell_box)
    np.testing.assert_array_equal(fine.object, coarse.object)
    np.testing.assert_array_equal(fine.hand, coarse.hand)


def test_reconstruct_uses_the_frame_depth(cell_box: Scene) -> None:
    """End to end: the reconstruction's object cloud is narrow enough to grasp across y."""
    for cfg, narrow in ((VisualHullConfig(), True), (VisualHullConfig(depth_carving=False), False)):
        res = VisualHullReconstructor(cfg).reconstruct(cell_box.frame, cell_box.obs)
        assert res.ok, res.reason
        pts = res.reconstruction.object_points_wrist
        above = pts[pts[:, 2] > ABOVE_PALM_M]
        width = float(np.ptp(above[:, 1]))
        assert (width < 0.075) == narrow, width


def test_wrong_size_depth_is_an_input_error(cell_box: Scene) -> None:
    from perception.reconstruction import ReconstructionInputError

    bad = _with_depth(cell_box, {"left": np.zeros((10, 10), np.float32)})
    with pytest.raises(ReconstructionInputError, match="depth"):
        VisualHullReconstructor(VisualHullConfig()).reconstruct(bad.frame, bad.obs)


def test_config_rejects_a_non_positive_margin() -> None:
    with pytest.raises(ValueError, match="depth_carve_margin_m"):
        VisualHullConfig(depth_carve_margin_m=0.0)
