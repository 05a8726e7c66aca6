"""The StereoHO model: image-to-shape encoder, view fusion and the two part decoders.

Per view: a ResNet-18 (GroupNorm, 4-channel crops: masked RGB + object mask) gives feature maps at
strides 4..32; each latent cell's centre (wrist frame) is projected through the wrist pose, the
intrinsics and the crop transform (``geometry.cell_geometry``) and the four maps are sampled there
(bilinear), with the cell's geometric channels appended. The resulting 4D tensor (channels x D^3)
goes through a shared 1x1x1 reduction and one 3D head per part (residual blocks, optional
self-attention over the cells) giving logits over that part's codebook.

Fusion: P proportional to the product of the views' distributions, i.e. the sum of the views'
log-softmaxes renormalised (``fuse_log_probs``); any number of views, with an optional mask for
views that are absent. The argmax code per cell is looked up in the codebook and decoded by the
part's SDF decoder.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from perception.stereoho.geometry import GEOM_CHANNELS
from perception.stereoho.resnet import ResNet18
from perception.stereoho.vqvae import PatchVQVAE, ResBlock3d, VQVAESpec

PARTS = ("hand", "object")


@dataclass(frozen=True)
class ModelConfig:
    """The architecture, stored in every checkpoint (``perception.reconstruction.stereoho`` keys)."""

    grid: int = 128
    patch: int = 16
    truncation_m: float = 0.02
    codebook_size: int = 256
    embed_dim: int = 128
    vqvae_channels: int = 64
    backbone_width: int = 64
    crop_px: int = 256
    crop_pad: float = 1.3
    head_channels: int = 128
    head_blocks: int = 2
    head_attention: bool = True
    cube_m: float = 0.52
    vq_beta: float = 1.0

    @property
    def latent(self) -> int:
        return self.grid // self.patch

    @property
    def vqvae_spec(self) -> VQVAESpec:
        return VQVAESpec(self.grid, self.patch, self.codebook_size, self.embed_dim, self.vqvae_channels, self.vq_beta)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown model config keys {sorted(unknown)}")
        return cls(**d)

    @classmethod
    def from_section(cls, section: Any, cube_m: float) -> "ModelConfig":
        """From a ``StereoHOConfig`` and ``perception.reconstruction.cube_m``."""
        names = {f.name for f in fields(cls)} - {"cube_m", "vq_beta"}
        return cls(cube_m=float(cube_m), **{n: getattr(section, n) for n in names})


# The keys that define the network (a config that differs on these cannot use a checkpoint).
ARCHITECTURE_KEYS = tuple(f.name for f in fields(ModelConfig))


def fuse_log_probs(logits: Tensor, view_mask: Tensor | None = None, dim: int = 1, class_dim: int = 2) -> Tensor:
    """log P with P proportional to prod_v softmax(logits_v): the normalised sum of log-softmaxes.

    ``logits`` (B, V, C, ...) with views on ``dim`` and codes on ``class_dim``; ``view_mask``
    (B, V) bool leaves absent views out (every sample needs at least one view). Returns
    (B, C, ...) normalised log-probabilities.
    """
    lp = F.log_softmax(logits.float(), dim=class_dim)
    if view_mask is not None:
        shape = list(view_mask.shape) + [1] * (lp.dim() - view_mask.dim())
        lp = lp * view_mask.reshape(shape).to(lp.dtype)
    s = lp.sum(dim=dim)
    c = class_dim - 1 if class_dim > dim else class_dim
    return s - torch.logsumexp(s, dim=c, keepdim=True)


class CellAttention(nn.Module):
    """Pre-norm multi-head self-attention over the D^3 cells, residual."""

    def __init__(self, c: int, heads: int = 4) -> None:
        super().__init__()
        heads = max(h for h in (8, 4, 2, 1) if c % h == 0 and h <= heads)
        self.norm = nn.LayerNorm(c)
        self.attn = nn.MultiheadAttention(c, heads, batch_first=True)

    def forward(self, x: Tensor) -> Tensor:
        B, C, D1, D2, D3 = x.shape
        t = x.flatten(2).transpose(1, 2)
        h = self.norm(t)
        t = t + self.attn(h, h, h, need_weights=False)[0]
        return t.transpose(1, 2).reshape(B, C, D1, D2, D3)


class PartHead(nn.Module):
    def __init__(self, c: int, blocks: int, attention: bool, num_codes: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [ResBlock3d(c) for _ in range(blocks)]
        if attention:
            layers.append(CellAttention(c))
        self.body = nn.Sequential(*layers)
        self.out = nn.Sequential(nn.GroupNorm(math.gcd(8, c), c), nn.SiLU(), nn.Conv3d(c, num_codes, 1))

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.body(x))


class ImageToShape(nn.Module):
    """Crops (B, 4, R, R) + cell pixels (B, N, 2) + geometry (B, N, 5) -> per-part logits (B, C, D, D, D)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = ResNet18(in_channels=4, width=cfg.backbone_width)
        c_in = sum(self.backbone.out_channels) + GEOM_CHANNELS
        c = cfg.head_channels
        self.reduce = nn.Sequential(nn.Conv3d(c_in, c, 1), nn.GroupNorm(math.gcd(8, c), c), nn.SiLU())
        self.heads = nn.ModuleDict({p: PartHead(c, cfg.head_blocks, cfg.head_attention, cfg.codebook_size) for p in PARTS})

    def sample_features(self, crops: Tensor, uv: Tensor, geom: Tensor) -> Tensor:
        """(B, 965, D, D, D): the backbone's features at the projected cells, plus the geometry."""
        B, N = uv.shape[:2]
        D = self.cfg.latent
        R = crops.shape[-1]
        grid = ((uv + 0.5) / R * 2.0 - 1.0).reshape(B, 1, N, 2).to(crops.dtype)  # align_corners=False
        feats = [F.grid_sample(f, grid.to(f.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)
                 for f in self.backbone(crops)]
        x = torch.cat([f.squeeze(2) for f in feats] + [geom.transpose(1, 2).to(feats[0].dtype)], dim=1)
        return x.reshape(B, -1, D, D, D)

    def forward(self, crops: Tensor, uv: Tensor, geom: Tensor) -> dict[str, Tensor]:
        h = self.reduce(self.sample_features(crops, uv, geom))
        return {p: head(h) for p, head in self.heads.items()}


class StereoHO(nn.Module):
    """Encoder + both VQ-VAEs (their codebooks and SDF decoders are used at inference)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = ImageToShape(cfg)
        self.vqvae = nn.ModuleDict({p: PatchVQVAE(cfg.vqvae_spec) for p in PARTS})
        # The empty-space code of each part (set from the trained VQ-VAEs; -1: unknown).
        self.register_buffer("empty_codes", torch.full((len(PARTS),), -1, dtype=torch.long))

    def view_logits(self, crops: Tensor, uv: Tensor, geom: Tensor) -> dict[str, Tensor]:
        """Per-view logits: crops (B, V, 4, R, R), uv (B, V, N, 2), geom (B, V, N, 5) -> (B, V, C, D, D, D)."""
        B, V = crops.shape[:2]
        out = self.encoder(crops.flatten(0, 1), uv.flatten(0, 1), geom.flatten(0, 1))
        return {p: v.reshape(B, V, *v.shape[1:]) for p, v in out.items()}

    def decode(self, log_probs: dict[str, Tensor]) -> dict[str, Tensor]:
        """Fused log-probabilities (B, C, D, D, D) -> T-SDF in metres (B, G, G, G) per part (argmax codes)."""
        out = {}
        for p, lp in log_probs.items():
            idx = lp.argmax(dim=1)
            out[p] = self.vqvae[p].decode_indices(idx)[:, 0].float() * self.cfg.truncation_m
        return out

    def forward(self, crops: Tensor, uv: Tensor, geom: Tensor, view_mask: Tensor | None = None) -> dict[str, Tensor]:
        """The fused prediction: T-SDF per part (B, G, G, G) in metres."""
        logits = self.view_logits(crops, uv, geom)
        return self.decode({p: fuse_log_probs(v, view_mask) for p, v in logits.items()})


def sample_tsdf(tsdf: Tensor, points: Tensor, cube_m: float, truncation_m: float) -> Tensor:
    """Trilinear T-SDF (B, G, G, G) at wrist-frame points (B, M, 3) -> (B, M); +truncation outside."""
    B, M = points.shape[:2]
    g = (points / (cube_m / 2.0)).flip(-1).reshape(B, 1, 1, M, 3).to(tsdf.dtype)  # grid_sample wants (z, y, x)
    s = F.grid_sample(tsdf[:, None], g, mode="bilinear", padding_mode="border", align_corners=False)
    s = s.reshape(B, M)
    outside = (points.abs() > cube_m / 2.0).any(-1)
    return torch.where(outside, torch.full_like(s, truncation_m), s)
