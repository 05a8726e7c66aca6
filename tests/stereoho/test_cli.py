"""The CLI on tiny sim:N runs: train-vqvae (both parts), train-encoder, eval, --resume, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from handover.stereoho import main
from perception.stereoho.checkpoint import read_checkpoint

from tests.stereoho.conftest import TINY_YAML

COMMON = ["--config", str(TINY_YAML), "--image-size", "160x120", "--lr", "2e-3", "--batch", "2", "--log-every", "5"]


def _steps(path: Path) -> list[int]:
    return [json.loads(line)["step"] for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sho")
    for part in ("object", "hand"):
        assert main(["train-vqvae", "--part", part, "--data", "sim:12", "--steps", "10", "--out", str(out),
                     "--ckpt-every", "5", *COMMON]) == 0
    assert main(["train-encoder", "--data", "sim:6", "--steps", "10", "--out", str(out), "--ckpt-every", "5", *COMMON]) == 0
    # The empty-space codes the encoder was trained with (a later test resumes a VQ-VAE and rewrites it).
    empties = [read_checkpoint(out / f"vqvae_{p}.pt", kind="vqvae")["empty_code"] for p in ("hand", "object")]
    (out / "empties.json").write_text(json.dumps(empties))
    return out


def test_train_vqvae_writes_checkpoints_metrics_and_resumes(run_dir: Path, capsys) -> None:
    assert _steps(run_dir / "metrics_vqvae_object.jsonl") == [5, 10]
    rows = [json.loads(x) for x in (run_dir / "metrics_vqvae_object.jsonl").read_text().splitlines()]
    assert rows[-1]["loss"] < rows[0]["loss"]
    vq = read_checkpoint(run_dir / "vqvae_object.pt", kind="vqvae")
    assert vq["part"] == "object" and 0 <= vq["empty_code"] < 16
    assert main(["train-vqvae", "--part", "object", "--data", "sim:12", "--steps", "15", "--out", str(run_dir),
                 "--resume", *COMMON]) == 0
    assert _steps(run_dir / "metrics_vqvae_object.jsonl") == [5, 10, 15]
    assert read_checkpoint(run_dir / "train_vqvae_object.pt", kind="train")["step"] == 15


def test_train_encoder_resumes_and_eval_reports_chamfer(run_dir: Path, capsys) -> None:
    model = read_checkpoint(run_dir / "stereoho.pt", kind="model")
    assert model["meta"]["step"] == 10
    empties = model["state_dict"]["empty_codes"].tolist()
    assert empties == json.loads((run_dir / "empties.json").read_text())
    capsys.readouterr()
    assert main(["train-encoder", "--data", "sim:6", "--steps", "15", "--out", str(run_dir), "--resume", *COMMON]) == 0
    assert _steps(run_dir / "metrics_encoder.jsonl") == [5, 10, 15]
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"ce_hand", "ce_object", "acc_hand"} <= set(last)
    assert main(["eval", "--data", "sim:3", "--steps", "2", "--out", str(run_dir), "--config", str(TINY_YAML),
                 "--image-size", "160x120", "--points", "256"]) == 0
    summary = json.loads((run_dir / "eval.json").read_text())
    assert summary["samples"] == 2 and summary["points"] == 256
    for key in ("stereo/hand/cd_sum_cm2", "stereo/object/cd_sum_cm2", "single/hand/cd_mean_cm2", "view1/object/cd_mean_cm2",
                "autoencoder/hand/cd_mean_cm2"):
        assert key in summary
    assert len((run_dir / "eval_samples.jsonl").read_text().splitlines()) == 2


def test_bad_input_exits_2(tmp_path: Path, caplog) -> None:
    assert main(["train-vqvae", "--part", "hand", "--data", "sim:x", "--steps", "1", "--out", str(tmp_path), *COMMON]) == 2
    assert main(["train-vqvae", "--part", "hand", "--data", "mnist:/x", "--steps", "1", "--out", str(tmp_path), *COMMON]) == 2
    assert main(["train-vqvae", "--part", "hand", "--data", f"obman:{tmp_path / 'none'}", "--steps", "1",
                 "--out", str(tmp_path), *COMMON]) == 2
    assert main(["train-vqvae", "--part", "hand", "--data", "sim:4", "--steps", "1", "--out", str(tmp_path), "--resume",
                 *COMMON]) == 2  # nothing to resume
    assert main(["eval", "--data", "sim:2", "--out", str(tmp_path), "--config", str(TINY_YAML)]) == 2  # no stereoho.pt
    assert "--resume: StereoHO checkpoint" in caplog.text and "unknown dataset kind 'mnist'" in caplog.text


def test_ddp_code_path_with_gloo_world_size_1(tmp_path: Path, monkeypatch, tiny_cfg) -> None:
    import torch.distributed as dist

    from perception.stereoho.data import SyntheticDataset
    from perception.stereoho.train import TrainOptions, train_vqvae

    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", "29533")
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "1")
    monkeypatch.setenv("TORCHELASTIC_RUN_ID", "test")
    try:
        last = train_vqvae("hand", SyntheticDataset(8, tiny_cfg, with_views=False), tiny_cfg,
                           TrainOptions(out=tmp_path, steps=4, batch=2, log_every=2, ckpt_every=100))
        assert dist.is_initialized() and dist.get_backend() == "gloo"
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    assert torch.isfinite(torch.tensor(last["loss"]))
    assert _steps(tmp_path / "metrics_vqvae_hand.jsonl") == [2, 4]
