"""The MuJoCo cell: model, kinematics, objects, people, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from control.kinematics import fk
from core.geometry import standoff_pose
from sim.config import OBJECT_NAMES, SimConfig
from sim.objects import GRIPPER_STROKE_M, OBJECTS
from sim.scripted import side_grasp
from tests.sim.conftest import TCP, arrive, grasp_pose, ik_home_branch, make_world


def test_objects_registry_is_complete():
    assert set(OBJECTS) == set(OBJECT_NAMES) == {"small_white_cup", "red_cup", "beer_cup", "wine_glass", "tea_box",
                                                 "cracker_box", "screwdriver", "bottle"}
    for name, spec in OBJECTS.items():
        assert spec.name == name
        assert spec.graspable_widths_m and min(spec.graspable_widths_m) < GRIPPER_STROKE_M
        assert 0.004 < spec.empty_mass_kg < 0.5
        assert spec.is_container == (spec.fill_capacity_kg > 0)
    for name in ("small_white_cup", "red_cup", "beer_cup", "wine_glass"):
        assert OBJECTS[name].is_container and OBJECTS[name].empty_mass_kg <= 0.02
        assert 0.1 < OBJECTS[name].fill_capacity_kg < 0.6  # 90 % rice
    cracker = OBJECTS["cracker_box"]
    assert cracker.size_m == (0.16, 0.06, 0.21) and cracker.graspable_widths_m == (0.06,)


def test_config_defaults_and_checks():
    cfg = SimConfig()
    assert len(cfg.locations_m) == 3 and cfg.physics_dt_s == 0.002
    with pytest.raises(ValidationError):
        SimConfig(location=5)
    with pytest.raises(ValidationError):
        SimConfig(object="mug")


def test_world_builds_and_steps(cup_world):
    w = cup_world
    t0 = float(w.data.time)
    w.step(100)
    assert float(w.data.time) == pytest.approx(t0 + 100 * w.dt)
    assert np.all(np.isfinite(w.data.qpos))
    assert w.model.ncam == 2


def test_mujoco_fk_matches_control_kinematics(cup_world):
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        cup_world.set_arm_joints(q)
        T = cup_world.tcp_pose()
        F = fk(q, "ur5", TCP)
        assert np.linalg.norm(T[:3, 3] - F[:3, 3]) < 1e-3
        assert np.abs(T[:3, :3] - F[:3, :3]).max() < 1e-6


@pytest.mark.parametrize("loc", [0, 1, 2])
def test_handover_locations_reachable_from_the_robot_side(loc):
    for p in SimConfig().locations_m:
        for dz in (-0.05, 0.0, 0.05):  # grasps above and below the centre
            T = side_grasp(np.asarray(p) + [0, 0, dz])
            ik_home_branch(T)
            ik_home_branch(standoff_pose(T, 0.15))  # the standoff


def test_fill_adds_content_mass():
    empty, full = make_world("red_cup"), make_world("red_cup", filled=True)
    body = empty.model.body("object").id
    assert full.model.body_mass[body] - empty.model.body_mass[body] == pytest.approx(full.fill_kg)
    assert full.fill_kg == pytest.approx(OBJECTS["red_cup"].fill_capacity_kg, rel=1e-6)
    with pytest.raises(ValueError):
        make_world("tea_box", filled=True)


def test_same_seed_same_trial():
    a, b = make_world(seed=7, style="sway", location=None), make_world(seed=7, style="sway", location=None)
    assert a.person.plan.location_index == b.person.plan.location_index
    a.step(1500)
    b.step(1500)
    assert np.array_equal(a.data.qpos, b.data.qpos)
    c = make_world(seed=8, style="sway", location=None)
    c.step(1500)
    assert not np.array_equal(a.data.qpos, c.data.qpos)


def test_person_brings_object_to_the_location(cup_world):
    w = cup_world
    assert w.truth().object_centre_base[0] > 0.9  # at the start line
    arrive(w)
    c = w.truth().object_centre_base
    assert np.linalg.norm(c - w.person.plan.handover_m) < 0.01
    assert np.linalg.norm(c - np.asarray(SimConfig().locations_m[1])) < 0.05


def test_withdrawing_person_pulls_back_when_the_gripper_comes_close():
    w = make_world(style="withdraw")
    arrive(w)
    c0 = w.truth().object_centre_base
    w.set_arm_joints(ik_home_branch(standoff_pose(grasp_pose(w), 0.15)))
    w.step(600)
    assert w.person.t_withdraw is not None
    c1 = w.truth().object_centre_base
    assert np.linalg.norm(c1[:2]) > np.linalg.norm(c0[:2]) + 0.15


def test_person_who_never_comes_stays_hidden():
    w = make_world(style="never")
    w.step(2000)
    assert w.truth().object_centre_base[2] < -1.0 and not w.truth().hand_visible
