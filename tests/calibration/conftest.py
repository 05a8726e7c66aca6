"""Rendered sample folders, built once per session (rendering 20 images takes about a second)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.calibration.synthetic import Dataset, eye_in_hand, eye_to_hand, eye_to_hand_side, write_dataset


@pytest.fixture(scope="session")
def e2h() -> Dataset:
    return eye_to_hand(20)


@pytest.fixture(scope="session")
def eih() -> Dataset:
    return eye_in_hand(20)


@pytest.fixture(scope="session")
def e2h_dir(tmp_path_factory: pytest.TempPathFactory, e2h: Dataset) -> Path:
    return write_dataset(e2h, tmp_path_factory.mktemp("e2h"))


@pytest.fixture(scope="session")
def eih_dir(tmp_path_factory: pytest.TempPathFactory, eih: Dataset) -> Path:
    return write_dataset(eih, tmp_path_factory.mktemp("eih"))


@pytest.fixture(scope="session")
def side() -> Dataset:
    """Issue 17's side camera (1.2 m, 137 deg); seed 7 is one where the weak direction shows most."""
    return eye_to_hand_side(20, seed=7)


@pytest.fixture(scope="session")
def side_dir(tmp_path_factory: pytest.TempPathFactory, side: Dataset) -> Path:
    return write_dataset(side, tmp_path_factory.mktemp("side"), corner_noise_px=0.3, blur_sigma=0.7, grey_noise=2.0,
                         seed=7)
