"""The versioned checkpoint: round trip, and a clear error for every way a checkpoint can be wrong."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from core.errors import InputError
from perception.reconstruction import make_reconstructor
from perception.stereoho.checkpoint import FORMAT_VERSION, CheckpointError, read_checkpoint, save_checkpoint
from perception.stereoho.geometry import GEOM_CHANNELS
from perception.stereoho.inference import load_model
from perception.stereoho.model import StereoHO


def _save(tmp_path, cfg, name="m.pt", **extra):
    torch.manual_seed(1)
    model = StereoHO(cfg)
    model.empty_codes.copy_(torch.tensor([2, 5]))
    path = save_checkpoint(tmp_path / name, kind="model", model_config=cfg, state_dict=model.state_dict(), **extra)
    return model.eval(), path


def test_round_trip_gives_the_same_model(tmp_path, tiny_cfg) -> None:
    model, path = _save(tmp_path, tiny_cfg, meta={"step": 7})
    loaded = load_model(str(path), expected=tiny_cfg)
    assert loaded.cfg == tiny_cfg
    assert loaded.empty_codes.tolist() == [2, 5]
    N, R = tiny_cfg.latent**3, tiny_cfg.crop_px
    x = (torch.randn(1, 2, 4, R, R), torch.rand(1, 2, N, 2) * R, torch.randn(1, 2, N, GEOM_CHANNELS))
    with torch.no_grad():
        a, b = model(*x), loaded(*x)
    for p in a:
        assert torch.equal(a[p], b[p])
    ckpt = read_checkpoint(path, kind="model")
    assert ckpt["version"] == FORMAT_VERSION and ckpt["meta"]["step"] == 7
    assert not (tmp_path / "m.pt.tmp").exists()


def test_missing_and_empty_weights_name_the_config_key(tmp_path, tiny_rec_cfg) -> None:
    cfg = tiny_rec_cfg.model_copy(update={"weights": str(tmp_path / "none.pt")})
    with pytest.raises(CheckpointError, match=r"perception\.reconstruction\.weights: .*none\.pt.* does not exist"):
        make_reconstructor(cfg)
    # No weights: the shipped ones, which a config with other sizes contradicts (naming the keys and the fix).
    with pytest.raises(InputError, match=r"architecture the shipped weights do not have \(.*patch: 8 \(shipped 4\).*"
                                         r"set perception\.reconstruction\.weights"):
        make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": ""}))
    with pytest.raises(CheckpointError, match=r"perception\.reconstruction\.weights: .* is a folder, not a file"):
        make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": str(tmp_path)}))


class _NotTensors:
    pass


def test_a_file_that_is_no_checkpoint_is_told_in_our_words(tmp_path) -> None:
    """torch's own message advises weights_only=False (which would run the file's code), in ANSI
    colours; ours names the key and the fix, and nothing of that."""
    odd = tmp_path / "odd.pt"
    torch.save({"obj": _NotTensors()}, odd)
    with pytest.raises(CheckpointError) as err:
        load_model(str(odd))
    text = str(err.value)
    assert "weights_only" not in text and "\x1b" not in text and "WeightsUnpickler" not in text
    assert text.endswith("`python -m handover.stereoho train-encoder`")
    assert "is not a StereoHO checkpoint" in text


def test_wrong_files_give_clear_errors(tmp_path, tiny_cfg) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="is not a StereoHO checkpoint: it cannot be read as one"):
        load_model(str(junk))
    torch.save({"state_dict": {}}, tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="not a StereoHO checkpoint"):
        load_model(str(tmp_path / "plain.pt"))
    _, path = _save(tmp_path, tiny_cfg)
    ckpt = torch.load(path, weights_only=True)
    ckpt["version"] = FORMAT_VERSION + 1
    torch.save(ckpt, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match=f"format version {FORMAT_VERSION + 1}.*reads version {FORMAT_VERSION}"):
        load_model(str(tmp_path / "future.pt"))
    vq = save_checkpoint(tmp_path / "vq.pt", kind="vqvae", model_config=tiny_cfg, state_dict={}, part="hand")
    with pytest.raises(CheckpointError, match="is a 'vqvae' checkpoint, expected model"):
        load_model(str(vq))


def test_shape_mismatch_lists_the_tensors(tmp_path, tiny_cfg) -> None:
    _, path = _save(tmp_path, tiny_cfg)
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dict"]["vqvae.hand.quantizer.embedding.weight"] = torch.zeros(3, 3)
    del ckpt["state_dict"]["encoder.reduce.0.bias"]
    torch.save(ckpt, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=r"do not fit the model: 1 tensors of another shape \(e\.g\. "
                       r"vqvae\.hand\.quantizer\.embedding\.weight \(3, 3\) != \(16, 8\)\); 1 missing"):
        load_model(str(tmp_path / "bad.pt"))


def test_config_mismatch_names_the_keys(tmp_path, tiny_cfg, tiny_rec_cfg) -> None:
    _, path = _save(tmp_path, tiny_cfg)
    other = dataclasses.replace(tiny_cfg, codebook_size=32, grid=64)
    with pytest.raises(CheckpointError, match=r"grid: configured 64, checkpoint 32.*codebook_size: configured 32, checkpoint 16"):
        load_model(str(path), expected=other)
    section = tiny_rec_cfg.stereoho.model_copy(update={"embed_dim": 4})
    with pytest.raises(CheckpointError, match=r"embed_dim: configured 4, checkpoint 8"):
        make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": str(path), "stereoho": section}))
