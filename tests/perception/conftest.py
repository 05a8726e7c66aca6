"""Shared synthetic scenes (rendering takes ~0.25 s each, so they are built once per session)."""

from __future__ import annotations

import pytest

from tests.perception.synthetic import Scene, box_object, cylinder_object, make_scene


@pytest.fixture(scope="session")
def cup_scene() -> Scene:
    return make_scene(cylinder_object(), with_depth=True)


@pytest.fixture(scope="session")
def box_scene() -> Scene:
    return make_scene(box_object(), with_depth=True)
