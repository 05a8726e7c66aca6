"""FK / analytic IK of the UR5 and UR5e: round trips over random joints, all 8 branches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.kinematics import UR_DH, fk, ik_all, ik_nearest

TCP_M = 0.174
POS_TOL_M = 1e-9


def _wrap(q: np.ndarray) -> np.ndarray:
    return (q + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("model", ["ur5", "ur5e"])
def test_fk_at_zero_matches_the_dh_table(model: str) -> None:
    p = UR_DH[model]
    T = fk(np.zeros(6), model)
    # Stretched out along -x: both links, shoulder-to-wrist offsets along -y, wrist drop in z.
    assert T[:3, 3] == pytest.approx([p.a[1] + p.a[2], -(p.d[3] + p.d[5]), p.d[0] - p.d[4]], abs=1e-12)
    T_tcp = fk(np.zeros(6), model, TCP_M)
    assert np.linalg.norm(T_tcp[:3, 3] - T[:3, 3]) == pytest.approx(TCP_M)
    assert T_tcp[:3, 3] - T[:3, 3] == pytest.approx(TCP_M * T[:3, 2])


@pytest.mark.parametrize("model", ["ur5", "ur5e"])
def test_ik_round_trip_all_branches(model: str) -> None:
    rng = np.random.default_rng(7)
    full = 0
    for _ in range(300):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = fk(q, model, TCP_M)
        sols = ik_all(T, model, TCP_M)
        assert 1 <= len(sols) <= 8
        for s in sols:
            T_s = fk(s, model, TCP_M)
            assert np.abs(T_s - T).max() < POS_TOL_M
        # The joints we started from are one of the branches.
        assert np.min(np.abs(_wrap(sols - q)).max(axis=1)) < 1e-7
        if len(sols) == 8:
            full += 1
            # Eight distinct branches: shoulder x wrist x elbow.
            assert len({tuple(np.round(s, 6)) for s in sols}) == 8
    assert full > 200  # most random poses are reachable in all 8 ways


@pytest.mark.parametrize("model", ["ur5", "ur5e"])
def test_ik_nearest_picks_the_current_branch_and_unwraps(model: str) -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        q = rng.uniform(-1.9 * np.pi, 1.9 * np.pi, 6)
        T = fk(q, model, TCP_M)
        q_near = ik_nearest(T, q + rng.normal(0, 0.01, 6), model, TCP_M)
        assert q_near is not None
        assert q_near == pytest.approx(q, abs=1e-6)  # same turn, not just the same angle mod 2 pi
        assert np.all(np.abs(q_near) <= 2 * np.pi)


def test_ik_out_of_reach() -> None:
    T = np.eye(4)
    T[:3, 3] = [2.0, 0.0, 0.5]
    assert ik_all(T, "ur5", TCP_M).shape == (0, 6)
    assert ik_nearest(T, np.zeros(6), "ur5", TCP_M) is None
    T[:3, 3] = [0.0, 0.0, 0.5]  # on the base axis, inside the shoulder offset cylinder
    assert ik_nearest(T, np.zeros(6), "ur5", TCP_M) is None


def test_wrist_singularity_keeps_current_q6() -> None:
    q = np.array([0.3, -1.2, 1.4, -0.2, 0.0, 0.7])  # q5 = 0: axes 4 and 6 aligned
    T = fk(q, "ur5", TCP_M)
    q_near = ik_nearest(T, q, "ur5", TCP_M)
    assert q_near is not None
    assert np.abs(fk(q_near, "ur5", TCP_M) - T).max() < 1e-9
    assert q_near[5] == pytest.approx(0.7, abs=1e-6) or math.isclose(q_near[3] + q_near[5], q[3] + q[5], abs_tol=1e-6)


def test_unknown_model() -> None:
    with pytest.raises(ValueError, match="unknown arm model"):
        fk(np.zeros(6), "ur10")
