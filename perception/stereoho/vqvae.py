"""Patch-wise VQ-VAE on T-SDF grids (AutoSDF-style), one per part (hand, object).

The T-SDF (metres, truncated to +-truncation_m) is normalised to [-1, 1] by the truncation. The
grid is cut into non-overlapping ``patch^3`` patches; each patch is encoded *independently* by 3D
convolutions into one code z_e of size S, quantised to its nearest codebook entry e (straight-
through gradient), and the grid of codes (D^3, D = grid / patch) is decoded by 3D up-convolutions
back to the full T-SDF. Loss: L1(s, s_hat) + ||sg[z_e] - e||^2 + beta ||z_e - sg[e]||^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(8, c), c)


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that pads explicitly (``F.pad``) and convolves unpadded.

    Same parameters and results as the built-in padding; on CPU the weight gradient of a padded
    3D convolution takes a slow path (~20x slower at 32^3), the unpadded one does not.
    """

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1, padding: int = 0,
                 padding_mode: str = "zeros") -> None:
        super().__init__(c_in, c_out, kernel, stride, 0)
        self.pad = int(padding)
        self.pad_mode = "constant" if padding_mode == "zeros" else padding_mode

    def forward(self, x: Tensor) -> Tensor:
        if self.pad:
            x = F.pad(x, (self.pad,) * 6, mode=self.pad_mode)
        return super().forward(x)


class ResBlock3d(nn.Module):
    def __init__(self, c: int, padding_mode: str = "zeros") -> None:
        super().__init__()
        self.n1, self.c1 = _gn(c), Conv3d(c, c, 3, 1, 1, padding_mode=padding_mode)
        self.n2, self.c2 = _gn(c), Conv3d(c, c, 3, 1, 1, padding_mode=padding_mode)

    def forward(self, x: Tensor) -> Tensor:
        h = self.c1(F.silu(self.n1(x)))
        return x + self.c2(F.silu(self.n2(h)))


class VectorQuantizer(nn.Module):
    """Codebook of C entries of size S, initialised uniformly in [-1/C, 1/C] (as in VQ-VAE)."""

    def __init__(self, num_codes: int, dim: int, beta: float = 1.0) -> None:
        super().__init__()
        self.num_codes, self.dim, self.beta = num_codes, dim, beta
        self.embedding = nn.Embedding(num_codes, dim)
        nn.init.uniform_(self.embedding.weight, -1.0 / num_codes, 1.0 / num_codes)

    def nearest(self, z: Tensor) -> Tensor:
        """Indices of the nearest codes of z (..., S) -> (...)."""
        flat = z.reshape(-1, self.dim).float()
        w = self.embedding.weight.float()
        d = flat.pow(2).sum(1, keepdim=True) - 2 * flat @ w.t() + w.pow(2).sum(1)[None]
        return d.argmin(1).reshape(z.shape[:-1])

    def forward(self, z_e: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """z_e (B, S, D, D, D) -> (z_q straight-through, indices (B, D, D, D), codebook loss, commitment)."""
        z = z_e.permute(0, 2, 3, 4, 1)
        idx = self.nearest(z)
        e = self.embedding(idx)
        codebook = F.mse_loss(e, z.detach())
        commit = F.mse_loss(z, e.detach())
        z_q = z + (e - z).detach()
        return z_q.permute(0, 4, 1, 2, 3).contiguous(), idx, codebook, commit

    @torch.no_grad()
    def restart_dead(self, used: Tensor, z_e: Tensor) -> int:
        """Re-initialise the codes not in ``used`` (bool (C,)) to random encoder outputs z_e (B, S, ...).

        Not part of the paper's recipe (an option of train-vqvae, ``--restart-dead``): a codebook
        initialised in [-1/C, 1/C] often collapses to a few codes; restarting dead codes on data
        keeps the whole codebook in use. Returns how many codes were restarted.
        """
        dead = torch.nonzero(~used).flatten()
        if dead.numel() == 0:
            return 0
        pool = z_e.detach().permute(0, 2, 3, 4, 1).reshape(-1, self.dim)
        pick = torch.randint(0, pool.shape[0], (dead.numel(),), device=pool.device)
        noise = 0.01 * pool.std() * torch.randn(dead.numel(), self.dim, device=pool.device)
        self.embedding.weight[dead] = (pool[pick] + noise).to(self.embedding.weight.dtype)
        return int(dead.numel())

    def lookup(self, idx: Tensor) -> Tensor:
        """Indices (B, D, D, D) -> embeddings (B, S, D, D, D)."""
        return self.embedding(idx).permute(0, 4, 1, 2, 3).contiguous()


@dataclass(frozen=True)
class VQVAESpec:
    grid: int
    patch: int
    codebook_size: int
    embed_dim: int
    channels: int
    beta: float = 1.0

    @property
    def latent(self) -> int:
        return self.grid // self.patch

    @property
    def levels(self) -> int:
        return int(round(math.log2(self.patch)))


def _level_channels(spec: VQVAESpec) -> list[int]:
    """Channels after each of the log2(patch) stride-2 levels, widest (``channels``) at the coarsest."""
    return [max(8, spec.channels >> (spec.levels - 1 - i)) for i in range(spec.levels)]


class PatchEncoder(nn.Module):
    """One patch (N, 1, p, p, p) -> one code (N, S). Replicate padding: a patch sees only itself."""

    def __init__(self, spec: VQVAESpec) -> None:
        super().__init__()
        chans = _level_channels(spec)
        layers: list[nn.Module] = [Conv3d(1, chans[0], 3, 1, 1, padding_mode="replicate")]
        c = chans[0]
        for c_out in chans:
            layers += [_gn(c), nn.SiLU(), Conv3d(c, c_out, 4, 2, 1, padding_mode="replicate")]
            c = c_out
        layers += [_gn(c), nn.SiLU(), nn.Conv3d(c, spec.embed_dim, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, patches: Tensor) -> Tensor:
        return self.net(patches).flatten(1)


class SDFDecoder(nn.Module):
    """Codes (B, S, D, D, D) -> normalised T-SDF (B, 1, G, G, G) in [-1, 1] by 3D up-convolutions."""

    def __init__(self, spec: VQVAESpec) -> None:
        super().__init__()
        chans = list(reversed(_level_channels(spec)))
        c = chans[0]
        layers: list[nn.Module] = [Conv3d(spec.embed_dim, c, 3, 1, 1), ResBlock3d(c)]
        for c_out in chans[1:] + [chans[-1]]:
            layers += [_gn(c), nn.SiLU(), nn.ConvTranspose3d(c, c_out, 4, 2, 1)]
            c = c_out
        layers += [_gn(c), nn.SiLU(), Conv3d(c, 1, 3, 1, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, codes: Tensor) -> Tensor:
        return torch.tanh(self.net(codes))


def to_patches(x: Tensor, patch: int) -> Tensor:
    """(B, 1, G, G, G) -> (B * D^3, 1, p, p, p), patches in C order over (i, j, k)."""
    B, _, G, _, _ = x.shape
    D = G // patch
    x = x.reshape(B, D, patch, D, patch, D, patch).permute(0, 1, 3, 5, 2, 4, 6)
    return x.reshape(B * D**3, 1, patch, patch, patch)


class PatchVQVAE(nn.Module):
    """The VQ-VAE of one part. ``forward`` takes a normalised T-SDF (B, 1, G, G, G) in [-1, 1]."""

    def __init__(self, spec: VQVAESpec) -> None:
        super().__init__()
        if spec.grid % spec.patch or (1 << spec.levels) != spec.patch:
            raise ValueError(f"grid {spec.grid} must be a multiple of patch {spec.patch}, a power of two")
        self.spec = spec
        self.encoder = PatchEncoder(spec)
        self.quantizer = VectorQuantizer(spec.codebook_size, spec.embed_dim, spec.beta)
        self.decoder = SDFDecoder(spec)

    def encode(self, x: Tensor) -> Tensor:
        """Normalised T-SDF (B, 1, G, G, G) -> continuous codes z_e (B, S, D, D, D)."""
        B = x.shape[0]
        D = self.spec.latent
        z = self.encoder(to_patches(x, self.spec.patch))
        return z.reshape(B, D, D, D, -1).permute(0, 4, 1, 2, 3).contiguous()

    def decode(self, z_q: Tensor) -> Tensor:
        return self.decoder(z_q)

    def decode_indices(self, idx: Tensor) -> Tensor:
        """Code indices (B, D, D, D) -> normalised T-SDF (B, 1, G, G, G)."""
        return self.decoder(self.quantizer.lookup(idx))

    @torch.no_grad()
    def code_indices(self, x: Tensor) -> Tensor:
        """The code of every patch of a normalised T-SDF: (B, 1, G, G, G) -> (B, D, D, D)."""
        return self.quantizer.nearest(self.encode(x).permute(0, 2, 3, 4, 1))

    @torch.no_grad()
    def empty_code(self) -> int:
        """The code this VQ-VAE gives an all-empty patch (T-SDF +truncation everywhere)."""
        p = self.spec.patch
        ones = torch.ones(1, 1, p, p, p, device=self.quantizer.embedding.weight.device)
        z = self.encoder(ones)
        return int(self.quantizer.nearest(z)[0])

    def forward(self, x: Tensor, surface_weight: float = 1.0) -> dict[str, Tensor]:
        """Loss terms and the reconstruction. ``surface_weight`` > 1 weights the voxels inside the
        truncation band (|s| < 1) that much more in the L1 term (1: the paper's plain mean L1)."""
        z_e = self.encode(x)
        z_q, idx, codebook, commit = self.quantizer(z_e)
        recon = self.decode(z_q)
        err = (recon - x).abs()
        l1 = err.mean()
        if surface_weight != 1.0:
            w = torch.where(x.abs() < 1.0, surface_weight, 1.0).to(err.dtype)
            rec_term = (w * err).sum() / w.sum()
        else:
            rec_term = l1
        loss = rec_term + codebook + self.spec.beta * commit
        return {"loss": loss, "l1": l1, "codebook": codebook, "commit": commit, "recon": recon, "indices": idx, "z_e": z_e}
