"""Shared helpers of the MuJoCo cell tests."""

from __future__ import annotations

import numpy as np
import pytest

from sim.world import World  # noqa: I001  (first: sets MUJOCO_GL)

from control.kinematics import ik_all
from core.types import Mat4
from sim.cell import default_calibration
from sim.config import SimConfig
from sim.scripted import side_grasp

HOME = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
TCP = 0.174


def ik_home_branch(T: Mat4) -> np.ndarray:
    """The IK solution nearest the home joints with the elbow inside +-pi (the MuJoCo arm's range)."""
    sols = ik_all(T, "ur5", TCP)
    sols = sols[np.abs(sols[:, 2]) <= np.pi]
    assert sols.shape[0], "pose out of reach"
    return sols[int(np.argmin(np.linalg.norm(sols - HOME, axis=1)))]


def grasp_pose(world: World, height_frac: float = 0.7) -> Mat4:
    """A horizontal side grasp of the held object from the robot's side, fingertips inside its depth."""
    tr = world.truth()
    p = tr.T_base_object[:3, 3] + tr.T_base_object[:3, 2] * world.spec.height_m * height_frac
    T = side_grasp(p)
    T[:3, 3] -= T[:3, 2] * max(0.0, world.spec.size_m[0] / 2 - 0.035)
    return T


def make_world(object_name: str = "small_white_cup", *, size: tuple[int, int] = (320, 240), **kw) -> World:
    cal = [default_calibration(n, size[0], size[1]) for n in ("left", "right")]
    kw.setdefault("location", 1)
    return World(kw.pop("cfg", SimConfig()), calibrations=cal, object_name=object_name, **kw)


def arrive(world: World) -> None:
    """Step (no thread) until the person holds the object at the handover location."""
    p = world.person
    world.step(int((p.plan.delay_s + p.plan.travel_s + 0.2) / world.dt))


@pytest.fixture
def cup_world():
    w = make_world()
    yield w
    w.stop()
