"""A tiny VQ-VAE trained for a few hundred steps on analytic shapes learns them.

Shapes: spheres, cylinders and boxes of random size and orientation at the cube's centre, on a
16^3 T-SDF over a 0.32 m cube (2 cm voxels, truncation 4 cm), 4^3 patches, codebook 32 x 16.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from perception.stereoho.geometry import grid_points
from perception.stereoho.metrics import chamfer_cm2
from perception.stereoho.model import ModelConfig, sample_tsdf
from perception.stereoho.synthetic import Part, Primitive
from perception.stereoho.vqvae import PatchVQVAE

CFG = ModelConfig(grid=16, patch=4, truncation_m=0.04, codebook_size=32, embed_dim=16, vqvae_channels=16, cube_m=0.32)
STEPS = 300
# The decoded cylinder's surface (1 cm query grid, |s| < 1 cm) against the exact one: the sum of the
# two mean squared nearest distances (cm^2). 2 cm^2 is ~1 cm RMS each way on 2 cm voxels; the exact
# T-SDF through the same extraction scores 0.7 cm^2 (the 1 cm band); 300 steps with dead-code restarts
# every 50 steps give 1.25 cm^2 here (1.4-1.7 without restarts, depending on the thread count).
CYLINDER_BOUND_CM2 = 2.0


def _shape(rng: np.random.Generator, kind: str) -> Part:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    T[:3, 3] = rng.normal(0, 0.01, 3)
    size = {"sphere": (rng.uniform(0.05, 0.1),), "cylinder": (rng.uniform(0.04, 0.08), rng.uniform(0.04, 0.09)),
            "box": tuple(rng.uniform(0.04, 0.08, 3))}[kind]
    return Part((Primitive(kind, size, T),), (0.5, 0.5, 0.5))


def _tsdf(part: Part) -> np.ndarray:
    s = part.sdf(grid_points(CFG.cube_m, CFG.grid).astype(np.float64))
    return (np.clip(s, -CFG.truncation_m, CFG.truncation_m) / CFG.truncation_m).reshape((CFG.grid,) * 3).astype(np.float32)


def _decoded_points(model: PatchVQVAE, x: torch.Tensor) -> np.ndarray:
    q = torch.from_numpy(grid_points(CFG.cube_m, 32))[None]
    with torch.no_grad():
        out = model(x[None])["recon"][:, 0] * CFG.truncation_m
        s = sample_tsdf(out, q, CFG.cube_m, CFG.truncation_m)[0]
    return q[0][s.abs() < 0.01].numpy()


def _band_points(tsdf_norm: torch.Tensor) -> np.ndarray:
    q = torch.from_numpy(grid_points(CFG.cube_m, 32))[None]
    s = sample_tsdf(tsdf_norm[None] * CFG.truncation_m, q, CFG.cube_m, CFG.truncation_m)[0]
    return q[0][s.abs() < 0.01].numpy()


def test_tiny_vqvae_lowers_its_loss_and_decodes_a_cylinder() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    kinds = ("sphere", "cylinder", "box")
    shapes = [_shape(rng, kinds[i % 3]) for i in range(48)]
    data = torch.from_numpy(np.stack([_tsdf(s) for s in shapes]))[:, None]
    cylinder = _shape(np.random.default_rng(99), "cylinder")  # held out
    x_cyl = torch.from_numpy(_tsdf(cylinder))[None]
    gt = cylinder.surface_points(2000, np.random.default_rng(1))

    model = PatchVQVAE(CFG.vqvae_spec)
    exact = chamfer_cm2(gt, _band_points(x_cyl[0]), "mean")
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    used = torch.zeros(CFG.codebook_size, dtype=torch.bool)
    for step in range(1, STEPS + 1):
        idx = torch.from_numpy(rng.integers(0, len(shapes), 8))
        out = model(data[idx])
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(float(out["loss"].detach()))
        used[out["indices"].flatten()] = True
        if step % 50 == 0 and step < STEPS - 50:  # train-vqvae --restart-dead 50
            model.quantizer.restart_dead(used, out["z_e"])
            used[:] = False
    first, last = np.mean(losses[:10]), np.mean(losses[-10:])
    assert last < 0.5 * first, (first, last)
    model.eval()
    pts = _decoded_points(model, x_cyl)
    cd = chamfer_cm2(gt, pts, "mean")
    assert pts.shape[0] > 100
    print(f"vqvae loss {first:.3f} -> {last:.3f}, cylinder chamfer {cd:.3f} cm^2 ({pts.shape[0]} points), exact T-SDF {exact:.3f}")
    assert cd < CYLINDER_BOUND_CM2, cd
    # The empty-space code is a code of the codebook, and all-empty grids decode to empty space.
    empty = model.empty_code()
    assert 0 <= empty < CFG.codebook_size
    with torch.no_grad():
        far = model.decode_indices(torch.full((1, 4, 4, 4), empty))
    assert float(far.mean()) > 0.8
