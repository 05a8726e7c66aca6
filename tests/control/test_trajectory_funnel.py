"""``control.trajectory.CartesianTrajectory``'s grasp approach: onto the approach axis first, then in.

The trajectory alone, stepped at 125 Hz under a fixed speed cap (the hand zone's near a hand),
toward a grasp 15 cm ahead along its approach axis (base +x; the closing axis base y).
"""

from __future__ import annotations

import numpy as np
import pytest

from control.config import MotionLimits
from control.safety import AXIS_FLOOR_FRACTION
from control.trajectory import CartesianTrajectory

DT_S = 1.0 / 125
R_GRASP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # z approach = base x, x closing = base y
P_GRASP = np.array([0.60, 0.0, 0.35])
CAP_MPS = 0.15
FACE_M = 0.04  # the fingertips reach a box's near face this far short of the grasp
# The speed norm may exceed the cap by the axis floor's allowance (control.safety).
NORM_ALLOWANCE = float(np.sqrt(1 + 3 * AXIS_FLOOR_FRACTION**2))


def _approach(approach: bool, *, sway_phase: float | None = None, start_off_m: float = 0.0):
    """Step toward the (possibly swaying: 3 cm at 0.4 Hz) grasp until within 3 mm of it along the
    approach. Returns (sideways error at the face (m), time to get in (s), top speed (m/s),
    sideways error at every step with the way still to go along the approach)."""
    traj = CartesianTrajectory(MotionLimits(), DT_S, cap_env_mps=1.0, cap_ang_rps=1.5, cap_lin_mps=0.6)
    T = np.eye(4)
    T[:3, :3] = R_GRASP
    T[:3, 3] = P_GRASP + np.array([-0.15, start_off_m, 0.0])
    traj.reset(T)
    at_face, top, path = None, 0.0, []
    for k in range(int(5.0 / DT_S)):
        t = k * DT_S
        y = 0.0 if sway_phase is None else 0.03 * (np.sin(2 * np.pi * 0.4 * t + sway_phase) - np.sin(sway_phase))
        p_grasp = P_GRASP + np.array([0.0, y, 0.0])
        traj.plan(p_grasp, np.zeros(3), R_GRASP, CAP_MPS, 1.5, approach=approach)
        result, _ = traj.update()
        assert result is not None
        p, v, a = traj.advance()
        traj.commit(p, v, a)
        top = max(top, float(np.linalg.norm(v[:3])))
        to_go, off = P_GRASP[0] - p[0], abs(p[1] - p_grasp[1])
        path.append((to_go, off))
        if at_face is None and to_go <= FACE_M:
            at_face = off
        if to_go <= 0.003:
            return at_face, t, top, np.array(path)
    raise AssertionError("never got in")


def test_a_swaying_grasp_is_met_on_its_axis_at_the_objects_face() -> None:
    phases = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    line = np.array([_approach(False, sway_phase=ph)[:3] for ph in phases])
    funnel = np.array([_approach(True, sway_phase=ph)[:3] for ph in phases])
    # The straight line corrects the sideways error only as it arrives: 17 mm off at the face.
    assert np.median(line[:, 0]) > 0.012
    # Onto the axis first: within the 7.5 mm either side of a 70 mm box in the 85 mm opening.
    assert np.median(funnel[:, 0]) < 0.3 * np.median(line[:, 0])
    assert funnel[:, 0].max() < 0.0075, funnel[:, 0]
    assert np.median(funnel[:, 1]) < np.median(line[:, 1]) + 0.1
    # The same speed bound in the target's frame as on the straight line.
    assert funnel[:, 2].max() <= CAP_MPS * NORM_ALLOWANCE + 1e-6
    assert line[:, 2].max() <= CAP_MPS * NORM_ALLOWANCE + 1e-6


def test_an_arm_off_the_axis_gets_onto_it_before_it_goes_in_and_a_grasp_on_it_costs_nothing() -> None:
    _, _, top, path = _approach(True, start_off_m=0.02)
    assert top <= CAP_MPS * NORM_ALLOWANCE + 1e-6
    # 2 cm off at the standoff: on the axis (2 mm) with 6 cm still to go; the straight line is not.
    assert path[path[:, 0] <= 0.06, 1].max() < 0.002
    _, _, _, line = _approach(False, start_off_m=0.02)
    assert line[line[:, 0] <= 0.06, 1].max() > 0.005
    # Already on the axis: the same motion as the straight line, to the cycle.
    assert _approach(True)[1] == pytest.approx(_approach(False)[1], abs=DT_S)
