"""``sim:cell:N``: training / evaluation samples rendered by the MuJoCo cell (``sim.training_scenes``).

Sample ``i`` of a split is a pure function of ``(seed, split, i)``. Rendering and the exact T-SDFs
take ~0.3 s per sample on one core, so a run names a cache folder (``--cache``): the whole split
is generated once (in ``workers`` processes) into one ``.npy`` file per field, then memory-mapped
(shared by the processes of a distributed run). T-SDFs are stored as int8 (1/127 of the
truncation, 0.16 mm at 2 cm), crops as float16. Without a cache, samples are made on demand and
the last ``cache`` of them kept in memory.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing as mp
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.errors import InputError
from perception.stereoho.model import ModelConfig

logger = logging.getLogger(__name__)

CELL_SEED = 20260101
SPLIT_CODES = {"train": 0, "val": 1, "test": 2}
FORMAT_VERSION = 1
POINTS = 1024  # ground-truth surface points per part
VIEW_KEYS = ("crops", "uv", "geom")
SHAPE_KEYS = ("tsdf_hand", "tsdf_object", "points_hand", "points_object", "has_object")

_worker_state: dict[str, Any] = {}


def make_sample(renderer: Any, cfg: ModelConfig, seed: int, split: str, i: int, *, points: int | None = None
                ) -> dict[str, NDArray]:
    """Render scene ``i`` of ``split`` and turn it into a sample (``perception.stereoho.data`` keys).

    An empty hand has an all-free object T-SDF, ``has_object`` 0 and its object points at NaN.
    ``points`` surface points per part (default: none for the training split, which never uses
    them and where they would cost a third of the time, else ``POINTS``).
    """
    if points is None:
        points = 0 if split == "train" else POINTS
    from perception.stereoho.geometry import grid_points
    from perception.stereoho.inference import prepare_view
    from perception.stereoho.synthetic import tsdf_of
    from sim.training_scenes import make_scene

    rng = np.random.default_rng([seed, SPLIT_CODES.get(split, 3), i])
    scene = make_scene(renderer, rng, train=split == "train", depth=False)
    cells = grid_points(cfg.cube_m, cfg.latent)
    vt = [prepare_view(cfg, im, hm, om, c, scene.T_base_wrist, cells)
          for c, im, hm, om in zip(scene.calibs, scene.images, scene.hand_masks, scene.object_masks)]
    if any(v is None for v in vt):
        raise RuntimeError(f"cell scene {i}: a view without masks")
    has_obj = scene.object is not None
    empty = np.full((cfg.grid,) * 3, cfg.truncation_m, np.float32)
    out = {
        "crops": np.stack([v.crop for v in vt]),  # type: ignore[union-attr]
        "uv": np.stack([v.uv for v in vt]),  # type: ignore[union-attr]
        "geom": np.stack([v.geom for v in vt]),  # type: ignore[union-attr]
        "tsdf_hand": tsdf_of(scene.hand, cfg),
        "tsdf_object": tsdf_of(scene.object, cfg) if has_obj else empty,
        "points_hand": scene.hand.surface_points(points, rng).astype(np.float32),
        "points_object": (scene.object.surface_points(points, rng).astype(np.float32) if has_obj  # type: ignore[union-attr]
                          else np.full((points, 3), np.nan, np.float32)),
        "has_object": np.array(has_obj),
    }
    if not points:
        del out["points_hand"], out["points_object"]
    return out


def _encode(sample: dict[str, NDArray], cfg: ModelConfig) -> dict[str, NDArray]:
    out = dict(sample)
    out["crops"] = sample["crops"].astype(np.float16)
    for k in ("tsdf_hand", "tsdf_object"):
        out[k] = np.round(np.clip(sample[k] / cfg.truncation_m, -1, 1) * 127).astype(np.int8)
    return out


def _decode(row: dict[str, NDArray], cfg: ModelConfig) -> dict[str, NDArray]:
    out = {k: np.asarray(v) for k, v in row.items()}
    if "crops" in out:
        out["crops"] = out["crops"].astype(np.float32)
    for k in ("tsdf_hand", "tsdf_object"):
        if k in out:
            out[k] = out[k].astype(np.float32) * (cfg.truncation_m / 127.0)
    return out


def _init_worker(width: int, height: int) -> None:
    from sim.training_scenes import CellRenderer

    _worker_state["renderer"] = CellRenderer(width, height)


def _work(job: tuple[ModelConfig, int, str, int]) -> tuple[int, dict[str, NDArray]]:
    cfg, seed, split, i = job
    return i, _encode(make_sample(_worker_state["renderer"], cfg, seed, split, i), cfg)


class CellDataset:
    """``sim:cell:N`` (2 views per sample: the cell's left and right cameras)."""

    def __init__(self, n: int, cfg: ModelConfig, *, split: str = "train", seed: int = CELL_SEED, width: int = 640,
                 height: int = 480, with_views: bool = True, cache_dir: str | Path | None = None, workers: int = 1,
                 cache: int = 1024) -> None:
        if n < 1:
            raise InputError(f"sim:cell:{n}: need at least one sample")
        self.n, self.cfg, self.split, self.seed = n, cfg, split, seed
        self.width, self.height, self.with_views = width, height, with_views
        self.views = 2
        self._arrays: dict[str, NDArray] | None = None
        self._lru: OrderedDict[int, dict[str, NDArray]] = OrderedDict()
        self._lru_size = cache
        self._renderer: Any = None
        if cache_dir:
            self._arrays = self._load_or_build(Path(cache_dir), max(1, workers))

    def __len__(self) -> int:
        return self.n

    def _key(self) -> str:
        c = self.cfg
        text = json.dumps([FORMAT_VERSION, self.n, self.split, self.seed, self.width, self.height, c.grid, c.patch,
                           c.truncation_m, c.cube_m, c.crop_px, c.crop_pad, POINTS], sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:10]

    def _load_or_build(self, root: Path, workers: int) -> dict[str, NDArray]:
        folder = root / f"cell_{self.split}_{self.n}_{self._key()}"
        meta = folder / "meta.json"
        if not meta.is_file():
            self._build(folder, workers)
        try:
            fields = json.loads(meta.read_text())["fields"]
            return {k: np.load(folder / f"{k}.npy", mmap_mode="r") for k in fields}
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"--cache: {folder} is unreadable ({exc}); delete it to rebuild") from None

    def _build(self, folder: Path, workers: int) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        jobs = [(self.cfg, self.seed, self.split, i) for i in range(self.n)]
        files: dict[str, NDArray] = {}
        ctx = mp.get_context("spawn")  # a fresh GL context per worker (fork would share the parent's)
        with ctx.Pool(workers, initializer=_init_worker, initargs=(self.width, self.height)) as pool:
            for done, (i, s) in enumerate(pool.imap_unordered(_work, jobs, chunksize=4), 1):
                if not files:
                    files = {k: np.lib.format.open_memmap(folder / f"{k}.npy", mode="w+", dtype=v.dtype,
                                                          shape=(self.n, *v.shape)) for k, v in s.items()}
                for k, v in s.items():
                    files[k][i] = v
                if done % 100 == 0 or done == self.n:
                    el = time.monotonic() - t0
                    logger.info("sim:cell %s: %d/%d samples rendered, %.0f s, eta %.0f s", self.split, done, self.n, el,
                                el / done * (self.n - done))
        for f in files.values():
            f.flush()
        (folder / "meta.json").write_text(json.dumps({"fields": sorted(files), "n": self.n, "split": self.split,
                                                      "seed": self.seed, "seconds": time.monotonic() - t0}))

    def __getitem__(self, i: int) -> dict[str, NDArray]:
        if not 0 <= i < self.n:
            raise IndexError(i)
        keys = (VIEW_KEYS + SHAPE_KEYS) if self.with_views else SHAPE_KEYS
        if self._arrays is not None:
            return _decode({k: self._arrays[k][i] for k in keys if k in self._arrays}, self.cfg)
        if i in self._lru:
            self._lru.move_to_end(i)
            return self._lru[i]
        if self._renderer is None:
            from sim.training_scenes import CellRenderer

            self._renderer = CellRenderer(self.width, self.height)
        s = make_sample(self._renderer, self.cfg, self.seed, self.split, i)
        s = {k: v for k, v in s.items() if k in keys}
        self._lru[i] = s
        if len(self._lru) > self._lru_size:
            self._lru.popitem(last=False)
        return s


def parse_cell_spec(spec: str, cfg: ModelConfig, *, with_views: bool = True, split: str = "train",
                    cache_dir: str | None = None, workers: int = 1) -> CellDataset:
    """The ``sim:cell:N`` dataset of ``spec``. Raises ``InputError`` for a bad N."""
    try:
        n = int(spec.removeprefix("sim:cell:"))
    except ValueError:
        raise InputError(f"--data {spec!r}: expected sim:cell:N with N a whole number of samples") from None
    return CellDataset(n, cfg, split=split, with_views=with_views, cache_dir=cache_dir, workers=int(workers))
