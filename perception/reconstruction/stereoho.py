"""The ``stereoho`` backend of the reconstruction interface.

Loads a ``kind: model`` checkpoint (``perception.reconstruction.weights``) once, runs on
``perception.reconstruction.device`` (bf16 / fp16 autocast on CUDA per ``stereoho.dtype``) under
``torch.inference_mode``. Per frame: every view's crop around its hand-or-object masks, the latent
cells projected through the wrist pose, the views' code distributions fused, the T-SDF decoded and
thresholded on the query grid, then the shared ``postprocess.finish`` (mask outlier removal,
convex-hull IoU quality, minimum size) like every other backend.

With no ``weights`` key the shipped weights (``perception/stereoho/weights/stereoho.pt``, trained
on the MuJoCo cell, model card in that folder) are used with their own sizes
(``weights/cell.yaml``); a configured architecture key that contradicts them is an error.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import yaml

from core.types import Observation, StereoFrame
from perception.config import ReconstructionConfig, StereoHOConfig
from perception.reconstruction.base import (
    ReconstructionInputError,
    ReconstructionResult,
    Reconstructor,
    views_and_wrist,
)
from perception.reconstruction.postprocess import finish
from perception.stereoho.inference import Predictor, load_model, prepare_view
from perception.stereoho.checkpoint import CheckpointError
from perception.stereoho.model import ARCHITECTURE_KEYS, ModelConfig

logger = logging.getLogger(__name__)

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "stereoho" / "weights"  # beside the model code
SHIPPED_WEIGHTS = SHIPPED_DIR / "stereoho.pt"
SHIPPED_SIZES = SHIPPED_DIR / "cell.yaml"


def with_shipped_weights(cfg: ReconstructionConfig) -> ReconstructionConfig:
    """``cfg`` itself when it names weights; else the shipped weights with the shipped sizes (and
    inference settings), overridden by the stereoho keys the config sets explicitly. Raises
    ``CheckpointError`` when the shipped files are missing or a set architecture key contradicts them."""
    if cfg.weights:
        return cfg
    if not SHIPPED_WEIGHTS.is_file() or not SHIPPED_SIZES.is_file():
        raise CheckpointError(f"perception.reconstruction.weights is empty and the shipped weights {SHIPPED_WEIGHTS} "
                              "are missing; set perception.reconstruction.weights to a StereoHO checkpoint")
    shipped = yaml.safe_load(SHIPPED_SIZES.read_text(encoding="utf-8"))["perception"]["reconstruction"]
    sizes = dict(shipped["stereoho"])
    explicit = {k: getattr(cfg.stereoho, k) for k in cfg.stereoho.model_fields_set}
    clash = [f"{k}: {v} (shipped {sizes[k]})" for k, v in explicit.items() if k in ARCHITECTURE_KEYS and k in sizes
             and v != sizes[k]]
    if "cube_m" in cfg.model_fields_set and float(cfg.cube_m) != float(shipped["cube_m"]):
        clash.append(f"cube_m: {cfg.cube_m} (shipped {shipped['cube_m']})")
    if clash:
        raise CheckpointError("perception.reconstruction.stereoho sets an architecture the shipped weights do not have ("
                              + "; ".join(clash) + "); remove those keys or set perception.reconstruction.weights")
    sizes.update(explicit)
    return cfg.model_copy(update={"weights": str(SHIPPED_WEIGHTS), "cube_m": float(shipped["cube_m"]),
                                  "stereoho": StereoHOConfig(**sizes)})


class StereoHOReconstructor(Reconstructor):
    """StereoHO from a checkpoint. ~0.1-1 s per stereo pair on a CPU at the authors' sizes (see the benchmark)."""

    name = "stereoho"

    def __init__(self, cfg: ReconstructionConfig) -> None:
        cfg = with_shipped_weights(cfg)
        self.cfg = cfg
        expected = ModelConfig.from_section(cfg.stereoho, cfg.cube_m)
        model = load_model(cfg.weights, expected=expected)
        s = cfg.stereoho
        self.predictor = Predictor(model, device=cfg.device, dtype=s.dtype, query_grid=s.query_grid,
                                   surface_m=s.surface_m, max_points=s.max_points)
        self.model_cfg = model.cfg
        n_params = sum(p.numel() for p in model.parameters())
        logger.info("StereoHO %s: %.1fM parameters on %s (%s), %d^3 T-SDF, %d^3 latent, codebook %dx%d",
                    cfg.weights, n_params / 1e6, cfg.device, s.dtype, model.cfg.grid, model.cfg.latent,
                    model.cfg.codebook_size, model.cfg.embed_dim)

    def reconstruct(self, frame: StereoFrame, obs: Observation) -> ReconstructionResult:
        views, T_base_wrist, reason = views_and_wrist(frame, obs)
        if T_base_wrist is None:
            return ReconstructionResult.empty(reason)
        images = {f.camera: f.image for f in frame.frames}
        inputs = []
        for v in views:
            image = images.get(v.camera)
            if image is None:
                raise ReconstructionInputError(f"view {v.camera!r} has no image in the stereo frame")
            if tuple(image.shape[:2]) != (v.calib.height, v.calib.width) or image.ndim != 3:
                raise ReconstructionInputError(
                    f"camera {v.camera!r}: image has shape {tuple(image.shape)}, expected "
                    f"({v.calib.height}, {v.calib.width}, 3) (the calibration's height x width)"
                )
            t = prepare_view(self.model_cfg, np.ascontiguousarray(image, dtype=np.uint8), v.hand_mask, v.object_mask,
                             v.calib, T_base_wrist, self.predictor.cells)
            if t is None:  # gather_views guarantees masks; kept for safety
                return ReconstructionResult.empty(f"camera {v.camera!r}: no mask to crop around")
            inputs.append(t)
        points = self.predictor.predict(inputs)
        return finish(views, T_base_wrist, points["hand"], points["object"], t_s=frame.t_s, backend=self.name,
                      min_points=self.cfg.min_points)


__all__ = ["StereoHOReconstructor"]
