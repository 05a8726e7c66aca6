"""Datasets for training and evaluation, chosen by a SPEC string.

    sim:N          N generated scenes (``perception.stereoho.synthetic``), 2 views each
    sim:cell:N     N scenes rendered by the MuJoCo cell: ``sim.cell_data.parse_cell_spec`` (the
                   simulator is a floor above perception; ``python -m handover.stereoho`` takes both)
    obman:PATH     the ObMan layout (``perception.stereoho.datasets.ObManDataset``), 1 view each
    dexycb:PATH    the DexYCB layout (``perception.stereoho.datasets.DexYCBDataset``), 2 views each

Every dataset yields dicts of numpy arrays (one sample):

    crops (V, 4, R, R) float32    masked, ImageNet-normalised RGB + object mask
    uv (V, D^3, 2) float32        crop pixels of the latent cell centres
    geom (V, D^3, 5) float32      the cells' geometric channels (``geometry.GEOM_CHANNELS``)
    tsdf_hand, tsdf_object (G, G, G) float32   ground-truth T-SDFs (m) in the wrist frame
    points_hand, points_object (M, 3) float32  ground-truth surface points (m), wrist frame

With ``with_views=False`` only the T-SDFs and points are produced (VQ-VAE training).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from core.errors import InputError
from perception.stereoho.model import ModelConfig

logger = logging.getLogger(__name__)

SIM_SEED = 20250101


class SampleDataset(Protocol):
    views: int

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> dict[str, NDArray]: ...


class SyntheticDataset:
    """``sim:N``: scene ``i`` is generated from ``(seed, i)``; the last ``cache`` samples are kept."""

    def __init__(self, n: int, cfg: ModelConfig, *, views: int = 2, width: int = 320, height: int = 240,
                 seed: int = SIM_SEED, with_views: bool = True, points: int = 2048, cache: int = 4096) -> None:
        if n < 1:
            raise InputError(f"sim:{n}: need at least one sample")
        self.n, self.cfg, self.views = n, cfg, views
        self.width, self.height, self.seed = width, height, seed
        self.with_views, self.points = with_views, points
        self._cache: OrderedDict[int, dict[str, NDArray]] = OrderedDict()
        self._cache_size = cache

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, NDArray]:
        if not 0 <= i < self.n:
            raise IndexError(i)
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        from perception.stereoho import synthetic as syn

        rng = np.random.default_rng([self.seed, i])
        if self.with_views:
            scene = syn.make_scene(rng, views=self.views, width=self.width, height=self.height)
            sample = syn.sample_from_scene(scene, self.cfg, rng, points=self.points)
        else:
            obj = syn.object_part(rng)
            hand = syn.hand_part(rng, obj)
            sample = {"tsdf_hand": syn.tsdf_of(hand, self.cfg), "tsdf_object": syn.tsdf_of(obj, self.cfg),
                      "points_hand": hand.surface_points(self.points, rng).astype(np.float32),
                      "points_object": obj.surface_points(self.points, rng).astype(np.float32)}
        self._cache[i] = sample
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return sample


def parse_spec(spec: str, cfg: ModelConfig, *, with_views: bool = True, split: str = "train",
               image_size: tuple[int, int] = (320, 240), **kwargs: Any) -> SampleDataset:
    """The dataset a SPEC names. Raises ``InputError`` for a bad spec or an unusable path."""
    kind, sep, arg = spec.partition(":")
    if not sep or not arg:
        raise InputError(f"--data {spec!r}: expected sim:N, sim:cell:N, obman:PATH or dexycb:PATH")
    if kind == "sim" and arg.startswith("cell:"):
        # The simulator is a floor above perception: its samples come from sim.cell_data.parse_cell_spec
        # (python -m handover.stereoho reads them).
        raise InputError(f"--data {spec!r}: the MuJoCo cell's samples are made by sim.cell_data, not here")
    if kind == "sim":
        try:
            n = int(arg)
        except ValueError:
            raise InputError(f"--data {spec!r}: N must be a whole number of samples") from None
        return SyntheticDataset(n, cfg, with_views=with_views, width=image_size[0], height=image_size[1],
                                seed=SIM_SEED + (0 if split == "train" else 7919))
    if kind == "obman":
        from perception.stereoho.datasets import ObManDataset

        return ObManDataset(arg, cfg, split=split, with_views=with_views, **kwargs)
    if kind == "dexycb":
        from perception.stereoho.datasets import DexYCBDataset

        return DexYCBDataset(arg, cfg, with_views=with_views, **kwargs)
    raise InputError(f"--data {spec!r}: unknown dataset kind {kind!r} (allowed: sim, obman, dexycb)")


def collate(samples: Sequence[dict[str, NDArray]], keys: Sequence[str]) -> dict[str, torch.Tensor]:
    """Stack the named arrays of several samples into tensors (batch first)."""
    return {k: torch.from_numpy(np.stack([s[k] for s in samples])) for k in keys}
