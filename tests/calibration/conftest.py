"""Rendered sample folders, built once per session (rendering 20 images takes about a second)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.calibration.synthetic import Dataset, eye_in_hand, eye_to_hand, write_dataset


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
