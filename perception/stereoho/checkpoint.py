"""The versioned StereoHO checkpoint format: weights with their own model config, loaded safely.

A checkpoint is a ``torch.save``d dict of plain types and tensors (so ``torch.load(weights_only=True)``
reads it; no pickled code):

    format: "stereoho"          version: FORMAT_VERSION
    kind:   "model"   (the full model the backend runs: encoder + both VQ-VAEs + empty codes)
            "vqvae"   (one part's VQ-VAE, from train-vqvae; ``part`` says which)
            "train"   (a training run's resumable state: model, optimiser, step, RNG)
    model_config: ModelConfig.to_dict()     state_dict: {name: tensor}     meta: {...}
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from core.errors import InputError, missing_file_reason
from perception.stereoho.model import ARCHITECTURE_KEYS, ModelConfig

logger = logging.getLogger(__name__)

FORMAT = "stereoho"
FORMAT_VERSION = 1
WEIGHTS_KEY = "perception.reconstruction.weights"
KINDS = ("model", "vqvae", "train")


class CheckpointError(InputError):
    """A checkpoint is missing, unreadable, of another format, version or kind, or does not fit."""


def save_checkpoint(path: str | Path, *, kind: str, model_config: ModelConfig, state_dict: Mapping[str, torch.Tensor],
                    **extra: Any) -> Path:
    """Write atomically (temp file + rename), so a crash never leaves a half checkpoint."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind must be one of {KINDS}, got {kind!r}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "kind": kind,
        "model_config": model_config.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()},
        **extra,
    }
    tmp = p.with_name(p.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, p)
    return p


def read_checkpoint(path: str | Path, *, kind: str | tuple[str, ...], key: str = WEIGHTS_KEY) -> dict[str, Any]:
    """Load and check a checkpoint's envelope. ``key`` names the setting the path came from."""
    kinds = (kind,) if isinstance(kind, str) else kind
    if not str(path):
        raise CheckpointError(
            f"{key} is empty: the stereoho backend needs a checkpoint "
            "(train one with `python -m handover.stereoho train-encoder`)"
        )
    p = Path(path)
    why = missing_file_reason(p)
    if why is not None:
        raise CheckpointError(f"{key}: StereoHO checkpoint {str(p)!r} {why}")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same operator error
        # Our words, not torch's: its message advises weights_only=False, which would run whatever
        # code the file names.
        raise CheckpointError(f"{key}: {str(p)!r} is not a StereoHO checkpoint: it cannot be read as one "
                              f"({exc.__class__.__name__}); point {key} at a file written by "
                              "`python -m handover.stereoho train-encoder`") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{key}: {str(p)!r} is not a StereoHO checkpoint (no format: {FORMAT!r} entry)")
    version = ckpt.get("version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{key}: {str(p)!r} has checkpoint format version {version!r}; this build reads version {FORMAT_VERSION}"
        )
    if ckpt.get("kind") not in kinds:
        raise CheckpointError(f"{key}: {str(p)!r} is a {ckpt.get('kind')!r} checkpoint, expected {' or '.join(kinds)}")
    try:
        ckpt["model_config"] = ModelConfig.from_dict(dict(ckpt["model_config"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{key}: {str(p)!r} has an invalid model_config ({exc})") from None
    ckpt["path"] = str(p)
    return ckpt


def config_mismatch(expected: ModelConfig, found: ModelConfig) -> list[str]:
    """``"key: configured X, checkpoint Y"`` for every architecture key that differs."""
    out = []
    for k in ARCHITECTURE_KEYS:
        a, b = getattr(expected, k), getattr(found, k)
        if (isinstance(a, float) and abs(a - b) > 1e-9 * max(1.0, abs(a))) or (not isinstance(a, float) and a != b):
            out.append(f"{k}: configured {a!r}, checkpoint {b!r}")
    return out


def load_state(module: nn.Module, state: Mapping[str, torch.Tensor], *, what: str, path: str) -> None:
    """``load_state_dict`` with an error that lists missing, unexpected and mis-shaped tensors."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [f"{k} {tuple(state[k].shape)} != {tuple(own[k].shape)}" for k in own if k in state and state[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        parts = []
        if shapes:
            parts.append(f"{len(shapes)} tensors of another shape (e.g. {'; '.join(shapes[:3])})")
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {', '.join(missing[:3])})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {', '.join(unexpected[:3])})")
        raise CheckpointError(f"{path}: the {what} weights do not fit the model: " + "; ".join(parts))
    module.load_state_dict(state, strict=True)
