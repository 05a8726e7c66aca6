"""ObMan and DexYCB loaders on tiny fake datasets written in those layouts; bad paths give InputError."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from core.errors import InputError
from core.types import invert, transform_points
from perception.stereoho.data import parse_spec
from perception.stereoho.datasets import BLENDER_TO_OPENCV, DexYCBDataset, ObManDataset
from perception.stereoho.meshes import close_holes, mesh_tsdf, read_obj
from perception.stereoho.model import sample_tsdf

import torch

CUBE_V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
CUBE_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                   [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def _write_obj(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"v {a} {b} {c}" for a, b, c in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def _joints_cam(wrist: np.ndarray) -> np.ndarray:
    """21 joints (camera frame): the palm faces the camera (-z), fingers along +x."""
    j = np.tile(wrist, (21, 1)).astype(float)
    j[5] = wrist + [0.08, -0.02, 0.0]  # index MCP
    j[9] = wrist + [0.08, 0.0, 0.0]  # middle MCP
    j[17] = wrist + [0.07, 0.03, 0.0]  # pinky MCP
    for k in range(21):
        if k not in (0, 5, 9, 17):
            j[k] = wrist + [0.09, 0.01 * (k % 4), 0.0]
    return j


def _paint(shape, K, T_cam_pts_list):
    """A label image: each (points in camera frame, label) painted as its projected bounding box."""
    seg = np.zeros(shape, np.uint8)
    for pts, label in T_cam_pts_list:
        uv = pts[:, :2] / pts[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        x0, y0 = np.floor(uv.min(0)).astype(int)
        x1, y1 = np.ceil(uv.max(0)).astype(int)
        seg[max(0, y0):y1, max(0, x0):x1] = label
    return seg


# The hand: a 10 x 8 x 2 cm box (open on one side, like MANO's wrist) at the wrist; the object a 5 cm cube in front.
HAND_CENTRE = np.array([0.05, 0.0, 0.5])
OBJ_CENTRE = np.array([0.05, 0.0, 0.46])
HAND_V = CUBE_V * [0.10, 0.08, 0.02] + HAND_CENTRE
HAND_F = CUBE_F[:10]  # two triangles missing: an open mesh


@pytest.fixture(scope="module")
def obman_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("obman")
    split = root / "train"
    for sub in ("rgb", "segm", "meta"):
        (split / sub).mkdir(parents=True)
    _write_obj(root / "ShapeNetCore.v2" / "02876657" / "abc" / "models" / "model_normalized.obj", CUBE_V, CUBE_F)
    with (root / "mano_faces_right.pkl").open("wb") as f:
        pickle.dump(HAND_F, f)
    K = np.array([[480.0, 0, 128], [0, 480.0, 128], [0, 0, 1]])
    A = np.eye(4)
    A[:3, :3] *= 0.05
    A[:3, 3] = OBJ_CENTRE @ BLENDER_TO_OPENCV.T  # model -> Blender camera
    for i in range(2):
        sid = f"{i:08d}"
        meta = {"coords_3d": _joints_cam(np.array([0.0, 0.0, 0.5])) @ BLENDER_TO_OPENCV.T,
                "verts_3d": HAND_V @ BLENDER_TO_OPENCV.T, "side": "right", "class_id": "02876657", "sample_id": "abc",
                "affine_transform": A, "obj_scale": 0.05}
        with (split / "meta" / f"{sid}.pkl").open("wb") as f:
            pickle.dump(meta, f, protocol=2)
        cv2.imwrite(str(split / "rgb" / f"{sid}.jpg"), np.random.default_rng(i).integers(0, 255, (256, 256, 3), dtype=np.uint8))
        seg = _paint((256, 256), K, [(HAND_V, 22), (CUBE_V * 0.05 + OBJ_CENTRE, 100)])
        cv2.imwrite(str(split / "segm" / f"{sid}.png"), np.stack([seg, seg, seg], axis=-1))
    return root


def test_obman_loader_gives_wrist_frame_ground_truth(obman_root: Path, tiny_cfg) -> None:
    ds = parse_spec(f"obman:{obman_root}", tiny_cfg, split="train", cache_dir=str(obman_root / "cache"))
    assert isinstance(ds, ObManDataset) and len(ds) == 2 and ds.views == 1
    s = ds[0]
    R = tiny_cfg.crop_px
    assert s["crops"].shape == (1, 4, R, R) and s["uv"].shape == (1, tiny_cfg.latent**3, 2)
    assert s["crops"][0, 3].sum() > 0  # the object mask channel
    T_cam_wrist = ds.T_cam_wrist(ds.meta(0), "x")
    obj_w = transform_points(invert(T_cam_wrist), OBJ_CENTRE[None])
    hand_w = transform_points(invert(T_cam_wrist), HAND_CENTRE[None])
    assert obj_w[0, 2] > 0  # the object is on the palm side (wrist +z)
    tsdf = {p: torch.from_numpy(s[f"tsdf_{p}"])[None] for p in ("hand", "object")}
    at = lambda p, x: float(sample_tsdf(tsdf[p], torch.from_numpy(x).float()[None], tiny_cfg.cube_m, tiny_cfg.truncation_m))
    assert at("object", obj_w) < -0.015  # inside the 5 cm cube (truncated at 2 cm)
    assert at("hand", hand_w) < 0  # inside the (closed) hand box
    assert at("object", obj_w + [[0.1, 0.1, 0.0]]) == pytest.approx(tiny_cfg.truncation_m)
    # Surface points on the cube's faces: the largest local coordinate is the half side.
    local = np.abs(transform_points(T_cam_wrist, s["points_object"]) - OBJ_CENTRE).max(axis=1)
    assert np.allclose(local, 0.025, atol=1e-6)
    assert list((obman_root / "cache").glob("*.npz"))  # voxelised once
    again = ds[0]
    assert np.array_equal(again["tsdf_object"], s["tsdf_object"])
    geo_only = ObManDataset(obman_root, tiny_cfg, with_views=False)[1]
    assert set(geo_only) == {"tsdf_hand", "tsdf_object", "points_hand", "points_object"}


def test_obman_bad_paths(obman_root: Path, tmp_path: Path, tiny_cfg) -> None:
    with pytest.raises(InputError, match=r"is not a folder \(expected the ObMan layout"):
        parse_spec(f"obman:{tmp_path / 'missing'}", tiny_cfg)
    for sub in ("rgb", "segm", "meta"):
        (obman_root / "val" / sub).mkdir(parents=True, exist_ok=True)
    with pytest.raises(InputError, match="no samples"):
        parse_spec(f"obman:{obman_root}", tiny_cfg, split="val")
    (obman_root / "val" / "meta" / "00000000.pkl").write_bytes(b"garbage")
    ds = ObManDataset(obman_root, tiny_cfg, split="val")
    with pytest.raises(InputError, match="not a readable pickle"):
        ds[0]
    with pytest.raises(InputError, match="does not exist"):
        ObManDataset(obman_root, tiny_cfg, shapenet_root=tmp_path)[0]


class _WritesAFile:
    """A hostile meta file: unpickling it calls Path.write_text."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.write_text, (self.target, "written by a data file"))


def test_a_hostile_obman_meta_never_runs(obman_root: Path, tmp_path: Path, tiny_cfg) -> None:
    victim = tmp_path / "pwned.txt"
    for sub in ("rgb", "segm", "meta"):
        (obman_root / "test" / sub).mkdir(parents=True, exist_ok=True)
    meta = obman_root / "test" / "meta" / "00000000.pkl"
    with meta.open("wb") as f:
        pickle.dump({"coords_3d": _WritesAFile(victim)}, f, protocol=2)
    ds = ObManDataset(obman_root, tiny_cfg, split="test")
    with pytest.raises(InputError, match=r"refused: it names .*getattr.*only numpy arrays"):
        ds.meta(0)
    assert not victim.exists()
    # Protocols 2 to 5 of a real meta (numpy arrays, a scalar, strings) still load.
    good = {"coords_3d": np.ones((21, 3)), "side": "right", "obj_scale": np.float32(0.05), "ids": [1, (2, 3)]}
    for protocol in (2, 3, 4, 5):
        with meta.open("wb") as f:
            pickle.dump(good, f, protocol=protocol)
        from perception.stereoho.datasets import _load_pickle

        loaded = _load_pickle(meta)
        assert np.array_equal(loaded["coords_3d"], good["coords_3d"]) and loaded["obj_scale"] == np.float32(0.05)


@pytest.fixture(scope="module")
def dexycb_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dexycb")
    serials = ["836212060125", "839512060362"]
    K = {"fx": 600.0, "fy": 600.0, "ppx": 320.0, "ppy": 240.0}
    (root / "calibration" / "intrinsics").mkdir(parents=True)
    for s in serials:
        (root / "calibration" / "intrinsics" / f"{s}_640x480.yml").write_text(yaml.safe_dump({"color": K}))
    T2 = np.eye(4)  # camera 2 -> master: 15 cm to the right, turned 15 degrees towards the hand
    a = np.deg2rad(-15)
    T2[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T2[:3, 3] = [0.15, 0.0, 0.02]
    extr = {"extrinsics": {serials[0]: np.eye(4)[:3].ravel().tolist(), serials[1]: T2[:3].ravel().tolist()}}
    (root / "calibration" / "extrinsics_20200702_151821").mkdir(parents=True)
    (root / "calibration" / "extrinsics_20200702_151821" / "extrinsics.yml").write_text(yaml.safe_dump(extr))
    _write_obj(root / "models" / "025_mug" / "textured_simple.obj", CUBE_V * 0.05, CUBE_F)
    np.save(root / "mano_faces_right.npy", HAND_F)
    seq = root / "20200709-subject-01" / "20200709_141754"
    seq.mkdir(parents=True)
    (seq / "meta.yml").write_text(yaml.safe_dump({"serials": serials, "ycb_ids": [14], "ycb_grasp_ind": 0,
                                                  "mano_sides": ["right"], "extrinsics": "20200702_151821", "num_frames": 2}))
    Kmat = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    pose0 = np.eye(4)
    pose0[:3, 3] = OBJ_CENTRE
    for s, T_master_cam in zip(serials, [np.eye(4), T2]):
        T_cam_cam0 = invert(T_master_cam)  # cam0 is the master frame
        (seq / s).mkdir()
        for frame in range(2):
            hand_c = transform_points(T_cam_cam0, HAND_V)
            obj_c = transform_points(T_cam_cam0, CUBE_V * 0.05 + OBJ_CENTRE)
            seg = _paint((480, 640), Kmat, [(hand_c, 255), (obj_c, 14)])
            np.savez(seq / s / f"labels_{frame:06d}.npz", seg=seg, pose_y=(T_cam_cam0 @ pose0)[None, :3],
                     joint_3d=transform_points(T_cam_cam0, _joints_cam(np.array([0.0, 0.0, 0.5])))[None])
            cv2.imwrite(str(seq / s / f"color_{frame:06d}.jpg"), np.full((480, 640, 3), 90, np.uint8))
            np.save(seq / s / f"hand_verts_{frame:06d}.npy", hand_c)
    return root


def test_dexycb_loader_gives_two_calibrated_views(dexycb_root: Path, tiny_cfg) -> None:
    ds = parse_spec(f"dexycb:{dexycb_root}", tiny_cfg, frame_stride=1)
    assert isinstance(ds, DexYCBDataset) and len(ds) == 2 and ds.views == 2
    s = ds[1]
    assert s["crops"].shape[:2] == (2, 4)
    assert np.all(s["geom"][:, :, 4].sum(axis=1) > 0)  # cells project into both crops
    # The object's surface points: on the 5 cm cube around OBJ_CENTRE (cam0 = master frame).
    from perception.hands.pose import wrist_frame_from_points

    T_cam0_wrist = wrist_frame_from_points(_joints_cam(np.array([0.0, 0.0, 0.5])), "right")
    local = np.abs(transform_points(T_cam0_wrist, s["points_object"]) - OBJ_CENTRE).max(axis=1)
    assert np.allclose(local, 0.025, atol=1e-5)
    assert float(s["tsdf_object"].min()) < -0.015


def test_dexycb_bad_paths(dexycb_root: Path, tmp_path: Path, tiny_cfg) -> None:
    with pytest.raises(InputError, match="expected the DexYCB layout"):
        parse_spec(f"dexycb:{tmp_path}", tiny_cfg)
    with pytest.raises(InputError, match="not among the sequence's serials"):
        DexYCBDataset(dexycb_root, tiny_cfg, serials=("000",))


def test_mesh_tsdf_of_a_cube_and_hole_closing() -> None:
    v, f = close_holes(CUBE_V, CUBE_F[:10])
    assert len(f) > 10 and len(v) == 9
    tsdf = mesh_tsdf(CUBE_V * 0.1, CUBE_F, cube_m=0.32, grid=32, truncation_m=0.03)
    c = tsdf[15:17, 15:17, 15:17]
    assert np.all(c < -0.04 + 0.011) and tsdf[0, 0, 0] == pytest.approx(0.03)
    # Exact SDF at the voxel centres, within a quarter voxel where not truncated.
    from perception.stereoho.geometry import grid_points

    p = grid_points(0.32, 32)
    q = np.abs(p) - 0.05
    exact = (np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)).reshape(32, 32, 32)
    band = np.abs(exact) < 0.03
    assert np.abs(tsdf[band] - exact[band]).max() < 0.004
    with pytest.raises(InputError, match="does not exist"):
        read_obj("/nonexistent.obj")
