"""Inference: views to model inputs, the fused prediction and the surface points.

``Predictor`` holds a loaded ``StereoHO`` on its device; ``prepare_view`` turns one calibrated view
(image, masks, wrist pose) into the crop, the cells' crop pixels and their geometry. Used by the
``stereoho`` reconstruction backend, ``eval`` and the benchmark.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from core.errors import InputError
from core.types import CameraCalibration, Mat4
from perception.stereoho.checkpoint import CheckpointError, config_mismatch, load_state, read_checkpoint
from perception.stereoho.geometry import Crop, cell_geometry, crop_box, grid_points, make_crop
from perception.stereoho.model import PARTS, ModelConfig, StereoHO, sample_tsdf

logger = logging.getLogger(__name__)

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


@dataclass(frozen=True)
class ViewTensors:
    """One view as the model takes it (numpy; batched by the caller)."""

    crop: NDArray[np.float32]  # (4, R, R)
    uv: NDArray[np.float32]  # (D^3, 2) crop pixels of the latent cell centres
    geom: NDArray[np.float32]  # (D^3, 5)
    box: Crop


def prepare_view(cfg: ModelConfig, image_rgb: NDArray[np.uint8], hand_mask: NDArray[np.bool_],
                 object_mask: NDArray[np.bool_], calib: CameraCalibration, T_base_wrist: Mat4,
                 cells_wrist: NDArray[np.float32] | None = None) -> ViewTensors | None:
    """The crop around the hand-or-object masks (square, padded) and the projected cells; None if no mask."""
    box = crop_box(hand_mask, object_mask, pad=cfg.crop_pad, out_px=cfg.crop_px)
    if box is None:
        return None
    cells = grid_points(cfg.cube_m, cfg.latent) if cells_wrist is None else cells_wrist
    crop = make_crop(image_rgb, hand_mask, object_mask, box)
    uv, geom = cell_geometry(calib, T_base_wrist, box, cells, cfg.cube_m)
    return ViewTensors(crop=crop, uv=uv, geom=geom, box=box)


def resolve_device(name: str, key: str = "perception.reconstruction.device") -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError(f"{key} is 'cuda' but this torch build sees no CUDA device (torch {torch.__version__})")
    return torch.device(name)


def autocast_context(device: torch.device, dtype_name: str) -> contextlib.AbstractContextManager:
    """bf16 / fp16 autocast on CUDA; CPU always computes in float32."""
    if device.type != "cuda" or dtype_name == "float32":
        return contextlib.nullcontext()
    dtype = DTYPES[dtype_name]
    if dtype is torch.bfloat16 and not torch.cuda.is_bf16_supported():
        raise InputError("perception.reconstruction.stereoho.dtype is 'bfloat16' but this GPU does not support it; use float16")
    return torch.autocast("cuda", dtype=dtype)


def load_model(path: str, *, expected: ModelConfig | None = None, key: str = "perception.reconstruction.weights") -> StereoHO:
    """A full StereoHO model from a ``kind: model`` checkpoint (CPU, eval mode).

    With ``expected`` (the configured architecture), any differing architecture key is an error
    that names the keys and both values.
    """
    ckpt = read_checkpoint(path, kind="model", key=key)
    found: ModelConfig = ckpt["model_config"]
    if expected is not None:
        diff = config_mismatch(expected, found)
        if diff:
            raise CheckpointError(
                f"{key}: {ckpt['path']!r} was trained with another architecture than perception.reconstruction"
                f".stereoho configures ({'; '.join(diff)}); set those keys to the checkpoint's values or use a matching checkpoint"
            )
    model = StereoHO(found)
    load_state(model, ckpt["state_dict"], what="StereoHO", path=ckpt["path"])
    if int(model.empty_codes.min()) < 0:
        logger.warning("%s: the empty-space codes are unknown", ckpt["path"])
    return model.eval()


class Predictor:
    """A loaded model on its device: views in, per-part T-SDF and surface points (wrist frame) out."""

    def __init__(self, model: StereoHO, *, device: str = "cpu", dtype: str = "float32", query_grid: int = 40,
                 surface_m: float = 0.01, max_points: int = 0) -> None:
        self.cfg = model.cfg
        self.device = resolve_device(device)
        self.dtype = dtype
        self.model = model.to(self.device).eval()
        self.surface_m = float(surface_m)
        self.max_points = int(max_points)
        self.cells = grid_points(self.cfg.cube_m, self.cfg.latent)
        self.query_points = grid_points(self.cfg.cube_m, query_grid)
        self._query_t = torch.from_numpy(self.query_points).to(self.device)[None]

    def tsdf(self, views: Sequence[ViewTensors]) -> dict[str, torch.Tensor]:
        """Fused T-SDF per part, (G, G, G) float32 metres on the device."""
        crops = torch.from_numpy(np.stack([v.crop for v in views]))[None].to(self.device)
        uv = torch.from_numpy(np.stack([v.uv for v in views]))[None].to(self.device)
        geom = torch.from_numpy(np.stack([v.geom for v in views]))[None].to(self.device)
        with torch.inference_mode(), autocast_context(self.device, self.dtype):
            out = self.model(crops, uv, geom)
        return {p: t[0].float() for p, t in out.items()}

    def surface_points(self, tsdf: torch.Tensor) -> NDArray[np.float64]:
        """Query-grid points (wrist frame) where |s| < surface_m."""
        with torch.inference_mode():
            s = sample_tsdf(tsdf[None], self._query_t, self.cfg.cube_m, self.cfg.truncation_m)[0]
            keep = (s.abs() < self.surface_m).cpu().numpy()
        pts = self.query_points[keep].astype(np.float64)
        if self.max_points and pts.shape[0] > self.max_points:
            idx = np.linspace(0, pts.shape[0] - 1, self.max_points).astype(np.intp)
            pts = pts[idx]
        return pts

    def predict(self, views: Sequence[ViewTensors]) -> dict[str, NDArray[np.float64]]:
        """Surface points per part (``"hand"``, ``"object"``), (N, 3) wrist frame."""
        grids = self.tsdf(views)
        return {p: self.surface_points(grids[p]) for p in PARTS}
