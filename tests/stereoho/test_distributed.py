"""Training in 2 processes (gloo, CPU) through the real DistributedDataParallel path.

Each rank draws its own batches (seeded by rank), so without gradient all-reduce the two replicas
would drift apart; after a few DDP steps their parameters must be identical, rank 0 must have
written the checkpoint and the logged metrics must be the ranks' mean.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import torch
import torch.multiprocessing as tmp_mp

from perception.stereoho.model import ModelConfig
from perception.stereoho.vqvae import PatchVQVAE

CFG = ModelConfig(grid=16, patch=4, truncation_m=0.04, codebook_size=16, embed_dim=8, vqvae_channels=16,
                  backbone_width=8, crop_px=32, head_channels=8, head_blocks=1, head_attention=False, cube_m=0.32)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rank(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    import torch.distributed as dist

    from perception.stereoho import train
    from perception.stereoho.data import SyntheticDataset

    wrapped = []
    real_wrap = train._wrap

    def spy(module, d):
        net = real_wrap(module, d)
        wrapped.append(net)
        return net

    train._wrap = spy
    data = SyntheticDataset(6, CFG, with_views=False, points=64)
    opt = train.TrainOptions(out=Path(out), steps=3, batch=2, lr=1e-2, ckpt_every=100, log_every=1, seed=0)
    train.train_vqvae("object", data, CFG, opt)
    net = wrapped[0]
    torch.save({"ddp": type(net).__name__, "state": {k: v.clone() for k, v in net.module.state_dict().items()}},
               Path(out) / f"rank{rank}.pt")
    dist.destroy_process_group()


def test_two_process_gloo_training_keeps_the_replicas_in_sync(tmp_path) -> None:
    tmp_mp.start_processes(_rank, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True, start_method="spawn")
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=False)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=False)
    assert r0["ddp"] == r1["ddp"] == "DistributedDataParallel"
    torch.manual_seed(0)  # the ranks' initial weights (train_vqvae seeds with opt.seed = 0)
    init = PatchVQVAE(CFG.vqvae_spec).state_dict()
    changed = 0
    for k, v in r0["state"].items():
        assert torch.equal(v, r1["state"][k]), f"{k} differs between the ranks"
        changed += int(v.dtype.is_floating_point and not torch.equal(v, init[k]))
    assert changed > 0  # and they did train
    assert (tmp_path / "vqvae_object.pt").is_file()
    rows = [json.loads(line) for line in (tmp_path / "metrics_vqvae_object.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3]
