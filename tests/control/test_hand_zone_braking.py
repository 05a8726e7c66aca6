"""The hand zone's braking guarantee on the control cycle's own parts, stepped deterministically.

Each cycle does what ``control.servo.ServoArm._cycle`` does with a free-space motion: the hand
zone's cap for the commanded motion, a Ruckig step toward the target within it (a brake when the
zone leaves no speed), the step committed. A carry accelerates from rest toward a target 2 m
away; at one cycle of its speed-up a hand appears on its path at the smallest distance at which the
zone allows the arm's present speed. From that state the zone promises to meet the hand no faster
than its speed at the zone's edge and to stop short of ``hand_stop_m``.
"""

from __future__ import annotations

import numpy as np
import pytest

from control.config import MotionLimits, SafetyConfig
from control.hand_zone import HandPoints, HandZone
from control.safety import EventLog
from control.servo import MIN_CAP_MPS
from control.trajectory import CartesianTrajectory

DT_S = 1.0 / 125
TOP_MPS = 1.0  # free-space top speed (the defaults)
START_M = np.array([0.0, 0.0, 0.4])
DIRECTIONS = {"x": [1.0, 0.0, 0.0], "xy": [1.0, 1.0, 0.0], "xyz": [1.0, 1.0, 1.0]}


def _cap(zone: HandZone, traj: CartesianTrajectory, hand_m: np.ndarray, target_m: np.ndarray, now_s: float) -> float:
    return zone.cap_mps(HandPoints(hand_m[None, :], now_s), p_cmd=traj.p_cmd, v_cmd=traj.v_cmd[:3], a_cmd=traj.a_cmd[:3],
                        p_target=target_m, near_hand_ok=False, top_mps=TOP_MPS, now_s=now_s)


def _legal_distance_m(traj: CartesianTrajectory, u: np.ndarray, sign: float, target_m: np.ndarray, now_s: float,
                      lim: MotionLimits, scfg: SafetyConfig) -> float:
    """The smallest distance (outside the zone) along ``sign * u`` from the commanded TCP at which a
    hand lets the arm keep its present speed (bisection on a fresh zone: no hand speed)."""
    speed = float(np.linalg.norm(traj.v_cmd[:3]))
    lo, hi = scfg.hand_slow_zone_m, 3.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        zone = HandZone(lim, scfg, DT_S, EventLog(1.0, lambda: 0.0))
        if _cap(zone, traj, traj.p_cmd + sign * mid * u, target_m, now_s) >= speed:
            hi = mid
        else:
            lo = mid
    return hi


def _meet(direction: list[float], switch_cycle: int, *, seen_behind_first: bool) -> tuple[float, float, float]:
    """The carry along ``direction``; at ``switch_cycle`` the hand appears ahead. ``seen_behind_first``:
    the distance is the one at which the receding curve (the hand behind the carry) allows the
    present speed, the way a carry that turns toward its hand is met. Returns (the hand's distance
    when it appeared, the top speed inside the zone, the closest approach) in m and m/s."""
    lim, scfg = MotionLimits(), SafetyConfig()
    clock = [0.0]
    zone = HandZone(lim, scfg, DT_S, EventLog(1.0, lambda: clock[0]))
    traj = CartesianTrajectory(lim, DT_S, cap_env_mps=TOP_MPS, cap_ang_rps=1.5, cap_lin_mps=lim.max_speed_mps)
    T0 = np.eye(4)
    T0[:3, 3] = START_M
    traj.reset(T0)
    u = np.asarray(direction) / np.linalg.norm(direction)
    target_m = START_M + 2.0 * u
    hand_m = START_M - 0.15 * u  # behind the carry: it recedes
    appeared_m, top_in_zone, closest = np.nan, 0.0, np.inf
    for k in range(int(4.0 / DT_S)):
        now_s = clock[0] = k * DT_S
        if k == switch_cycle:
            appeared_m = _legal_distance_m(traj, u, -1.0 if seen_behind_first else 1.0, target_m, now_s, lim, scfg)
            hand_m = traj.p_cmd + appeared_m * u
            zone = HandZone(lim, scfg, DT_S, EventLog(1.0, lambda: clock[0]))  # a new hand: no speed of its own
        cap = _cap(zone, traj, hand_m, target_m, now_s)
        if cap < MIN_CAP_MPS:  # as the servo's watchdog stage: no speed left, brake
            traj.plan_brake()
        else:
            traj.plan(target_m, np.zeros(3), np.eye(3), cap, 1.5)
        result, _ = traj.update()
        assert result is not None
        traj.commit(*traj.advance())
        if k >= switch_cycle:
            d = float(np.linalg.norm(traj.p_cmd - hand_m))
            closest = min(closest, d)
            if d <= scfg.hand_slow_zone_m:
                top_in_zone = max(top_in_zone, float(np.linalg.norm(traj.v_cmd[:3])))
            if k > switch_cycle + 10 and float(np.linalg.norm(traj.v_cmd[:3])) < 1e-4:
                break
    return appeared_m, top_in_zone, closest


@pytest.mark.parametrize("name", list(DIRECTIONS))
@pytest.mark.parametrize("seen_behind_first", [False, True], ids=["ahead", "turned-toward"])
def test_a_hand_on_the_path_of_an_accelerating_carry_is_met_at_the_zones_speed(name: str, seen_behind_first: bool) -> None:
    """At every other cycle of the carry's speed-up (0.4 s: past 0.7 m/s), and now and then while
    it cruises after, on a straight line and on diagonals (where Ruckig's per-axis limits give
    sqrt(2) and sqrt(3) times the acceleration, and the speed the arm gains while ramping its
    acceleration out), the zone's edge is crossed at its speed and the arm stops short of
    ``hand_stop_m``. Without the ramp-out gain a hand appearing at the zone's edge ahead of an arm
    at 0.17 m/s, still speeding up on all three axes, was met at 0.325 m/s."""
    scfg = SafetyConfig()
    worst_speed, closest = 0.0, np.inf
    for k in [*range(2, 50, 2), *range(60, 260, 40)]:  # the speed-up, then cruising at the cap
        appeared_m, top, near = _meet(DIRECTIONS[name], k, seen_behind_first=seen_behind_first)
        if seen_behind_first and appeared_m < scfg.hand_slow_zone_m + 1e-3:
            continue  # the receding curve starts outside the zone; inside it the retreat rule holds
        worst_speed, closest = max(worst_speed, top), min(closest, near)
    assert worst_speed <= scfg.hand_slow_speed_mps
    assert closest >= scfg.hand_stop_m - 1e-4  # to 0.1 mm: the creep onto the curve's foot


def test_the_ramp_out_gain_is_per_axis() -> None:
    """The speed gained before the speed can fall: a_i^2 / 2 j on each axis accelerating in its
    direction of motion, none on a braking axis."""
    lim, scfg = MotionLimits(), SafetyConfig()
    zone = HandZone(lim, scfg, DT_S, EventLog(1.0, lambda: 0.0))
    a, j = lim.max_accel_mps2, lim.max_jerk_mps3
    one = a * a / (2 * j)
    diag = np.ones(3) / np.sqrt(3.0)
    assert zone.ramp_out_gain_mps(np.array([0.3, 0.0, 0.0]), np.array([a, 0.0, 0.0])) == pytest.approx(one)
    v = 0.5 * diag
    assert zone.ramp_out_gain_mps(v, a * np.ones(3)) == pytest.approx(np.linalg.norm(v + one) - 0.5)  # sqrt(3) a^2 / 2j
    assert zone.ramp_out_gain_mps(v, -a * np.ones(3)) == 0.0  # braking already
    assert zone.ramp_out_gain_mps(np.zeros(3), np.array([0.0, a, 0.0])) == pytest.approx(one)  # from rest
