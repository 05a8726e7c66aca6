"""The commanded TCP motion of the control thread and the Ruckig generator that moves it.

Trajectory state (6 DoF): the TCP position in the base frame (3) and a rotation vector (3). The
rotation DoFs are re-based on the current commanded orientation every cycle: their position is 0,
their target the rotation-vector error to the target orientation, and the step Ruckig takes is
composed onto the commanded orientation. Velocities and accelerations carry over unchanged, so the
profile stays smooth while the error is recomputed from the true orientation each cycle.

Ruckig plans in a frame that moves with the target (constant velocity ``v_ref`` from ``p_ref``):
aiming at the target's present position would always arrive where it was, not where it is, and the
lag would shrink only slowly.

Only the control thread uses a ``CartesianTrajectory``; nothing here locks or blocks.
"""

from __future__ import annotations

import logging

import numpy as np
import ruckig
from numpy.typing import NDArray

from control.config import MotionLimits
from control.hand_zone import DIRECTION_MIN_M
from control.rotations import matrix_from_rotvec, rotvec_from_matrix
from control.safety import AXIS_FLOOR_FRACTION, axis_limits, clamp_to_box, tracking_axis_limits
from core.types import Mat4

logger = logging.getLogger(__name__)

# A moving target's velocity is scaled to at most this fraction of the speed cap: the trajectory
# needs a reserve above the target's speed to catch up, and Ruckig rejects one at the limit.
TARGET_VELOCITY_FRACTION = 0.95
# A target slower than this (m/s) is treated as still (point-to-point limits along the line).
MOVING_TARGET_MPS = 1e-3
# A grasp approach (``plan(..., approach=True)``) weights the way off its approach axis by this in
# the direction its per-axis limits follow: 1 cm off the axis with 5 cm to go gets the same share
# as the way in, so the sideways error is gone before the fingertips reach the object. Measured
# on the trajectory alone (``tests/control/test_trajectory_funnel.py``'s case: a grasp 15 cm away
# swaying 3 cm at 0.4 Hz, cap 0.15 m/s): 3 mm off the axis (median) 4 cm short of the grasp, against
# 17 mm on the straight line, for 0.06 s more to get in; 2 made it 9 mm, 8 made it 2 mm for 0.14 s.
FUNNEL_LATERAL_WEIGHT = 5.0
# ... on the target frame's axes: x and y across the approach, z along it.
_FUNNEL_WEIGHTS = np.array([FUNNEL_LATERAL_WEIGHT, FUNNEL_LATERAL_WEIGHT, 1.0])


def target_now(p_m: NDArray[np.float64], v_mps: NDArray[np.float64] | None, age_s: float, max_age_s: float,
               box_lo: NDArray[np.float64], box_hi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A target at ``p_m`` ``age_s`` ago, moved on by its velocity (for at most ``max_age_s``),
    clamped into the box; its velocity stops on the axes at a wall. (position, velocity)."""
    if v_mps is None:
        return p_m, np.zeros(3)
    age_s = min(max(age_s, 0.0), max_age_s)
    p, clamped = clamp_to_box(p_m + v_mps * age_s, box_lo, box_hi)
    return p, np.where(clamped, 0.0, v_mps)


def _within_norm(lim: NDArray[np.float64], v: NDArray[np.float64], a: NDArray[np.float64], jerk: float,
                 cap: float) -> NDArray[np.float64]:
    """Per-axis limits ``lim`` made to keep the speed norm within ``cap`` (and the floor's allowance)
    while the axes that will be faster than their limit slow down: those keep in the budget the
    speed they reach before their acceleration is ramped out at ``jerk``, and the others' limits
    shrink to what is left. (Without it, an axis whose share fell overshoots and brakes while the
    others speed up to their new share: 2 % over the cap in the funnel's sway case.)"""
    speed = np.abs(v) + np.maximum(0.0, a * np.sign(v)) ** 2 / (2.0 * jerk)
    over = speed > lim
    if not np.any(over):
        return lim
    budget = max(0.0, cap * cap * (1 + 3 * AXIS_FLOOR_FRACTION**2) - float(np.sum(speed[over] ** 2)))
    rest = float(np.sum(lim[~over] ** 2))
    out = lim.copy()
    if rest > budget:
        # Never quite zero: Ruckig finds no profile toward a target along an axis it may not move on.
        out[~over] = np.maximum(lim[~over] * np.sqrt(budget / rest), MOVING_TARGET_MPS)
    return out


class CartesianTrajectory:
    """The commanded pose, velocity and acceleration, stepped by Ruckig once per cycle."""

    def __init__(self, limits: MotionLimits, dt_s: float, *, cap_env_mps: float, cap_ang_rps: float,
                 cap_lin_mps: float) -> None:
        """``cap_env_mps`` / ``cap_ang_rps``: the envelope's top speeds, the limits a brake starts from."""
        self._dt = dt_s
        self._cap_env_mps = cap_env_mps
        self._cap_ang_rps = cap_ang_rps
        self._inp = ruckig.InputParameter(6)
        self._out = ruckig.OutputParameter(6)
        self._otg = ruckig.Ruckig(6, dt_s)
        self._inp.max_acceleration = [limits.max_accel_mps2] * 3 + [limits.max_angular_accel_rps2] * 3
        self._inp.max_jerk = [limits.max_jerk_mps3] * 3 + [limits.max_angular_jerk_rps3] * 3
        self._inp.max_velocity = [cap_lin_mps] * 3 + [cap_ang_rps] * 3
        self.p_cmd = np.zeros(3)
        self.v_cmd = np.zeros(6)  # linear (m/s) and angular (rad/s, base frame) velocity
        self.a_cmd = np.zeros(6)
        self.R_cmd = np.eye(3)
        self._p_ref = np.zeros(3)
        self._v_ref = np.zeros(3)
        # A grasp approach (``plan(..., approach=True)`` toward a still target) is planned in the
        # target's frame (columns: its axes in the base frame), each axis on its own time; any
        # other motion in the base frame, time-synchronised.
        self._funnel = False
        self._R_plan = np.eye(3)
        self._last_dir: NDArray[np.float64] | None = None

    def reset(self, T_base_tcp: Mat4) -> None:
        """Restart at ``T_base_tcp`` (the measured pose), at rest."""
        self.p_cmd = T_base_tcp[:3, 3].copy()
        self.R_cmd = T_base_tcp[:3, :3].copy()
        self.v_cmd = np.zeros(6)
        self.a_cmd = np.zeros(6)

    def T_cmd(self) -> Mat4:
        """The commanded pose as a 4x4 transform."""
        T = np.eye(4)
        T[:3, :3] = self.R_cmd
        T[:3, 3] = self.p_cmd
        return T

    def plan(self, p_ref: NDArray[np.float64], v_ref: NDArray[np.float64], R_target: NDArray[np.float64],
             cap_lin_mps: float, cap_ang_rps: float, *, approach: bool = False) -> None:
        """Ruckig input toward a target at ``p_ref`` moving at ``v_ref``, within the caps.

        ``approach`` (a still grasp target, approach axis ``R_target``'s z): the position is
        planned in the target's frame, each axis on its own time, with limits that weight the way
        off the approach axis by ``FUNNEL_LATERAL_WEIGHT``. The TCP then gets onto the axis first
        and goes in along it, the path the grasp's hand-clearance box was checked for, instead of
        cutting across on a straight line that corrects the sideways error only as it arrives. The
        limits' vector norm is the cap in any frame, so the speed bound is the same."""
        inp = self._inp
        rot_err = rotvec_from_matrix(R_target @ self.R_cmd.T)
        ang_lim = axis_limits(rot_err, cap_ang_rps)
        speed_ref = float(np.linalg.norm(v_ref))
        funnel = approach and speed_ref < MOVING_TARGET_MPS
        R_plan = R_target if funnel else np.eye(3)
        if funnel != self._funnel:
            self._last_dir = None  # a direction kept from the other frame means nothing here
        self._funnel, self._R_plan = funnel, R_plan
        v_cmd = R_plan.T @ self.v_cmd[:3]
        a_cmd = R_plan.T @ self.a_cmd[:3]
        if speed_ref < MOVING_TARGET_MPS:
            # A still target: limits along the straight line to it, so it moves at the cap.
            # Close to it the direction is noise; keep the last limits (scaled to the cap).
            v_ref = np.zeros(3)
            to_go = R_plan.T @ (p_ref - self.p_cmd)
            if float(np.linalg.norm(to_go)) > DIRECTION_MIN_M or self._last_dir is None:
                self._last_dir = to_go * _FUNNEL_WEIGHTS if funnel else to_go
            lin_lim = np.asarray(axis_limits(self._last_dir, cap_lin_mps))
            if funnel:
                lin_lim = _within_norm(lin_lim, v_cmd, a_cmd, self._inp.max_jerk[0], cap_lin_mps)
        else:
            self._last_dir = None
            if speed_ref > TARGET_VELOCITY_FRACTION * cap_lin_mps:
                # Faster than the arm may go: follow at the cap and fall behind, never speed up.
                v_ref = v_ref * (TARGET_VELOCITY_FRACTION * cap_lin_mps / speed_ref)
            lin_lim = np.asarray(tracking_axis_limits(v_ref, cap_lin_mps))
        self._p_ref, self._v_ref = p_ref, v_ref
        inp.control_interface = ruckig.ControlInterface.Position
        inp.max_velocity = [*(lin_lim - v_ref).tolist(), *ang_lim]
        inp.min_velocity = [*(-lin_lim - v_ref).tolist(), *(-a for a in ang_lim)]
        inp.current_position = [*(R_plan.T @ (self.p_cmd - p_ref)).tolist(), 0.0, 0.0, 0.0]
        inp.current_velocity = [*(v_cmd - v_ref).tolist(), *self.v_cmd[3:].tolist()]
        inp.current_acceleration = [*a_cmd.tolist(), *self.a_cmd[3:].tolist()]
        inp.target_position = [0.0, 0.0, 0.0, *rot_err.tolist()]
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6

    def plan_brake(self) -> None:
        """Ruckig input that brings the commanded motion to rest within the limits."""
        self._p_ref, self._v_ref = self.p_cmd, np.zeros(3)
        self._funnel, self._R_plan = False, np.eye(3)
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position = [0.0] * 6
        inp.current_velocity = self.v_cmd.tolist()
        inp.current_acceleration = self.a_cmd.tolist()
        inp.max_velocity = [self._cap_env_mps] * 3 + [self._cap_ang_rps] * 3
        inp.min_velocity = [-self._cap_env_mps] * 3 + [-self._cap_ang_rps] * 3
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6

    def update(self) -> tuple[ruckig.Result | None, float]:
        """One Ruckig step; None when it finds no profile. Returns the calculation time in us too.

        Time synchronisation (all DoFs arrive together, a straight line) can fail numerically for
        nearly finished states whose limits just changed; each DoF on its own always has a
        solution, so that is the fallback for the cycle (and a grasp approach's only mode).
        """
        spent_us = 0.0
        No, Time = ruckig.Synchronization.No, ruckig.Synchronization.Time
        syncs = (No,) if self._funnel else (Time, No)
        for sync in syncs:
            self._inp.synchronization = sync
            try:
                result = self._otg.update(self._inp, self._out)
            except ruckig.RuckigError as exc:
                logger.debug("Ruckig (%s): %s", sync, exc)
                continue
            finally:
                spent_us += float(self._out.calculation_duration)
            if result in (ruckig.Result.Working, ruckig.Result.Finished):
                return result, spent_us
        return None, spent_us

    def advance(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Turn the commanded orientation by the step just computed; returns the new position,
        velocity and acceleration (base frame), not yet committed (the envelope may clamp them)."""
        out = self._out
        new_pos = out.new_position
        R = self._R_plan
        p_new = self._p_ref + self._v_ref * self._dt + R @ np.asarray(new_pos[:3])
        vel = np.asarray(out.new_velocity)
        vel[:3] = R @ vel[:3] + self._v_ref
        acc = np.asarray(out.new_acceleration)
        acc[:3] = R @ acc[:3]
        self.R_cmd = matrix_from_rotvec(new_pos[3:]) @ self.R_cmd
        return p_new, vel, acc

    def commit(self, p_m: NDArray[np.float64], v: NDArray[np.float64], a: NDArray[np.float64]) -> None:
        """Take the (clamped) position, velocity and acceleration as the commanded motion."""
        self.p_cmd = p_m
        self.v_cmd = v
        self.a_cmd = a
