"""Shapes through the whole model, the fusion maths and the gradient paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from perception.stereoho.geometry import GEOM_CHANNELS, grid_points
from perception.stereoho.model import PARTS, StereoHO, fuse_log_probs, sample_tsdf
from perception.stereoho.resnet import ResNet18, load_imagenet_weights
from perception.stereoho.train import EMPTY_WEIGHT, OTHER_WEIGHT, code_weights, weighted_ce
from perception.stereoho.vqvae import PatchVQVAE, to_patches


def _inputs(cfg, B=2, V=3):
    N = cfg.latent**3
    R = cfg.crop_px
    torch.manual_seed(0)
    return torch.randn(B, V, 4, R, R), torch.rand(B, V, N, 2) * R, torch.randn(B, V, N, GEOM_CHANNELS)


def test_shapes_through_the_whole_model(tiny_cfg) -> None:
    model = StereoHO(tiny_cfg).eval()
    crops, uv, geom = _inputs(tiny_cfg)
    D, C, G = tiny_cfg.latent, tiny_cfg.codebook_size, tiny_cfg.grid
    with torch.no_grad():
        logits = model.view_logits(crops, uv, geom)
        for p in PARTS:
            assert logits[p].shape == (2, 3, C, D, D, D)
        out = model(crops, uv, geom)
    for p in PARTS:
        assert out[p].shape == (2, G, G, G)
        assert out[p].abs().max() <= tiny_cfg.truncation_m + 1e-6
    vq = PatchVQVAE(tiny_cfg.vqvae_spec)
    res = vq(torch.rand(2, 1, G, G, G) * 2 - 1)
    assert res["recon"].shape == (2, 1, G, G, G)
    assert res["indices"].shape == (2, D, D, D)


def test_patches_are_local_blocks() -> None:
    x = torch.arange(8**3, dtype=torch.float32).reshape(1, 1, 8, 8, 8)
    p = to_patches(x, 4)
    assert p.shape == (8, 1, 4, 4, 4)
    assert torch.equal(p[1, 0], x[0, 0, 0:4, 0:4, 4:8])  # C order over (i, j, k): k fastest
    assert torch.equal(p[4, 0], x[0, 0, 4:8, 0:4, 0:4])


def test_codebook_starts_uniform(tiny_cfg) -> None:
    w = PatchVQVAE(tiny_cfg.vqvae_spec).quantizer.embedding.weight
    C = tiny_cfg.codebook_size
    assert w.min() >= -1.0 / C and w.max() <= 1.0 / C
    assert w.std() > 0.25 / C  # spread out, not constant


def test_fusion_of_two_identical_views_is_the_normalised_square() -> None:
    logits = torch.randn(1, 1, 7, 3)
    two = torch.cat([logits, logits], dim=1)
    p = torch.softmax(logits[:, 0], dim=1)
    expected = p**2 / (p**2).sum(dim=1, keepdim=True)
    assert torch.allclose(fuse_log_probs(two).exp(), expected, atol=1e-6)


def test_a_confident_view_outweighs_a_uniform_one() -> None:
    confident = torch.full((1, 1, 5, 4), -3.0)
    confident[0, 0, 2] = 4.0
    uniform = torch.zeros(1, 1, 5, 4)
    fused = fuse_log_probs(torch.cat([confident, uniform], dim=1)).exp()
    assert torch.allclose(fused, torch.softmax(confident[:, 0], dim=1), atol=1e-6)  # uniform changes nothing
    assert torch.all(fused.argmax(dim=1) == 2)


def test_one_view_alone_and_absent_views() -> None:
    logits = torch.randn(2, 3, 6, 2, 2, 2)
    one = fuse_log_probs(logits[:, :1])
    assert torch.allclose(one, torch.log_softmax(logits[:, 0], dim=1), atol=1e-6)
    mask = torch.tensor([[True, False, False], [True, True, True]])
    fused = fuse_log_probs(logits, mask)
    assert torch.allclose(fused[0], one[0], atol=1e-6)  # the masked views of sample 0 are left out
    three = fuse_log_probs(logits)
    assert torch.allclose(fused[1], three[1], atol=1e-6)
    assert torch.allclose(three.exp().sum(dim=1), torch.ones(2, 2, 2, 2), atol=1e-5)


def test_straight_through_gradient_reaches_the_patch_encoder(tiny_cfg) -> None:
    vq = PatchVQVAE(tiny_cfg.vqvae_spec)
    G = tiny_cfg.grid
    out = vq(torch.rand(1, 1, G, G, G) * 2 - 1)
    out["l1"].backward()  # the reconstruction term alone: its only path to the encoder is straight-through
    g = vq.encoder.net[0].weight.grad
    assert g is not None and g.abs().sum() > 0
    assert vq.quantizer.embedding.weight.grad is None  # the codebook learns only from its own term
    vq.zero_grad()
    vq(torch.rand(1, 1, G, G, G) * 2 - 1)["codebook"].backward()
    assert vq.quantizer.embedding.weight.grad.abs().sum() > 0
    assert vq.encoder.net[0].weight.grad is None or vq.encoder.net[0].weight.grad.abs().sum() == 0


def test_weighted_cross_entropy_uses_the_empty_code_weight(tiny_cfg) -> None:
    C = tiny_cfg.codebook_size
    w = code_weights(C, 3, torch.device("cpu"))
    assert w[3] == EMPTY_WEIGHT and torch.all(w[torch.arange(C) != 3] == OTHER_WEIGHT)
    logits = torch.randn(2, C, 2, 2, 2, requires_grad=True)
    target = torch.randint(0, C, (2, 2, 2, 2))
    target[0, 0, 0, 0] = 3
    loss = weighted_ce(logits, target, w)
    lp = torch.log_softmax(logits, dim=1)
    manual = -(w[target] * lp.gather(1, target[:, None])[:, 0]).mean()
    assert torch.allclose(loss, manual)
    loss.backward()
    assert logits.grad.abs().sum() > 0


def test_encoder_gradient_reaches_the_backbone(tiny_cfg) -> None:
    model = StereoHO(tiny_cfg)
    crops, uv, geom = _inputs(tiny_cfg, B=1, V=2)
    uv[:] = tiny_cfg.crop_px / 2  # inside the crop
    logits = model.view_logits(crops, uv, geom)
    w = code_weights(tiny_cfg.codebook_size, 0, torch.device("cpu"))
    D = tiny_cfg.latent
    loss = sum(weighted_ce(v.flatten(0, 1), torch.zeros(2, D, D, D, dtype=torch.long), w) for v in logits.values())
    loss.backward()
    assert model.encoder.backbone.conv1.weight.grad.abs().sum() > 0


def test_tsdf_sampling_matches_the_grid(tiny_cfg) -> None:
    G = tiny_cfg.grid
    pts = torch.from_numpy(grid_points(tiny_cfg.cube_m, G))[None]
    tsdf = pts[0, :, 0].reshape(1, G, G, G) * 0.01  # a linear field in x: exact under trilinear sampling
    s = sample_tsdf(tsdf, pts, tiny_cfg.cube_m, tiny_cfg.truncation_m)
    assert torch.allclose(s[0], pts[0, :, 0] * 0.01, atol=1e-7)
    far = torch.tensor([[[tiny_cfg.cube_m, 0.0, 0.0]]])
    assert float(sample_tsdf(tsdf, far, tiny_cfg.cube_m, tiny_cfg.truncation_m)) == pytest.approx(tiny_cfg.truncation_m)


def test_imagenet_state_dict_loads_into_the_four_channel_groupnorm_net(tmp_path) -> None:
    net = ResNet18(4)
    # A torchvision-format ResNet-18 state dict: 3-channel conv1, BatchNorm statistics, fc.
    fake = {}
    for k, v in net.state_dict().items():
        fake[k] = torch.randn_like(v)
        if k.endswith("bn1.weight") or k.endswith("bn2.weight") or k.endswith("downsample.1.weight") or k == "bn1.weight":
            prefix = k[: -len("weight")]
            fake[prefix + "running_mean"] = torch.zeros_like(v)
            fake[prefix + "running_var"] = torch.ones_like(v)
            fake[prefix + "num_batches_tracked"] = torch.tensor(0)
    fake["conv1.weight"] = torch.randn(64, 3, 7, 7)
    fake["fc.weight"], fake["fc.bias"] = torch.randn(1000, 512), torch.randn(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(fake, path)
    report = load_imagenet_weights(net, path)
    assert not report["missing"]
    assert "fc.weight" in report["dropped"] and "bn1.running_mean" in report["dropped"]
    w = net.conv1.weight.detach()
    assert torch.equal(w[:, :3], fake["conv1.weight"])
    assert torch.allclose(w[:, 3], fake["conv1.weight"].mean(dim=1))
    assert torch.equal(net.layer4[1].bn2.weight.detach(), fake["layer4.1.bn2.weight"])
    net2 = ResNet18(4)
    load_imagenet_weights(net2, path, mask_channel="zeros")
    assert torch.all(net2.conv1.weight[:, 3] == 0)
    with pytest.raises(FileNotFoundError):
        load_imagenet_weights(net, tmp_path / "nope.pth")
    torch.save({"x": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="not a torchvision ResNet-18"):
        load_imagenet_weights(net, tmp_path / "bad.pth")


def test_model_parameter_count_at_the_authors_sizes() -> None:
    from perception.stereoho.model import ModelConfig

    cfg = ModelConfig()  # 128^3, 16^3 patches, 256 x 128
    model = StereoHO(cfg)
    n = sum(p.numel() for p in model.encoder.backbone.parameters())
    assert 11.0e6 < n < 11.3e6  # ResNet-18 without fc: 11.18M
    assert model.vqvae["hand"].quantizer.embedding.weight.shape == (256, 128)
    assert math.log2(cfg.patch) == 4 and cfg.latent == 8
    assert np.isfinite(n)


def test_dead_code_restart_and_surface_weight(tiny_cfg) -> None:
    vq = PatchVQVAE(tiny_cfg.vqvae_spec)
    G = tiny_cfg.grid
    x = torch.ones(1, 1, G, G, G)
    x[..., 10:20, 10:20, 10:20] = -0.5  # a block: voxels inside the band
    out = vq(x)
    used = torch.zeros(tiny_cfg.codebook_size, dtype=torch.bool)
    used[:3] = True
    before = vq.quantizer.embedding.weight.detach().clone()
    assert vq.quantizer.restart_dead(used, out["z_e"]) == tiny_cfg.codebook_size - 3
    after = vq.quantizer.embedding.weight.detach()
    assert torch.equal(after[:3], before[:3]) and not torch.allclose(after[3:], before[3:])
    pool = out["z_e"].detach().permute(0, 2, 3, 4, 1).reshape(-1, tiny_cfg.embed_dim)
    d = torch.cdist(after[3:], pool).min(dim=1).values
    assert float(d.max()) < 0.1 * float(pool.norm(dim=1).mean()) + 1e-6  # near encoder outputs
    plain, weighted = vq(x)["loss"], vq(x, surface_weight=10.0)["loss"]
    assert not torch.isclose(plain, weighted)
