"""The safety envelope's pure functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.safety import (
    EventLog,
    axis_limits,
    clamp_to_box,
    combine_speed_factors,
    hand_speed_cap_mps,
    nearest_distance_m,
    stopping_distance_m,
    tracking_axis_limits,
)

ZONE = dict(max_speed_mps=0.6, slow_zone_m=0.2, slow_speed_mps=0.15, stop_m=0.03)


def test_clamp_to_box() -> None:
    p, clamped = clamp_to_box(np.array([0.9, 0.0, -0.1]), [-0.5, -0.5, 0.0], [0.5, 0.5, 1.0])
    assert p.tolist() == [0.5, 0.0, 0.0]
    assert clamped.tolist() == [True, False, True]
    p, clamped = clamp_to_box(np.array([0.1, 0.2, 0.3]), [-0.5, -0.5, 0.0], [0.5, 0.5, 1.0])
    assert p.tolist() == [0.1, 0.2, 0.3] and not clamped.any()


def test_hand_speed_cap_zones() -> None:
    assert hand_speed_cap_mps(1.0, **ZONE) == 0.6
    assert hand_speed_cap_mps(0.2, **ZONE) == 0.6
    assert hand_speed_cap_mps(0.199, **ZONE) == pytest.approx(0.15, abs=1e-3)
    assert hand_speed_cap_mps(0.115, **ZONE) == pytest.approx(0.15 * (0.085 / 0.17) ** 0.5)
    assert hand_speed_cap_mps(0.03, **ZONE) == 0.0
    assert hand_speed_cap_mps(0.0, **ZONE) == 0.0
    assert hand_speed_cap_mps(-0.1, **ZONE) == 0.0
    # The grasp pose itself may creep in, but never faster than the zone allows.
    assert hand_speed_cap_mps(0.01, **ZONE, near_hand_ok=True, near_hand_speed_mps=0.02) == 0.02
    assert hand_speed_cap_mps(0.1, **ZONE, near_hand_ok=True, near_hand_speed_mps=0.02) == pytest.approx(0.15 * (0.07 / 0.17) ** 0.5)
    assert hand_speed_cap_mps(0.01, **ZONE, near_hand_ok=True, near_hand_speed_mps=0.5) == 0.15


def test_hand_cap_is_monotonic_in_distance() -> None:
    d = np.linspace(-0.1, 0.5, 601)
    caps = [hand_speed_cap_mps(float(x), **ZONE) for x in d]
    assert all(b >= a for a, b in zip(caps, caps[1:]))


def test_speed_factors_only_slow() -> None:
    assert combine_speed_factors() == 1.0
    assert combine_speed_factors(2.0) == 1.0
    assert combine_speed_factors(0.5, 3.0) == 0.5
    assert combine_speed_factors(0.5, 0.5) == 0.25
    assert combine_speed_factors(-1.0, 1.0) == 0.0
    assert combine_speed_factors(math.nan) == 0.0
    rng = np.random.default_rng(0)
    for _ in range(100):
        fs = rng.uniform(-1, 3, 4)
        out = combine_speed_factors(*fs)
        assert 0.0 <= out <= min(1.0, *[max(0.0, f) for f in fs]) + 1e-12


def test_nearest_distance() -> None:
    assert nearest_distance_m(np.zeros(3), None) == math.inf
    assert nearest_distance_m(np.zeros(3), np.zeros((0, 3))) == math.inf
    assert nearest_distance_m(np.zeros(3), np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 2.0]])) == pytest.approx(2.0)


def test_stopping_distance() -> None:
    assert stopping_distance_m(0.0, 1.5, 15.0) == 0.0
    assert stopping_distance_m(0.6, 1.5, 15.0) == pytest.approx(0.12 + 0.03)


def test_axis_limits_keep_a_straight_line_at_the_cap() -> None:
    lim = np.array(axis_limits(np.array([1.0, 1.0, 0.0]), 0.6))
    assert np.linalg.norm(lim[:2]) == pytest.approx(0.6)
    lim = np.array(axis_limits(np.array([0.0, 0.0, -2.0]), 0.6))
    assert lim[2] == pytest.approx(0.6) and lim[0] == pytest.approx(0.06)
    assert axis_limits(np.zeros(3), 0.6) == pytest.approx([0.6 / math.sqrt(3)] * 3)


def test_tracking_axis_limits_bound_the_norm() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        v = rng.normal(size=3)
        v *= rng.uniform(0, 0.57) / np.linalg.norm(v)
        lim = np.array(tracking_axis_limits(v, 0.6))
        assert np.all(lim > np.abs(v))
        assert np.linalg.norm(lim) == pytest.approx(0.6)
    with pytest.raises(ValueError):
        tracking_axis_limits(np.array([0.7, 0, 0]), 0.6)


def test_event_log_rate_limits_repeats() -> None:
    t = [0.0]
    log = EventLog(1.0, clock=lambda: t[0])
    assert log.add("clamp", "a")
    for i in range(10):
        t[0] = 0.05 * i
        log.add("clamp", "again")
    t[0] = 1.2
    assert log.add("clamp", "later")
    assert log.add("stop", "state change", always=True)
    events = log.drain()
    assert [e.kind for e in events] == ["clamp", "clamp", "stop"]
    assert events[1].data["repeats"] == 10.0
    assert log.drain() == []


def test_outside_the_zone_a_motion_that_does_not_close_on_the_hand_may_brake_at_the_arm_limit() -> None:
    """The far field: toward the hand, the speed that brakes to the zone's speed at its edge at
    hand_brake_decel_mps2; sideways or away from it, at the arm's own max_accel_mps2 (which it can
    still do should it turn toward the hand). Inside the zone both are the braking curve."""
    from control.config import MotionLimits, SafetyConfig
    from control.hand_zone import HandPoints, HandZone

    lim, scfg = MotionLimits(), SafetyConfig()
    zone = HandZone(lim, scfg, 0.008, EventLog(1.0, lambda: 0.0))
    hand = HandPoints(np.array([[0.0, 0.0, 0.0]]), stamp_s=0.0)
    p = np.array([0.30, 0.0, 0.0])
    still = np.zeros(3)

    def cap(target) -> float:
        return zone.cap_mps(hand, p_cmd=p, v_cmd=still, a_cmd=still, p_target=np.asarray(target, dtype=float),
                            near_hand_ok=False, top_mps=1.0, now_s=0.0)

    def curve(decel: float) -> float:
        return hand_speed_cap_mps(0.30, max_speed_mps=1.0, slow_zone_m=scfg.hand_slow_zone_m,
                                  slow_speed_mps=scfg.hand_slow_speed_mps, stop_m=scfg.hand_stop_m, brake_decel_mps2=decel)

    toward, away, sideways = cap([0.0, 0.0, 0.0]), cap([0.9, 0.0, 0.0]), cap([0.30, 0.5, 0.0])
    assert toward == pytest.approx(curve(scfg.hand_brake_decel_mps2))
    assert away == pytest.approx(curve(lim.max_accel_mps2)) and sideways == away
    assert toward < away <= 1.0
    # A way that starts sideways but bends toward the hand closes on it: the gentle curve.
    assert cap([0.05, 0.02, 0.0]) == toward
    # Inside the zone the braking curve holds whatever the direction (a retreat keeps the zone's speed).
    p = np.array([0.08, 0.0, 0.0])
    assert cap([0.08, 0.5, 0.0]) == pytest.approx(hand_speed_cap_mps(
        0.08, max_speed_mps=1.0, slow_zone_m=scfg.hand_slow_zone_m, slow_speed_mps=scfg.hand_slow_speed_mps,
        stop_m=scfg.hand_stop_m))


def test_a_hand_coming_at_the_arm_takes_its_way_off_the_distance() -> None:
    """Speed and separation monitoring: between two point sets the hand came 4 cm toward the arm
    in 0.1 s, so the zone takes 0.4 m/s times (points' age + reaction + stop at max_accel) off the
    distance; a hand moving away, or along, gives no room; a jump is clipped to a hand's speed."""
    from control.config import MotionLimits, SafetyConfig
    from control.hand_zone import HandPoints, HandZone

    lim, scfg = MotionLimits(), SafetyConfig()
    still = np.zeros(3)
    p = np.array([0.30, 0.0, 0.0])

    def zone_after(x_before: float, x_now: float, *, v=still, now_s: float = 0.1) -> tuple[float, HandZone]:
        zone = HandZone(lim, scfg, 0.008, EventLog(1.0, lambda: 0.0))
        caps = []
        for x, stamp, now in ((x_before, 0.0, 0.0), (x_now, 0.1, now_s)):
            caps.append(zone.cap_mps(HandPoints(np.array([[x, 0.0, 0.0]]), stamp_s=stamp), p_cmd=p, v_cmd=v,
                                     a_cmd=still, p_target=None, near_hand_ok=False, top_mps=1.0, now_s=now))
        return caps[-1], zone

    def curve(d: float) -> float:
        return hand_speed_cap_mps(d, max_speed_mps=1.0, slow_zone_m=scfg.hand_slow_zone_m, slow_speed_mps=scfg.hand_slow_speed_mps,
                                  stop_m=scfg.hand_stop_m, brake_decel_mps2=scfg.hand_brake_decel_mps2)

    static, zone = zone_after(0.04, 0.04)
    assert zone.hand_approach_mps == 0.0
    t_react = zone.reaction_time_s(still, still)
    assert static == pytest.approx(curve(0.26 - 0.0))  # an arm at rest has no way to go before it brakes
    coming, zone = zone_after(0.0, 0.04, now_s=0.15)  # seen 0.05 s ago
    assert zone.hand_approach_mps == pytest.approx(0.4)
    assert coming == pytest.approx(curve(0.26 - 0.4 * (0.05 + t_react)))
    assert coming < static
    # Moving, the arm's stop at max_accel counts too: 0.5 m/s takes 0.2 s to stop at 2.5 m/s^2.
    v = np.array([-0.5, 0.0, 0.0])  # toward the hand
    moving, zone = zone_after(0.0, 0.04, v=v)
    t_react = zone.reaction_time_s(v, still)
    assert moving == pytest.approx(curve(0.26 - 0.5 * t_react - 0.4 * (t_react + 0.5 / lim.max_accel_mps2)))
    receding, zone = zone_after(0.08, 0.04)
    assert zone.hand_approach_mps == 0.0 and receding == pytest.approx(static)
    _, zone = zone_after(-0.5, 0.04)  # a rebuilt hand surface 54 cm nearer in 0.1 s is no hand's speed
    assert zone.hand_approach_mps == scfg.hand_max_speed_mps
