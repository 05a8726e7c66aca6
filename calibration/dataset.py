"""The sample folder: what capture writes and solve and check read.

::

    DIR/
      board.yaml         {type, squares_x, squares_y, square_m, marker_m, dictionary}
      camera.yaml        {K, dist, width, height} (+ name, serial, model: where they came from)
      samples/NNN.png    (or NNN.jpg) the camera image of sample NNN
      samples/NNN.json   {"tcp_pose": [x, y, z, rx, ry, rz]}: the UR pose vector of the TCP in the
                         base frame (m, axis-angle rad) when the image was taken

Every reader raises ``InputError`` with one sentence naming the file and what is wrong.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from calibration.board import BoardSpec, load_board, save_board
from core.errors import InputError
from core.geometry import pose_from_vector, vector_from_pose
from core.types import Mat4

logger = logging.getLogger(__name__)

IMAGE_EXTS = (".png", ".jpg", ".jpeg")
_STEM = re.compile(r"^\d{3,6}$")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour stream (the RealSense factory values when captured live)."""

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    width: int
    height: int
    extra: dict[str, Any] = field(default_factory=dict)  # name, serial, model (informational)

    def to_dict(self) -> dict[str, Any]:
        return {"K": self.K.tolist(), "dist": self.dist.tolist(), "width": self.width, "height": self.height,
                **self.extra}


def intrinsics_from_dict(data: Any, origin: str) -> Intrinsics:
    """Validate ``{K, dist, width, height}``. Raises ``InputError``."""
    if not isinstance(data, dict):
        raise InputError(f"{origin} must be a mapping with K, dist, width and height")
    try:
        K = np.asarray(data["K"], dtype=np.float64)
        dist = np.asarray(data["dist"], dtype=np.float64).reshape(-1)
        width, height = int(data["width"]), int(data["height"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{origin}: K (3x3), dist (list), width and height (integers) are required") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{origin}: K must be a 3x3 matrix with positive focal lengths")
    if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
        raise InputError(f"{origin}: dist must have 4, 5, 8, 12 or 14 finite coefficients, got {dist.size}")
    if width <= 0 or height <= 0:
        raise InputError(f"{origin}: width and height must be positive")
    extra = {k: data[k] for k in ("name", "serial", "model") if k in data}
    return Intrinsics(K, dist, width, height, extra)


@dataclass(frozen=True)
class Sample:
    stem: str  # "000", "001", ...
    image_path: Path
    T_base_tcp: Mat4


@dataclass(frozen=True)
class SampleFolder:
    root: Path
    board: BoardSpec
    intrinsics: Intrinsics
    samples: tuple[Sample, ...]

    def load_image(self, sample: Sample) -> NDArray[np.uint8]:
        """The sample's image (BGR). Raises ``InputError`` for an unreadable or wrong-sized image."""
        img = cv2.imread(str(sample.image_path), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{sample.image_path} is not a readable image (corrupt or truncated); delete it and "
                             f"its .json, or capture it again")
        h, w = img.shape[:2]
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise InputError(f"{sample.image_path} is {w}x{h} but camera.yaml says {self.intrinsics.width}x"
                             f"{self.intrinsics.height}")
        return img


def _read_yaml(path: Path, what: str) -> Any:
    if not path.is_file():
        raise InputError(f"{path} does not exist: a sample folder needs {what}")
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path} cannot be read as YAML ({exc.__class__.__name__})") from None


def load_intrinsics(path: Path) -> Intrinsics:
    return intrinsics_from_dict(_read_yaml(path, "camera.yaml with the intrinsics K, dist, width, height"), str(path))


def read_tcp_pose(path: Path) -> Mat4:
    """``{"tcp_pose": [6 numbers]}`` to ``T_base_tcp``. Raises ``InputError``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path} cannot be read ({exc.__class__.__name__})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path} is not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}") from None
    pose = data.get("tcp_pose") if isinstance(data, dict) else None
    try:
        vec = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        vec = np.zeros(0)
    if vec.shape != (6,) or not np.all(np.isfinite(vec)):
        raise InputError(f"{path} must hold {{\"tcp_pose\": [x, y, z, rx, ry, rz]}} (6 finite numbers, m and rad)")
    if np.linalg.norm(vec[:3]) > 5.0:
        raise InputError(f"{path}: tcp_pose position {vec[:3].tolist()} is more than 5 m from the base: not metres?")
    return pose_from_vector(vec)


def load_folder(root: str | Path) -> SampleFolder:
    """Read and check a whole sample folder (images are read later). Raises ``InputError``."""
    r = Path(root)
    if not r.is_dir():
        raise InputError(f"sample folder {r} does not exist")
    board = load_board(r / "board.yaml")
    intr = load_intrinsics(r / "camera.yaml")
    sdir = r / "samples"
    if not sdir.is_dir():
        raise InputError(f"{sdir} does not exist: a sample folder keeps its images and poses in samples/")
    images: dict[str, Path] = {}
    poses: dict[str, Path] = {}
    for p in sorted(sdir.iterdir()):
        if not _STEM.match(p.stem):
            continue
        if p.suffix.lower() in IMAGE_EXTS:
            if p.stem in images:
                raise InputError(f"{sdir} holds two images for sample {p.stem}; keep one")
            images[p.stem] = p
        elif p.suffix.lower() == ".json":
            poses[p.stem] = p
    for stem in sorted(set(images) ^ set(poses)):
        if stem in images:
            raise InputError(f"{images[stem]} has no {stem}.json with its TCP pose beside it")
        raise InputError(f"{poses[stem]} has no image ({stem}.png or {stem}.jpg) beside it")
    samples = tuple(Sample(stem, images[stem], read_tcp_pose(poses[stem])) for stem in sorted(images))
    if not samples:
        raise InputError(f"{sdir} holds no samples (NNN.png with NNN.json)")
    return SampleFolder(r, board, intr, samples)


class FolderWriter:
    """Creates a sample folder and appends samples to it (numbered after any already there)."""

    def __init__(self, root: str | Path, board: BoardSpec, intrinsics: Intrinsics) -> None:
        """Raises ``InputError`` when ``root`` holds a different board or camera already."""
        self.root = Path(root)
        self.samples = self.root / "samples"
        try:
            self.samples.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create {self.samples} ({exc.strerror})") from None
        board_path, cam_path = self.root / "board.yaml", self.root / "camera.yaml"
        if board_path.exists() and load_board(board_path) != board:
            raise InputError(f"{board_path} describes another board; capture into a new folder")
        if cam_path.exists():
            old = load_intrinsics(cam_path)
            if (old.width, old.height) != (intrinsics.width, intrinsics.height) or not np.allclose(old.K, intrinsics.K):
                raise InputError(f"{cam_path} holds other intrinsics (another camera or resolution); capture into a new folder")
        save_board(board_path, board)
        cam_path.write_text(yaml.safe_dump(intrinsics.to_dict(), sort_keys=False), encoding="utf-8")
        stems = [int(p.stem) for p in self.samples.glob("*.json") if _STEM.match(p.stem)]
        self.next_index = max(stems) + 1 if stems else 0

    def add(self, image: NDArray[np.uint8], T_base_tcp: Mat4, index: int | None = None, **extra: Any) -> str:
        """Write one sample (PNG, lossless) and return its stem. Raises ``InputError`` on a write failure."""
        i = self.next_index if index is None else index
        stem = f"{i:03d}"
        img_path = self.samples / f"{stem}.png"
        if not cv2.imwrite(str(img_path), image):
            raise InputError(f"cannot write {img_path}")
        record = {"tcp_pose": [float(v) for v in vector_from_pose(T_base_tcp)], **extra}
        (self.samples / f"{stem}.json").write_text(json.dumps(record, indent=1), encoding="utf-8")
        self.next_index = max(self.next_index, i + 1)
        logger.info("sample %s written to %s", stem, self.samples)
        return stem
