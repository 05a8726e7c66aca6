"""The control thread on the kinematic simulator: tracking, the safety envelope, stops, close."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest

from control.config import SafetyConfig
from control.interface import SafetyStatus
from control.motion import Motion, StopCondition
from control.safety import hand_speed_cap_mps, stopping_distance_m
from control.servo import ServoArm
from tests.control.conftest import BOX, offset, wait_until

ArmFactory = Callable[..., ServoArm]
IN_BOX_TOL_M = 1e-9


def _in_box(p: np.ndarray) -> bool:
    return bool(np.all(p >= np.asarray(BOX.min_m) - IN_BOX_TOL_M) and np.all(p <= np.asarray(BOX.max_m) + IN_BOX_TOL_M))


def test_start_publishes_state_and_settles_on_a_point_target(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    s0 = arm.state()
    assert s0.safety is SafetyStatus.NORMAL and s0.joints_rad is not None
    goal = offset(s0.T_base_tcp, [0.10, -0.10, 0.05])
    sent = arm.move(Motion(goal, stamp_s=time.monotonic()))
    assert np.allclose(sent, goal)
    assert wait_until(lambda: not arm.state().settled, 0.5)
    assert wait_until(lambda: arm.state().settled, 3.0)
    st = arm.state()
    assert np.linalg.norm(st.T_base_tcp[:3, 3] - goal[:3, 3]) < 1e-3
    assert np.allclose(st.T_base_tcp[:3, :3], goal[:3, :3], atol=1e-3)
    stats = arm.stats()
    assert stats["rate_hz"] == 125.0 and stats["cycles"] > 50
    for key in ("period_p50_ms", "period_p99_ms", "period_max_ms", "overruns", "ruckig_p99_us"):
        assert key in stats


def test_rotation_target_is_reached(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    T = arm.state().T_base_tcp.copy()
    c, s = np.cos(0.6), np.sin(0.6)
    T[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    arm.move(Motion(T, stamp_s=time.monotonic()))
    assert wait_until(lambda: arm.state().settled and np.allclose(arm.state().T_base_tcp, T, atol=1e-3), 3.0)


def test_tracks_a_target_moving_at_0_3_mps_and_stays_in_the_box(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    T0 = arm.state().T_base_tcp.copy()
    v = np.array([0.0, 0.3, 0.0])
    t0 = time.monotonic()
    lags, states = [], []
    # Runs past the box's y limit (0.5 m) so the last part checks the wall as well.
    while (now := time.monotonic()) - t0 < 1.8:
        target = offset(T0, list(v * (now - t0)))
        sent = arm.move(Motion(target, stamp_s=now, v_base_mps=v, tracking=True))
        st = arm.state()
        states.append(st)
        if 0.6 < now - t0 < 1.2:  # past the start-up transient, before the wall
            lags.append(np.linalg.norm(st.T_base_tcp[:3, 3] - target[:3, 3]))
        assert _in_box(sent[:3, 3])
        time.sleep(1 / 30)
    assert max(lags) < 0.01  # 1 cm: about one 125 Hz cycle at 0.3 m/s plus extrapolation error
    assert all(_in_box(s.T_base_cmd[:3, 3]) and _in_box(s.T_base_tcp[:3, 3]) for s in states)
    assert max(s.tcp_speed_mps for s in states) < 0.6 * 1.02
    assert states[-1].T_base_tcp[1, 3] == pytest.approx(BOX.max_m[1], abs=0.01)
    kinds = {e.kind for e in arm.drain_events()}
    assert "workspace_clamp" in kinds


def test_setpoint_outside_the_box_is_clamped_and_reported_once(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    T = offset(arm.state().T_base_tcp, [0.0, 0.0, 0.0])
    T[:3, 3] = [0.9, 0.0, -0.2]
    sent = arm.move(Motion(T, stamp_s=time.monotonic()))
    assert sent[:3, 3] == pytest.approx([BOX.max_m[0], 0.0, BOX.min_m[2]])
    for _ in range(20):
        arm.move(Motion(T, stamp_s=time.monotonic()))
    events = [e for e in arm.drain_events() if e.kind == "workspace_clamp"]
    assert len(events) == 1
    assert events[0].data["x"] == pytest.approx(0.9)
    assert wait_until(lambda: arm.state().settled and np.allclose(arm.state().T_base_tcp[:3, 3], sent[:3, 3], atol=1e-3), 4.0)


def test_stale_tracking_setpoint_stops_within_the_stopping_distance(arm_factory: ArmFactory) -> None:
    arm = arm_factory(safety={"setpoint_max_age_s": 0.2})
    T0 = arm.state().T_base_tcp.copy()
    v = np.array([0.0, 0.3, 0.0])
    t0 = time.monotonic()
    while (now := time.monotonic()) - t0 < 0.8:
        last = arm.move(Motion(offset(T0, list(v * (now - t0))), stamp_s=now, v_base_mps=v, tracking=True))
        last_stamp = now
        time.sleep(1 / 30)
    # No fresh setpoint from here on: the watchdog must bring the arm to rest.
    assert wait_until(lambda: arm.state().settled, 0.2 + 1.0)
    stopped_at = arm.state().T_base_tcp[:3, 3]
    # Where the setpoint had moved on to when it went stale, plus the braking distance.
    stale_point = last[:3, 3] + v * 0.2
    lim = stopping_distance_m(0.3, 1.5, 15.0) + 0.3 * 2 / 125  # two cycles of reaction
    assert np.linalg.norm(stopped_at - stale_point) <= lim
    assert time.monotonic() - last_stamp < 1.5
    watchdog = [e for e in arm.drain_events() if e.kind == "watchdog_stop"]
    assert len(watchdog) == 1
    # A fresh setpoint resumes motion.
    goal = offset(arm.state().T_base_tcp, [0.0, -0.05, 0.0])
    arm.move(Motion(goal, stamp_s=time.monotonic(), tracking=True))
    assert wait_until(lambda: np.linalg.norm(arm.state().T_base_tcp[:3, 3] - goal[:3, 3]) < 1e-3, 1.0)


def _approach_hand(arm: ServoArm, *, hand_dy_m: float, near_hand_ok: bool, duration_s: float,
                   tracking: bool = False) -> list[tuple[float, float, float]]:
    """Aim 5 mm short of a hand point ``hand_dy_m`` ahead; log (distance, speed, factor).
    ``tracking`` with ``near_hand_ok``: the grasp approach's motion (planned in the goal's frame,
    whose approach axis, base x here, lies across the way to the hand)."""
    T0 = arm.state().T_base_tcp.copy()
    hand = T0[:3, 3] + np.array([0.0, hand_dy_m, 0.0])
    arm.set_hand_points(np.array([hand, hand + [0.0, 0.0, 0.05]]), time.monotonic())
    goal = offset(T0, [0.0, hand_dy_m - 0.005, 0.0])
    t0 = time.monotonic()
    log = []
    while time.monotonic() - t0 < duration_s:
        arm.move(Motion(goal, stamp_s=time.monotonic(), near_hand_ok=near_hand_ok, tracking=tracking))
        st = arm.state()
        log.append((float(np.linalg.norm(st.T_base_tcp[:3, 3] - hand)), st.tcp_speed_mps, st.speed_factor))
        time.sleep(0.005)
    return log


SPEED_TOL_MPS = 0.01  # one cycle of measured-speed quantisation
# The hand zone these tests measure against (pinned, so a change of the defaults keeps them meaningful).
ZONE = dict(hand_slow_zone_m=0.2, hand_slow_speed_mps=0.15, hand_stop_m=0.03, near_hand_speed_mps=0.02)


def test_speed_is_capped_near_the_hand(arm_factory: ArmFactory) -> None:
    arm = arm_factory(safety=ZONE)
    log = _approach_hand(arm, hand_dy_m=0.25, near_hand_ok=False, duration_s=2.0)
    assert max(s for _, s, _ in log) > 0.2  # it did move fast outside the zone
    for d, speed, _f in log:
        if d < 0.2:
            assert speed <= 0.15 + SPEED_TOL_MPS
        if d < 0.1:
            assert speed <= 0.15 * ((d - 0.03) / 0.17) ** 0.5 + SPEED_TOL_MPS
    assert min(d for d, _, _ in log) >= 0.03 - 0.002  # never inside hand_stop_m
    assert "hand_speed_cap" in {e.kind for e in arm.drain_events()}


def test_speed_is_zero_at_hand_stop(arm_factory: ArmFactory) -> None:
    arm = arm_factory(safety=ZONE)
    log = _approach_hand(arm, hand_dy_m=0.025, near_hand_ok=False, duration_s=0.5)
    assert max(s for _, s, _ in log) < 1e-9
    assert log[-1][2] == 0.0
    assert "hand_stop" in {e.kind for e in arm.drain_events()}


def test_inside_hand_stop_the_arm_may_still_retreat(arm_factory: ArmFactory) -> None:
    arm = arm_factory(safety=ZONE)
    T0 = arm.state().T_base_tcp.copy()
    hand = T0[:3, 3] + np.array([0.0, 0.02, 0.0])  # a hand steps to 2 cm of the TCP
    arm.set_hand_points(hand[None, :], time.monotonic())
    # A setpoint beyond the hand: the arm stays where it is.
    arm.move(Motion(offset(T0, [0.0, 0.10, 0.0]), stamp_s=time.monotonic()))
    time.sleep(0.3)
    assert np.linalg.norm(arm.state().T_base_tcp[:3, 3] - T0[:3, 3]) < 1e-6
    # A setpoint away from the hand: the arm backs off, no faster than the zone's speed.
    away = offset(T0, [0.0, -0.10, 0.0])
    speeds = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        arm.move(Motion(away, stamp_s=time.monotonic()))
        speeds.append(arm.state().tcp_speed_mps)
        time.sleep(0.005)
    d = float(np.linalg.norm(arm.state().T_base_tcp[:3, 3] - hand))
    assert d > 0.08
    assert max(speeds) <= 0.15 + SPEED_TOL_MPS
    assert "hand_retreat" in {e.kind for e in arm.drain_events()}


@pytest.mark.parametrize("tracking", [False, True])
def test_near_hand_ok_lets_the_grasp_pose_creep_in(arm_factory: ArmFactory, tracking: bool) -> None:
    arm = arm_factory(safety=ZONE)
    log = _approach_hand(arm, hand_dy_m=0.05, near_hand_ok=True, duration_s=2.5, tracking=tracking)
    inside = [(d, s) for d, s, _ in log if d < 0.03]
    assert inside, "the grasp pose must be reachable inside hand_stop_m"
    assert max(s for _, s in inside) <= 0.02 + SPEED_TOL_MPS
    assert min(d for d, _ in inside) < 0.01


def test_the_grasp_approach_keeps_the_zones_braking_curve(arm_factory: ArmFactory) -> None:
    """The grasp approach's motion (tracked, near_hand_ok: planned in the grasp's frame with the way
    off its approach axis weighted) from 25 cm off a hand: the same speed bounds as any motion."""
    arm = arm_factory(safety=ZONE)
    log = _approach_hand(arm, hand_dy_m=0.25, near_hand_ok=True, duration_s=3.0, tracking=True)
    assert max(s for _, s, _ in log) > 0.2  # it did move fast outside the zone
    for d, speed, _f in log:
        if d < 0.2:
            assert speed <= 0.15 + SPEED_TOL_MPS
        if 0.03 <= d < 0.1:  # the braking curve, or the creep speed a grasp pose keeps (near_hand_ok)
            assert speed <= max(0.15 * ((d - 0.03) / 0.17) ** 0.5, 0.02) + SPEED_TOL_MPS
        if d < 0.03:
            assert speed <= 0.02 + SPEED_TOL_MPS


def test_speed_factor_only_slows(arm_factory: ArmFactory) -> None:
    """The speed factor is the motion's own: above 1 it counts as 1, below it slows that motion."""
    arm = arm_factory()
    T0 = arm.state().T_base_tcp.copy()

    def peak_speed(goal: np.ndarray, factor: float) -> float:
        arm.move(Motion(goal, stamp_s=time.monotonic(), speed_factor=factor))
        peak = 0.0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            peak = max(peak, arm.state().tcp_speed_mps)
            time.sleep(0.004)
        return peak

    fast = peak_speed(offset(T0, [0.0, 0.3, 0.0]), 3.0)
    assert 0.5 < fast <= 0.6 * 1.02
    slow = peak_speed(T0, 0.25)
    assert slow <= 0.15 * 1.02 and slow > 0.1
    assert arm.state().speed_factor == pytest.approx(0.25)


def test_hold_decelerates_and_stays(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    T0 = arm.state().T_base_tcp.copy()
    arm.move(Motion(offset(T0, [0.0, 0.3, 0.0]), stamp_s=time.monotonic()))
    assert wait_until(lambda: arm.state().tcp_speed_mps > 0.4, 1.0)
    arm.hold()
    assert wait_until(lambda: arm.state().settled, 1.0)
    p = arm.state().T_base_tcp[:3, 3].copy()
    time.sleep(0.2)
    assert np.allclose(arm.state().T_base_tcp[:3, 3], p, atol=1e-6)


def test_protective_stop_is_reported_and_clears_to_hold(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    T0 = arm.state().T_base_tcp.copy()
    arm.move(Motion(offset(T0, [0.0, 0.3, 0.0]), stamp_s=time.monotonic()))
    assert wait_until(lambda: arm.state().tcp_speed_mps > 0.2, 1.0)
    arm.backend.trigger_safety(SafetyStatus.PROTECTIVE_STOP)  # type: ignore[attr-defined]
    assert wait_until(lambda: arm.state().safety is SafetyStatus.PROTECTIVE_STOP, 0.5)
    p = arm.state().T_base_tcp[:3, 3].copy()
    time.sleep(0.1)
    assert np.allclose(arm.state().T_base_tcp[:3, 3], p)  # the controller stopped it; nothing moves
    arm.backend.trigger_safety(SafetyStatus.NORMAL)  # type: ignore[attr-defined]
    assert wait_until(lambda: arm.state().safety is SafetyStatus.NORMAL and arm.state().settled, 0.5)
    time.sleep(0.1)
    assert np.allclose(arm.state().T_base_tcp[:3, 3], p)  # holds; the old setpoint is not resumed
    kinds = [e.kind for e in arm.drain_events()]
    assert "protective_stop" in kinds and "safety_cleared" in kinds


def test_emergency_stop_is_reported(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    arm.backend.trigger_safety(SafetyStatus.EMERGENCY_STOP)  # type: ignore[attr-defined]
    assert wait_until(lambda: arm.state().safety is SafetyStatus.EMERGENCY_STOP, 0.5)


def test_lost_connection_faults_and_stops_the_thread(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    arm.backend.drop_connection()  # type: ignore[attr-defined]
    assert wait_until(lambda: arm.state().safety is SafetyStatus.FAULT, 0.5)
    assert "link was dropped" in arm.state().fault
    assert arm._thread is not None
    arm._thread.join(0.5)
    assert not arm._thread.is_alive()
    arm.close()


def test_close_stops_the_arm_and_is_idempotent(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    T0 = arm.state().T_base_tcp.copy()
    arm.move(Motion(offset(T0, [0.0, 0.3, 0.0]), stamp_s=time.monotonic()))
    assert wait_until(lambda: arm.state().tcp_speed_mps > 0.4, 1.0)
    t0 = time.monotonic()
    arm.close()
    assert time.monotonic() - t0 < 1.0
    st = arm.state()
    assert st.tcp_speed_mps < 0.01  # decelerated to rest before servo stop
    assert arm._thread is not None and not arm._thread.is_alive()
    q = arm.backend.joints_rad  # type: ignore[attr-defined]
    arm.close()
    arm.close()
    assert np.allclose(arm.backend.joints_rad, q)  # type: ignore[attr-defined]
    with pytest.raises(Exception):
        arm.backend.read()


def test_non_finite_setpoint_is_rejected(arm_factory: ArmFactory) -> None:
    arm = arm_factory()
    T = arm.state().T_base_tcp.copy()
    T[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        arm.move(Motion(T, stamp_s=time.monotonic()))
    with pytest.raises(ValueError):
        arm.move(Motion(np.eye(3), stamp_s=time.monotonic()))


def test_ur5e_sim_defaults_to_500_hz() -> None:
    from tests.control.conftest import sim_arm

    arm = sim_arm(robot={"model": "ur5e", "rate_hz": None})
    assert arm.backend.period_s == pytest.approx(0.002)
    arm.close()


def test_stale_hand_points_slow_the_arm_to_the_zone_speed(arm_factory: ArmFactory) -> None:
    """Old hand points say where the hand was, not where it is: the arm goes no faster than the
    zone's speed anywhere until fresh ones come, and at full speed again once they do."""
    arm = arm_factory(safety=dict(ZONE, hand_points_max_age_s=0.2))
    T0 = arm.state().T_base_tcp.copy()
    far = T0[:3, 3] + np.array([0.0, 0.0, 0.4])  # well outside the zone and behind the move

    def peak_speed(goal: np.ndarray, fresh: bool) -> float:
        peak = 0.0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            stamp = time.monotonic() if fresh else t0 - 1.0
            arm.set_hand_points(far[None, :], stamp)
            arm.move(Motion(goal, stamp_s=time.monotonic()))
            peak = max(peak, arm.state().tcp_speed_mps)
            time.sleep(0.004)
        return peak

    stale_peak = peak_speed(offset(T0, [0.0, -0.3, 0.0]), fresh=False)
    assert 0.1 < stale_peak <= 0.15 + SPEED_TOL_MPS
    assert "hand_points_stale" in {e.kind for e in arm.drain_events()}
    fresh_peak = peak_speed(T0, fresh=True)
    assert fresh_peak > 0.4


def test_the_force_guard_stops_the_arm_within_a_cycle_of_the_table_pushing_back() -> None:
    """A guarded descent at the set-down's speed onto a stiff table: the control loop stops the
    arm within its own cycle, so the push stays near the guard's limit (the state machine's
    50 Hz check, later still on a busy machine, let it reach 30-180 N in the sim)."""
    from control.backends.sim import SimRobotBackend
    from control.config import ControlConfig, SafetyConfig

    stiffness_n_per_m = 15000.0  # about what a held cup's foot on the sim's table gives

    class TableBackend(SimRobotBackend):
        table_z_m = 0.0

        def _tcp_force(self):
            z = float(self._fk_now()[2, 3])
            return np.array([0.0, 0.0, stiffness_n_per_m * max(0.0, self.table_z_m - z)])

        def _fk_now(self):
            from control.kinematics import fk
            return fk(self._joints(), self.model, self.tcp_offset_m)

    backend = TableBackend(model="ur5", tcp_offset_m=0.174, rate_hz=125.0, start_joints_rad=[np.pi, -1.9, 1.9, -1.57, -1.57, 0.0],
                           max_joint_speed_rps=np.pi)
    arm = ServoArm(backend, ControlConfig(), SafetyConfig(workspace=BOX))
    arm.start()
    try:
        T0 = arm.state().T_base_tcp.copy()
        backend.table_z_m = float(T0[2, 3]) - 0.01  # 1 cm below the TCP
        # 0.12 m/s, the set-down's descent
        arm.move(Motion(offset(T0, [0.0, 0.0, -0.05]), stamp_s=time.monotonic(), speed_factor=0.2,
                        stop=StopCondition.force_above(5.0, 0.0)))
        assert wait_until(lambda: arm.state().stopped_by is not None, 3.0)
        assert wait_until(lambda: arm.state().tcp_speed_mps < 1e-3, 1.0)
        time.sleep(0.1)
        st = arm.state()
        pressed_m = backend.table_z_m - float(st.T_base_tcp[2, 3])
        assert st.stopped_by is not None and 5.0 <= st.stopped_by.push_n < 25.0
        assert pressed_m < 0.002, f"the arm ran {pressed_m * 1000:.1f} mm into the table"
        assert "force_guard" in {e.kind for e in arm.drain_events()}
        # Easing off: a guard that trips once the push falls below 2.5 N stops the way up while
        # the foot still rests on the table (not lifted off it).
        arm.move(Motion(offset(st.T_base_tcp, [0.0, 0.0, 0.01]), stamp_s=time.monotonic(), speed_factor=0.05,
                        stop=StopCondition.force_below(2.5, 0.0)))
        assert wait_until(lambda: arm.state().stopped_by is not None, 3.0)
        assert wait_until(lambda: arm.state().tcp_speed_mps < 1e-3, 1.0)
        time.sleep(0.1)
        st = arm.state()
        left_m = backend.table_z_m - float(st.T_base_tcp[2, 3])
        assert 0.0 <= left_m < 2.5 / stiffness_n_per_m + 0.0005, f"{left_m * 1000:.2f} mm into the table"
        # The report lasts until the next motion or hold.
        arm.hold()
        assert wait_until(lambda: arm.state().stopped_by is None, 0.5)
    finally:
        arm.close()


def test_free_space_speed_only_far_from_the_hand_and_the_arm_stops_short_of_hand_stop(arm_factory: ArmFactory) -> None:
    """A carry at the free-space top speed (1 m/s) straight at a hand: it slows along the braking
    curve, enters the zone no faster than the zone's speed and stops short of ``hand_stop_m``."""
    arm = arm_factory()  # the defaults: zone 0.12 m, 0.25 m/s at its edge, stop at 0.02 m, 1 m/s top
    T_start = offset(arm.state().T_base_tcp, [0.0, 0.0, 0.0])
    T_start[:3, 3] = [0.15, 0.45, 0.30]
    arm.move(Motion(T_start, stamp_s=time.monotonic(), free_space=True))
    assert wait_until(lambda: arm.state().settled and np.linalg.norm(arm.state().T_base_tcp[:3, 3] - T_start[:3, 3]) < 1e-3, 4.0)
    direction = np.array([0.5, -0.8, 0.0]) / np.linalg.norm([0.5, -0.8, 0.0])
    hand = T_start[:3, 3] + 0.92 * direction
    goal = offset(T_start, list(0.97 * direction))  # beyond the hand
    arm.set_hand_points(hand[None, :], time.monotonic())
    log = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        arm.move(Motion(goal, stamp_s=time.monotonic(), free_space=True))
        arm.set_hand_points(hand[None, :], time.monotonic())
        st = arm.state()
        log.append((float(np.linalg.norm(st.T_base_tcp[:3, 3] - hand)), st.tcp_speed_mps))
        time.sleep(0.004)
    assert max(s for _, s in log) > 0.75  # it did go faster than the approach's 0.6 m/s far from the hand
    assert max(s for _, s in log) <= 1.0 + SPEED_TOL_MPS
    assert all(s <= 0.25 + SPEED_TOL_MPS for d, s in log if d <= 0.12)  # into the zone no faster than its speed
    # And never inside hand_stop_m (to 0.1 mm: the last cycles' creep onto the curve's foot).
    assert min(d for d, _ in log) >= 0.02 - 1e-4
    assert log[-1][0] < 0.04 and log[-1][1] < 0.05  # crawling to a stop just short of hand_stop_m


def test_free_space_motion_from_its_top_speed_brakes_for_a_hand_at_the_braking_distance(arm_factory: ArmFactory) -> None:
    """A hand that appears ahead of a carry at full speed, just where the braking curve allows that
    speed: the arm still stops short of ``hand_stop_m``; the approach's own limit is unchanged."""
    arm = arm_factory()
    T_start = offset(arm.state().T_base_tcp, [0.0, 0.0, 0.0])
    T_start[:3, 3] = [0.15, 0.45, 0.30]
    arm.move(Motion(T_start, stamp_s=time.monotonic(), free_space=True))
    assert wait_until(lambda: arm.state().settled and np.linalg.norm(arm.state().T_base_tcp[:3, 3] - T_start[:3, 3]) < 1e-3, 4.0)
    direction = np.array([0.5, -0.8, 0.0]) / np.linalg.norm([0.5, -0.8, 0.0])
    goal = offset(T_start, list(0.90 * direction))
    arm.move(Motion(goal, stamp_s=time.monotonic(), free_space=True))
    assert wait_until(lambda: arm.state().tcp_speed_mps > 0.95, 2.0)
    p = arm.state().T_base_tcp[:3, 3]
    # The curve allows 1 m/s from zone + (1 - 0.25^2) / (2 * 1 m/s^2) = 0.59 m; the reaction
    # allowance (about 0.18 s of travel) is the arm's own margin.
    hand = p + 0.59 * direction
    dist = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        arm.set_hand_points(hand[None, :], time.monotonic())
        arm.move(Motion(goal, stamp_s=time.monotonic(), free_space=True))
        dist.append(float(np.linalg.norm(arm.state().T_base_tcp[:3, 3] - hand)))
        time.sleep(0.004)
    assert min(dist) >= 0.02 - 1e-4


def test_a_carry_away_from_the_hand_runs_faster_and_turned_back_still_stops_short_of_it(arm_factory: ArmFactory) -> None:
    """Away from a hand, outside its zone, the cap is braking at the arm's own deceleration limit,
    not the gentler one kept for motions toward it; should the motion turn back at that speed, the
    arm still enters the zone no faster than the zone's speed and stops short of ``hand_stop_m``."""
    arm = arm_factory()  # the defaults: zone 0.12 m, 0.25 m/s at its edge, stop at 0.02 m, 1 m/s top
    scfg, lim = arm._scfg, arm._ccfg.limits
    T_start = offset(arm.state().T_base_tcp, [0.0, 0.0, 0.0])
    T_start[:3, 3] = [0.30, 0.30, 0.30]  # the way out, the hand and the way back all in the box
    arm.move(Motion(T_start, stamp_s=time.monotonic(), free_space=True))
    assert wait_until(lambda: arm.state().settled and np.linalg.norm(arm.state().T_base_tcp[:3, 3] - T_start[:3, 3]) < 1e-3, 4.0)
    direction = np.array([0.5, -0.8, 0.0]) / np.linalg.norm([0.5, -0.8, 0.0])
    hand = T_start[:3, 3] - 0.15 * direction  # 15 cm behind the start, outside the zone
    away = offset(T_start, list(0.70 * direction))
    log = []
    turned = False
    t0 = time.monotonic()
    while time.monotonic() - t0 < 4.0:
        arm.set_hand_points(hand[None, :], time.monotonic())
        st = arm.state()
        d = float(np.linalg.norm(st.T_base_tcp[:3, 3] - hand))
        if not turned and d >= 0.50:
            turned = True  # at speed, half a metre out: back at the hand
            t_turn = len(log)
        goal = offset(T_start, list(-0.145 * direction)) if turned else away
        arm.move(Motion(goal, stamp_s=time.monotonic(), free_space=True))
        log.append((d, st.tcp_speed_mps))
        time.sleep(0.004)
    assert turned
    def gentle(d: float) -> float:  # the cap toward a hand, even without the reaction allowance
        return hand_speed_cap_mps(d, max_speed_mps=1.0, slow_zone_m=scfg.hand_slow_zone_m,
                                  slow_speed_mps=scfg.hand_slow_speed_mps, stop_m=scfg.hand_stop_m,
                                  brake_decel_mps2=scfg.hand_brake_decel_mps2)
    # On the way out it went faster than a motion toward the hand may there (by 4 cm/s or more
    # while it still speeds up there: the speed it gains ramping its acceleration out counts too).
    assert max(s - gentle(d) for d, s in log[:t_turn] if 0.2 <= d <= 0.45) > 0.03
    assert max(s for _, s in log) <= 1.0 + SPEED_TOL_MPS
    back = log[t_turn:]
    assert all(s <= 0.25 + SPEED_TOL_MPS for d, s in back if d <= scfg.hand_slow_zone_m)
    assert min(d for d, _ in back) >= scfg.hand_stop_m - 1e-4
    assert lim.max_accel_mps2 > scfg.hand_brake_decel_mps2


def test_the_reaction_allowance_follows_the_present_acceleration(arm_factory: ArmFactory) -> None:
    """The hand zone takes off the way the arm goes before a full deceleration takes hold: the jerk
    ramp from the present acceleration (along the motion) to full deceleration, plus two cycles."""
    arm = arm_factory()
    lim = arm._ccfg.limits
    a, j, dt = lim.max_accel_mps2, lim.max_jerk_mps3, arm._dt
    v = np.array([0.1, 0.0, 0.0])
    assert arm.hand_zone.reaction_time_s(v, np.array([a, 0.0, 0.0])) == pytest.approx(2 * a / j + 2 * dt)  # speeding up
    assert arm.hand_zone.reaction_time_s(v, np.zeros(3)) == pytest.approx(a / j + 2 * dt)  # cruising at the cap
    assert arm.hand_zone.reaction_time_s(v, np.array([-a, 0.0, 0.0])) == pytest.approx(2 * dt)  # braking already
    assert arm.hand_zone.reaction_time_s(v, np.array([0.0, a, 0.0])) == pytest.approx(a / j + 2 * dt)  # sideways: none along


def _closest_to_a_hand_reaching_in(arm: ServoArm) -> float:
    """The arm tracks a target just beyond a hand that reaches toward it at 0.5 m/s for 0.5 s;
    the hand's points come at 10 Hz, each 0.08 s after it was seen (as from perception). Returns
    the smallest distance (m) between the TCP and where the hand really was."""
    T_start = offset(arm.state().T_base_tcp, [0.0, 0.0, 0.0])
    T_start[:3, 3] = [0.15, 0.05, 0.30]
    arm.move(Motion(T_start, stamp_s=time.monotonic(), free_space=True))
    assert wait_until(lambda: arm.state().settled and np.linalg.norm(arm.state().T_base_tcp[:3, 3] - T_start[:3, 3]) < 1e-3, 4.0)
    direction = np.array([1.0, 0.0, 0.0])
    start_m, speed_mps, reach_s, latency_s = 0.45, 0.5, 0.5, 0.08

    def hand_at(t: float) -> np.ndarray:
        return T_start[:3, 3] + (start_m - speed_mps * min(max(t, 0.0), reach_s)) * direction

    gaps = []
    t0 = time.monotonic()
    sent_for = -1
    while (now := time.monotonic()) - t0 < 2.0:
        k = int((now - t0 - latency_s) / 0.1)  # the newest observation delivered by now
        if k >= 0 and k != sent_for:
            sent_for = k
            arm.set_hand_points(hand_at(0.1 * k)[None, :], t0 + 0.1 * k)
            goal = offset(T_start, list(hand_at(0.1 * k) - T_start[:3, 3] + 0.03 * direction))
        if k >= 0:
            arm.move(Motion(goal, stamp_s=time.monotonic(), tracking=True))
        gaps.append(float(np.linalg.norm(arm.state().T_base_tcp[:3, 3] - hand_at(time.monotonic() - t0))))
        time.sleep(0.004)
    return min(gaps)


def test_a_hand_reaching_in_toward_the_moving_arm_stays_clear_of_it(arm_factory: ArmFactory) -> None:
    """The hand's own approach counts: an arm tracking a target just past a hand that reaches in
    at 0.5 m/s, seen 0.08 s late, stays hand_stop_m from where the hand really is. Zone that
    ignores the hand's speed (``hand_max_speed_mps`` 0) lets the two close on each other."""
    stop_m = SafetyConfig().hand_stop_m
    assert _closest_to_a_hand_reaching_in(arm_factory()) >= stop_m - 1e-4  # to 0.1 mm: the creep onto the curve's foot
    assert _closest_to_a_hand_reaching_in(arm_factory(safety={"hand_max_speed_mps": 0.0})) < stop_m
