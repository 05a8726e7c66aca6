"""Tiny StereoHO configs and synthetic scenes shared by the StereoHO tests (built once per session)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from handover.config import load_config
from perception.config import ReconstructionConfig
from perception.stereoho.model import ModelConfig
from perception.stereoho.synthetic import Scene, make_scene

TINY_YAML = Path(__file__).with_name("tiny.yaml")


@pytest.fixture(scope="session")
def tiny_rec_cfg() -> ReconstructionConfig:
    return load_config(TINY_YAML).perception.reconstruction


@pytest.fixture(scope="session")
def tiny_cfg(tiny_rec_cfg: ReconstructionConfig) -> ModelConfig:
    return ModelConfig.from_section(tiny_rec_cfg.stereoho, tiny_rec_cfg.cube_m)


@pytest.fixture(scope="session")
def scene() -> Scene:
    return make_scene(np.random.default_rng(3), views=2, width=160, height=120)


@pytest.fixture(scope="session", autouse=True)
def _one_thread():
    """One intra-op thread: the tests' tensors are tiny, and on a shared 2-core machine more threads spin."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
