"""ObMan and DexYCB loaders, against the layouts those datasets document.

ObMan (Hasson et al. 2019; github.com/hassony2/obman, one view per sample)::

    ROOT/{train,val,test}/rgb/00000000.jpg      RGB, 256 x 256, K = [[480, 0, 128], [0, 480, 128], [0, 0, 1]]
    ROOT/{split}/segm/00000000.png              first channel (cv2's B): hand 22|24 (right) or 21|23 (left), object 100
    ROOT/{split}/meta/00000000.pkl              dict: coords_3d (21, 3) joints and verts_3d (778, 3) MANO
                                                vertices, both in Blender camera coordinates; side; class_id,
                                                sample_id (the ShapeNet model); affine_transform (4 x 4,
                                                model -> Blender camera)
    SHAPENET/{class_id}/{sample_id}/models/model_normalized.obj
    MANO faces: mano_faces_{right,left}.pkl (from the obman repository), in ROOT unless given

Blender camera coordinates become OpenCV ones with diag(1, -1, -1) (ObMan's ``cam_extr``).

DexYCB (Chao et al. 2021; github.com/NVlabs/dex-ycb-toolkit, two of the eight cameras per sample)::

    ROOT/calibration/intrinsics/{serial}_640x480.yml     color: {fx, fy, ppx, ppy}
    ROOT/calibration/extrinsics_{name}/extrinsics.yml    extrinsics: {serial: 12 numbers, the 3 x 4 camera -> master}
    ROOT/models/{ycb_name}/textured_simple.obj
    ROOT/{subject}/{sequence}/meta.yml                   serials, ycb_ids, ycb_grasp_ind, mano_sides, extrinsics, num_frames
    ROOT/{subject}/{sequence}/{serial}/color_000000.jpg
    ROOT/{subject}/{sequence}/{serial}/labels_000000.npz  seg (255 hand, YCB id per object), pose_y (objects, 3, 4)
                                                          object -> this camera, joint_3d (1, 21, 3) this camera
    ROOT/{subject}/{sequence}/{serial}/hand_verts_000000.npy   (778, 3) MANO vertices in this camera's frame

DexYCB ships MANO parameters, not vertices; the MANO model is licensed separately, so the hand
vertices are read from ``hand_verts_*.npy`` files that the user exports once with the toolkit's
MANO layer (``dex_ycb_toolkit`` + ``manopth``: ``verts = mano_layer(pose_m[:, :48], betas, pose_m[:, 48:])``).

The wrist frame of every sample comes from the 21 joints with ``perception.hands.pose``'s
convention, so the model learns in the frame the live chain gives it.
"""

from __future__ import annotations

import hashlib
import logging
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from core.errors import InputError
from core.types import CameraCalibration, Mat4, invert, transform_points
from perception.hands.pose import wrist_frame_from_points
from perception.stereoho.inference import prepare_view
from perception.stereoho.meshes import mesh_tsdf, read_obj, sample_surface
from perception.stereoho.model import ModelConfig

logger = logging.getLogger(__name__)

OBMAN_K = np.array([[480.0, 0.0, 128.0], [0.0, 480.0, 128.0], [0.0, 0.0, 1.0]])
BLENDER_TO_OPENCV = np.diag([1.0, -1.0, -1.0])
OBMAN_OBJECT_LABEL = 100
OBMAN_HAND_LABELS = {"right": (22, 24), "left": (21, 23)}
DEXYCB_HAND_LABEL = 255
YCB_CLASSES = {
    1: "002_master_chef_can", 2: "003_cracker_box", 3: "004_sugar_box", 4: "005_tomato_soup_can",
    5: "006_mustard_bottle", 6: "007_tuna_fish_can", 7: "008_pudding_box", 8: "009_gelatin_box",
    9: "010_potted_meat_can", 10: "011_banana", 11: "019_pitcher_base", 12: "021_bleach_cleanser",
    13: "024_bowl", 14: "025_mug", 15: "035_power_drill", 16: "036_wood_block", 17: "037_scissors",
    18: "040_large_marker", 19: "051_large_clamp", 20: "052_extra_large_clamp", 21: "061_foam_brick",
}


def _read_image(path: Path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"image {path} is missing or not readable")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class _TSDFCache:
    """T-SDFs on disk (``.npz`` per sample and grid), so meshes are voxelised once."""

    def __init__(self, folder: str | Path | None, cfg: ModelConfig) -> None:
        self.folder = Path(folder) if folder else None
        self.tag = f"g{cfg.grid}_c{cfg.cube_m:.4f}_t{cfg.truncation_m:.4f}"
        if self.folder:
            self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path | None:
        if not self.folder:
            return None
        return self.folder / f"{hashlib.sha1(key.encode()).hexdigest()[:16]}_{self.tag}.npz"

    def get(self, key: str) -> dict[str, NDArray] | None:
        p = self.path(key)
        if p is None or not p.is_file():
            return None
        with np.load(p) as z:
            return {k: z[k] for k in z.files}

    def put(self, key: str, arrays: dict[str, NDArray]) -> None:
        p = self.path(key)
        if p is not None:
            tmp = p.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, **arrays)
            tmp.replace(p)


def _geometry_sample(cfg: ModelConfig, T_wrist_frame: Mat4, hand: tuple[NDArray, NDArray], obj: tuple[NDArray, NDArray],
                     points: int, rng: np.random.Generator) -> dict[str, NDArray]:
    """T-SDFs and surface points of hand and object meshes given in some frame, in the wrist frame."""
    out: dict[str, NDArray] = {}
    for part, (v, f) in (("hand", hand), ("object", obj)):
        vw = transform_points(T_wrist_frame, v)
        out[f"tsdf_{part}"] = mesh_tsdf(vw, f, cube_m=cfg.cube_m, grid=cfg.grid, truncation_m=cfg.truncation_m, rng=rng)
        out[f"points_{part}"] = sample_surface(vw, f, points, rng).astype(np.float32)
    return out


def _views_sample(cfg: ModelConfig, views: list[tuple[NDArray, NDArray, NDArray, CameraCalibration]],
                  T_base_wrist: Mat4, where: str) -> dict[str, NDArray]:
    vts = []
    for image, hand_m, obj_m, calib in views:
        vt = prepare_view(cfg, image, hand_m, obj_m, calib, T_base_wrist)
        if vt is None:
            raise InputError(f"{where}: camera {calib.name!r} has no hand or object pixels")
        vts.append(vt)
    return {"crops": np.stack([v.crop for v in vts]), "uv": np.stack([v.uv for v in vts]),
            "geom": np.stack([v.geom for v in vts])}


# -- ObMan -------------------------------------------------------------------------------------------

# What an ObMan meta or MANO faces file may name: numpy arrays, dtypes and scalars (under numpy 1's
# and numpy 2's module names), the byte decoder protocol-2 pickles of arrays use, and a few
# builtin value types (also under Python 2's module name). Plain
# containers, numbers and strings need no name. Anything else (a reduce that runs a function: write
# a file, start a process) is refused before it runs.
_PICKLE_ALLOWED: frozenset[tuple[str, str]] = frozenset(
    [(mod, name) for mod in ("numpy.core.multiarray", "numpy._core.multiarray") for name in ("_reconstruct", "scalar")]
    + [(mod, "_frombuffer") for mod in ("numpy.core.numeric", "numpy._core.numeric")]
    + [("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode")]
    + [(mod, name) for mod in ("builtins", "__builtin__") for name in ("set", "frozenset", "complex", "slice")]
)


class _DataUnpickler(pickle.Unpickler):
    """Admits only numpy arrays and plain containers: a data file never runs code."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _PICKLE_ALLOWED:
            raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a data file")
        return super().find_class(module, name)


def _load_pickle(path: Path) -> Any:
    """Load an ObMan pickle (numpy arrays and containers only). Raises ``InputError``."""
    try:
        with path.open("rb") as f:
            return _DataUnpickler(f, encoding="latin1").load()  # ObMan's files are Python 2 pickles
    except FileNotFoundError:
        raise InputError(f"{path} does not exist") from None
    except pickle.UnpicklingError as exc:
        if "not allowed in a data file" in str(exc):
            raise InputError(f"{path} is refused: it names {str(exc).split(' is not allowed')[0]}, and a data file "
                             "may hold only numpy arrays and plain containers (a pickle that names code runs it)") from None
        raise InputError(f"{path} is not a readable pickle ({exc.__class__.__name__})") from None
    except Exception as exc:  # noqa: BLE001 - any unreadable pickle is a corrupt dataset
        raise InputError(f"{path} is not a readable pickle ({exc.__class__.__name__})") from None


class ObManDataset:
    """``obman:ROOT``: one view per sample (ObMan renders each grasp from one camera)."""

    views = 1

    def __init__(self, root: str | Path, cfg: ModelConfig, *, split: str = "train", with_views: bool = True,
                 shapenet_root: str | Path | None = None, mano_faces: str | Path | None = None,
                 cache_dir: str | Path | None = None, points: int = 2048, limit: int = 0) -> None:
        self.root = Path(root)
        self.split_dir = self.root / split
        self.cfg, self.with_views, self.points = cfg, with_views, points
        for sub in ("rgb", "segm", "meta"):
            if not (self.split_dir / sub).is_dir():
                raise InputError(f"obman:{root}: {self.split_dir / sub} is not a folder (expected the ObMan layout "
                                 f"ROOT/{{train,val,test}}/{{rgb,segm,meta}})")
        self.ids = sorted(p.stem for p in (self.split_dir / "meta").glob("*.pkl"))
        if limit:
            self.ids = self.ids[:limit]
        if not self.ids:
            raise InputError(f"obman:{root}: no samples in {self.split_dir / 'meta'}")
        self.shapenet = Path(shapenet_root) if shapenet_root else self.root / "ShapeNetCore.v2"
        faces_dir = Path(mano_faces) if mano_faces else self.root
        self._faces_dir = faces_dir
        self._faces: dict[str, NDArray] = {}
        self.cache = _TSDFCache(cache_dir, cfg)
        self.calib = CameraCalibration(name="obman", K=OBMAN_K.copy(), dist=np.zeros(5), width=256, height=256,
                                       T_base_cam=np.eye(4))

    def __len__(self) -> int:
        return len(self.ids)

    def faces(self, side: str) -> NDArray:
        if side not in self._faces:
            path = self._faces_dir / f"mano_faces_{side}.pkl"
            self._faces[side] = np.asarray(_load_pickle(path), dtype=np.int64)
        return self._faces[side]

    def meta(self, i: int) -> dict[str, Any]:
        path = self.split_dir / "meta" / f"{self.ids[i]}.pkl"
        m = _load_pickle(path)
        missing = [k for k in ("coords_3d", "verts_3d", "side", "class_id", "sample_id", "affine_transform") if k not in m]
        if missing:
            raise InputError(f"{path}: ObMan meta without {', '.join(missing)}")
        return m

    def T_cam_wrist(self, meta: dict[str, Any], where: str) -> Mat4:
        joints = np.asarray(meta["coords_3d"], dtype=np.float64) @ BLENDER_TO_OPENCV.T
        T = wrist_frame_from_points(joints, str(meta["side"]))
        if T is None:
            raise InputError(f"{where}: degenerate hand joints (no wrist frame)")
        return T

    def __getitem__(self, i: int) -> dict[str, NDArray]:
        sid = self.ids[i]
        where = f"obman {self.split_dir.name}/{sid}"
        meta = self.meta(i)
        side = str(meta["side"])
        T_cam_wrist = self.T_cam_wrist(meta, where)
        T_wrist_cam = invert(T_cam_wrist)
        key = f"obman/{self.split_dir.name}/{sid}"
        geo = self.cache.get(key)
        if geo is None:
            hand_v = np.asarray(meta["verts_3d"], dtype=np.float64) @ BLENDER_TO_OPENCV.T
            obj_path = self.shapenet / str(meta["class_id"]) / str(meta["sample_id"]) / "models" / "model_normalized.obj"
            ov, of = read_obj(obj_path)
            A = np.asarray(meta["affine_transform"], dtype=np.float64)
            ov = (np.c_[ov, np.ones(len(ov))] @ A.T)[:, :3] @ BLENDER_TO_OPENCV.T
            rng = np.random.default_rng(int(hashlib.sha1(key.encode()).hexdigest()[:8], 16))
            geo = _geometry_sample(self.cfg, T_wrist_cam, (hand_v, self.faces(side)), (ov, of), self.points, rng)
            self.cache.put(key, geo)
        if not self.with_views:
            return geo
        image = _read_image(self.split_dir / "rgb" / f"{sid}.jpg")
        segm = cv2.imread(str(self.split_dir / "segm" / f"{sid}.png"), cv2.IMREAD_COLOR)
        if segm is None:
            raise InputError(f"{where}: segmentation {self.split_dir / 'segm' / (sid + '.png')} is missing or not readable")
        labels = segm[:, :, 0]
        hand_m = np.isin(labels, OBMAN_HAND_LABELS.get(side, (22, 24)))
        obj_m = labels == OBMAN_OBJECT_LABEL
        return {**geo, **_views_sample(self.cfg, [(image, hand_m, obj_m, self.calib)], T_cam_wrist, where)}


# -- DexYCB ------------------------------------------------------------------------------------------

def _load_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path} does not exist") from None
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"{path} is not readable YAML ({exc.__class__.__name__})") from None


@dataclass(frozen=True)
class _DexItem:
    seq: Path
    frame: int
    serials: tuple[str, ...]
    ycb_id: int
    side: str
    calibs: tuple[CameraCalibration, ...]


class DexYCBDataset:
    """``dexycb:ROOT``: two calibrated views per sample (``serials``: which two; default the first two)."""

    views = 2

    def __init__(self, root: str | Path, cfg: ModelConfig, *, with_views: bool = True, serials: tuple[str, ...] = (),
                 frame_stride: int = 10, cache_dir: str | Path | None = None, points: int = 2048, limit: int = 0) -> None:
        self.root = Path(root)
        self.cfg, self.with_views, self.points = cfg, with_views, points
        if not (self.root / "calibration").is_dir() or not (self.root / "models").is_dir():
            raise InputError(f"dexycb:{root}: expected the DexYCB layout (ROOT/calibration, ROOT/models, "
                             "ROOT/<subject>/<sequence>/meta.yml)")
        metas = sorted(self.root.glob("*/*/meta.yml"))
        if not metas:
            raise InputError(f"dexycb:{root}: no sequences (ROOT/<subject>/<sequence>/meta.yml)")
        self.cache = _TSDFCache(cache_dir, cfg)
        self.items: list[_DexItem] = []
        for meta_path in metas:
            m = _load_yaml(meta_path)
            try:
                all_serials = [str(s) for s in m["serials"]]
                use = tuple(serials) if serials else tuple(all_serials[:2])
                ycb_id = int(m["ycb_ids"][int(m["ycb_grasp_ind"])])
                side = str(m["mano_sides"][0])
                extr_name = str(m["extrinsics"])
                n = int(m["num_frames"])
            except (KeyError, IndexError, TypeError, ValueError) as exc:
                raise InputError(f"{meta_path}: not a DexYCB meta.yml ({exc.__class__.__name__}: {exc})") from None
            if len(use) < 1 or any(s not in all_serials for s in use):
                raise InputError(f"{meta_path}: cameras {list(use)} not among the sequence's serials {all_serials}")
            calibs = tuple(self._calibration(s, extr_name) for s in use)
            for frame in range(0, n, max(1, frame_stride)):
                self.items.append(_DexItem(meta_path.parent, frame, use, ycb_id, side, calibs))
        if limit:
            self.items = self.items[:limit]
        self.views = len(self.items[0].serials)

    def _calibration(self, serial: str, extr_name: str) -> CameraCalibration:
        intr = _load_yaml(self.root / "calibration" / "intrinsics" / f"{serial}_640x480.yml")
        extr = _load_yaml(self.root / "calibration" / f"extrinsics_{extr_name}" / "extrinsics.yml")
        try:
            c = intr["color"]
            K = np.array([[c["fx"], 0.0, c["ppx"]], [0.0, c["fy"], c["ppy"]], [0.0, 0.0, 1.0]], dtype=np.float64)
            T = np.eye(4)
            T[:3, :] = np.asarray(extr["extrinsics"][serial], dtype=np.float64).reshape(3, 4)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"dexycb: calibration of camera {serial} is incomplete ({exc})") from None
        return CameraCalibration(name=serial, K=K, dist=np.zeros(5), width=640, height=480, T_base_cam=T)

    def __len__(self) -> int:
        return len(self.items)

    def _labels(self, item: _DexItem, serial: str) -> dict[str, NDArray]:
        p = item.seq / serial / f"labels_{item.frame:06d}.npz"
        try:
            with np.load(p) as z:
                return {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise InputError(f"{p} does not exist") from None
        except Exception as exc:  # noqa: BLE001
            raise InputError(f"{p} is not a readable npz ({exc.__class__.__name__})") from None

    def __getitem__(self, i: int) -> dict[str, NDArray]:
        item = self.items[i]
        s0 = item.serials[0]
        where = f"dexycb {item.seq.relative_to(self.root)}/{s0}/{item.frame:06d}"
        lab0 = self._labels(item, s0)
        joints = np.asarray(lab0["joint_3d"], dtype=np.float64).reshape(-1, 21, 3)[0]
        if np.all(joints == -1):
            raise InputError(f"{where}: no hand in this frame (joint_3d is -1)")
        T_cam0_wrist = wrist_frame_from_points(joints, item.side)
        if T_cam0_wrist is None:
            raise InputError(f"{where}: degenerate hand joints (no wrist frame)")
        T_base_wrist = item.calibs[0].T_base_cam @ T_cam0_wrist
        key = f"dexycb/{item.seq.relative_to(self.root)}/{s0}/{item.frame}"
        geo = self.cache.get(key)
        if geo is None:
            name = YCB_CLASSES.get(item.ycb_id)
            if name is None:
                raise InputError(f"{where}: unknown YCB id {item.ycb_id}")
            ov, of = read_obj(self.root / "models" / name / "textured_simple.obj")
            grasp = list(_load_yaml(item.seq / "meta.yml")["ycb_ids"]).index(item.ycb_id)
            P = np.eye(4)
            P[:3, :] = np.asarray(lab0["pose_y"][grasp], dtype=np.float64)
            ov_cam = transform_points(P, ov)
            hv_path = item.seq / s0 / f"hand_verts_{item.frame:06d}.npy"
            if not hv_path.is_file():
                raise InputError(f"{where}: {hv_path.name} is missing: export the MANO vertices once with the DexYCB "
                                 "toolkit's MANO layer (see perception/stereoho/datasets.py)")
            hv = np.load(hv_path).astype(np.float64).reshape(-1, 3)
            faces_path = self.root / f"mano_faces_{item.side}.npy"
            if not faces_path.is_file():
                raise InputError(f"{where}: {faces_path} is missing (the MANO faces, (1538, 3) int, as .npy)")
            hf = np.load(faces_path).astype(np.int64)
            rng = np.random.default_rng(int(hashlib.sha1(key.encode()).hexdigest()[:8], 16))
            geo = _geometry_sample(self.cfg, invert(T_cam0_wrist), (hv, hf), (ov_cam, of), self.points, rng)
            self.cache.put(key, geo)
        if not self.with_views:
            return geo
        views = []
        for serial, calib in zip(item.serials, item.calibs):
            lab = lab0 if serial == s0 else self._labels(item, serial)
            seg = np.asarray(lab["seg"])
            image = _read_image(item.seq / serial / f"color_{item.frame:06d}.jpg")
            views.append((image, seg == DEXYCB_HAND_LABEL, seg == item.ycb_id, calib))
        return {**geo, **_views_sample(self.cfg, views, T_base_wrist, where)}
