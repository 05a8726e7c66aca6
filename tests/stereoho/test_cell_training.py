"""A StereoHO trained for a few hundred steps on MuJoCo cell scenes beats an untrained one on the
reconstruction benchmark's object Chamfer (held-out scenes, both views, the raw decoder output).

Tiny sizes so it runs in well under a minute on a quiet CPU: 16^3 T-SDF over a 0.32 m cube (2 cm
voxels), 4^3 latent cells, codebook 16 x 8, 32 px crops. The untrained model shares the trained
VQ-VAEs (so its decoder produces shapes) but has a fresh encoder: the margin is what the encoder
learned from the images.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from perception.stereoho import train
from sim.cell_data import CellDataset
from sim.recon_eval import bench_scenes, ground_truth, raw_stereoho, score
from perception.stereoho.model import ModelConfig

CFG = ModelConfig(grid=16, patch=4, truncation_m=0.04, codebook_size=16, embed_dim=8, vqvae_channels=16,
                  backbone_width=8, crop_px=32, head_channels=16, head_blocks=1, head_attention=False, cube_m=0.32)


class _Backend:
    """What ``raw_stereoho`` needs of a StereoHO backend: the model config and a predictor."""

    def __init__(self, weights: Path) -> None:
        from perception.stereoho.inference import Predictor, load_model

        self.model_cfg = CFG
        self.predictor = Predictor(load_model(str(weights)), query_grid=32, surface_m=0.01)


def _object_cd(weights: Path, scenes, gts) -> float:
    from perception.config import GraspConfig
    from perception.grasps.antipodal import AntipodalPlanner

    run = raw_stereoho(_Backend(weights))
    planner = AntipodalPlanner(GraspConfig())
    cds = [score(run(s.frame(), s.observation()), gt, s.observation(), planner, np.random.default_rng(i))["object_cd_mean_cm2"]
           for i, (s, gt) in enumerate(zip(scenes, gts))]
    return float(np.median(cds))


def test_a_few_hundred_steps_on_cell_scenes_beat_an_untrained_model(tmp_path) -> None:
    from sim.training_scenes import CellRenderer

    torch.manual_seed(0)
    data = CellDataset(24, CFG, split="train", seed=5)  # rendered once, kept in memory (the VQ-VAEs read its T-SDFs)
    opt = dict(out=tmp_path, batch=4, lr=3e-3, log_every=50, ckpt_every=10_000, surface_weight=5.0)
    train.train_vqvae("object", data, CFG, train.TrainOptions(steps=150, restart_dead=50, **opt))
    train.train_vqvae("hand", data, CFG, train.TrainOptions(steps=100, restart_dead=50, **opt))
    paths = {"hand": tmp_path / "vqvae_hand.pt", "object": tmp_path / "vqvae_object.pt"}
    # The untrained model: the same VQ-VAEs, a fresh encoder (0 steps writes the initial weights).
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    train.train_encoder(data, CFG, train.TrainOptions(steps=0, **{**opt, "out": fresh}), vqvae_paths=paths)
    train.train_encoder(data, CFG, train.TrainOptions(steps=300, **opt), vqvae_paths=paths)
    r = CellRenderer(640, 480)
    try:
        scenes = bench_scenes(r, per_object=1, empty=0, objects=("beer_cup", "bottle", "tea_box", "small_white_cup"))
    finally:
        r.close()
    gts = [ground_truth(s, i) for i, s in enumerate(scenes)]
    trained_cd = _object_cd(tmp_path / "stereoho.pt", scenes, gts)
    untrained_cd = _object_cd(fresh / "stereoho.pt", scenes, gts)
    assert np.isfinite(trained_cd), trained_cd
    assert trained_cd < 0.5 * untrained_cd, (trained_cd, untrained_cd)
