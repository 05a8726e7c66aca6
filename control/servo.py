"""The control thread: Ruckig online trajectory toward the latest Cartesian setpoint, at the
controller's rate, with the safety envelope applied every cycle.

Trajectory state (6 DoF): the TCP position in the base frame (3) and a rotation vector (3). The
rotation DoFs are re-based on the current commanded orientation every cycle: their position is 0,
their target the rotation-vector error to the target orientation, and the step Ruckig takes is
composed onto the commanded orientation. Velocities and accelerations carry over unchanged, so the
profile stays smooth while the error is recomputed from the true orientation each cycle.

Threads: ``set_target``, ``set_hand_points``, ``hold``, ``state``, ``drain_events`` and ``stats``
run on the caller's thread and only take a short lock; the robot is touched only by the thread
named ``control`` (and by ``close`` once that thread has ended).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import ruckig
from numpy.typing import NDArray

from control.backends.base import RobotBackend, RobotSample
from control.config import ControlConfig, SafetyConfig
from core.errors import HardwareError
from control.interface import Arm, ArmState, SafetyEvent, SafetyStatus
from control.rotations import matrix_from_rotvec, orthonormalize, rotvec_from_matrix
from control.safety import (
    EventLog,
    axis_limits,
    clamp_to_box,
    combine_speed_factors,
    hand_speed_cap_mps,
    nearest_distance_m,
    tracking_axis_limits,
)
from control.timing import CycleStats
from core.geometry import rotation_angle
from core.types import Mat4, Points

logger = logging.getLogger(__name__)

# Below this Cartesian cap (m/s) the arm is stopped rather than crawled toward the target.
MIN_CAP_MPS = 1e-4
# A moving target's velocity is scaled to at most this fraction of the speed cap: the trajectory
# needs a reserve above the target's speed to catch up, and Ruckig rejects one at the limit.
TARGET_VELOCITY_FRACTION = 0.95
# A target slower than this (m/s) is treated as still (point-to-point limits along the line).
MOVING_TARGET_MPS = 1e-3
# Nearer than this to a still target the direction of the remaining move is left as it was.
DIRECTION_MIN_M = 0.002
# start() waits this long for the control thread to run its first cycle.
FIRST_CYCLE_TIMEOUT_S = 5.0
# Retreat from the hand: the first this-many metres of the way to the setpoint are checked, and the
# move counts as a retreat when they open the distance to the hand by at least RETREAT_MIN_GAIN of
# their length (a move that slides along the hand gains nothing and stays capped).
RETREAT_PROBE_M = 0.05
RETREAT_MIN_GAIN = 0.5


def _require_setpoint(sp: "_Setpoint | None") -> None:
    """Narrow the type for the checker; unreachable at run time (the caller brakes without one)."""
    if sp is None:
        raise RuntimeError("internal error: no setpoint while not braking")


@dataclass(frozen=True)
class _Setpoint:
    p_m: NDArray[np.float64]
    R: NDArray[np.float64]
    v_mps: NDArray[np.float64] | None
    stamp_s: float
    tracking: bool
    near_hand_ok: bool
    seq: int
    free_space: bool = False


@dataclass(frozen=True)
class _HandPoints:
    points_base: Points
    stamp_s: float


class ServoArm(Arm):
    """The arm behind the state machine: a fixed-rate control thread over a ``RobotBackend``."""

    def __init__(
        self,
        backend: RobotBackend,
        control_cfg: ControlConfig,
        safety_cfg: SafetyConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        servo_reject_limit: int = 25,
    ) -> None:
        """``clock`` stamps states and events and ages setpoints (the clock of ``stamp_s``);
        ``servo_reject_limit`` consecutive rejected servo commands count as a lost link."""
        if servo_reject_limit < 1:
            raise ValueError(f"servo_reject_limit must be at least 1, got {servo_reject_limit}")
        self.backend = backend
        self._servo_reject_limit = servo_reject_limit
        self._ccfg = control_cfg
        self._scfg = safety_cfg
        self._clock = clock
        lim = control_cfg.limits
        # Motions toward a person (the default) and motions in free space (the carry, the way
        # home) have their own top speed; the envelope caps both, and the brake starts from either.
        self._cap_lin_mps = min(lim.max_speed_mps, safety_cfg.max_tcp_speed_mps)
        self._cap_free_mps = min(lim.free_space_speed_mps, safety_cfg.max_tcp_speed_mps)
        self._cap_env_mps = max(self._cap_lin_mps, self._cap_free_mps)
        self._cap_ang_rps = lim.max_angular_speed_rps
        self._box_lo = np.asarray(safety_cfg.workspace.min_m, dtype=np.float64)
        self._box_hi = np.asarray(safety_cfg.workspace.max_m, dtype=np.float64)

        self._lock = threading.Lock()
        self._setpoint: _Setpoint | None = None
        self._seq = 0
        self._hand: _HandPoints | None = None
        self._app_factor = 1.0
        # The force guard: (limit N, tare N) while armed; the change that tripped it, once it has.
        self._guard: tuple[float, float, bool] | None = None  # limit N, tare N, trip below the limit
        self._guard_tripped_n: float | None = None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._close_lock = threading.Lock()
        self._closed = False
        self._started = False
        self._old_switch_interval: float | None = None
        self._events = EventLog(control_cfg.event_repeat_s, clock)
        self._state: ArmState | None = None
        # The servo period is known once the backend is connected (ur-rtde may read it from the
        # controller's version), so the trajectory generator is built in start().
        self._dt = backend.period_s
        self._stats = CycleStats(self._dt, window=control_cfg.stats_window, overrun_factor=control_cfg.overrun_factor)
        self._inp = ruckig.InputParameter(6)
        self._out = ruckig.OutputParameter(6)
        self._otg = ruckig.Ruckig(6, self._dt)
        self._inp.max_acceleration = [lim.max_accel_mps2] * 3 + [lim.max_angular_accel_rps2] * 3
        self._inp.max_jerk = [lim.max_jerk_mps3] * 3 + [lim.max_angular_jerk_rps3] * 3
        self._inp.max_velocity = [self._cap_lin_mps] * 3 + [self._cap_ang_rps] * 3
        # Commanded pose (after the envelope) and loop bookkeeping; only the control thread writes.
        self._p_cmd = np.zeros(3)
        self._v_cmd = np.zeros(6)  # linear (m/s) and angular (rad/s, base frame) velocity
        self._a_cmd = np.zeros(6)
        self._R_cmd = np.eye(3)
        self._safety = SafetyStatus.NORMAL
        self._fault = ""
        self._last_sample: RobotSample | None = None
        self._rejects = 0
        self._watchdog_seq = -1
        self._track_err_since: float | None = None
        self._last_dir: NDArray[np.float64] | None = None

    # -- Arm API -------------------------------------------------------------------------------
    def start(self) -> None:
        """Connect, read the first state and start the control thread.

        Blocks for the backend's connection time-out at most (``robot.connect_timeout_s``) plus
        one cycle. Raises ``HardwareError`` when the robot cannot be reached or is stopped.
        """
        if self._started:
            raise RuntimeError("ServoArm.start() was already called")
        self._started = True
        self.backend.connect()
        if self.backend.period_s != self._dt:
            self._dt = self.backend.period_s
            self._otg = ruckig.Ruckig(6, self._dt)
            self._stats = CycleStats(self._dt, window=self._ccfg.stats_window, overrun_factor=self._ccfg.overrun_factor)
        try:
            sample = self.backend.read()
        except HardwareError:
            self.backend.disconnect()
            raise
        self._reset_trajectory(sample)
        self._safety = sample.safety
        self._publish(sample, speed_mps=0.0, settled=True, factor=1.0)
        if self._ccfg.gil_switch_interval_s is not None:
            self._old_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(self._ccfg.gil_switch_interval_s)
        self._thread = threading.Thread(target=self._run, name="control", daemon=True)
        self._thread.start()
        logger.info("%s: control thread running at %.0f Hz", self.backend.name, 1.0 / self._dt)

    def set_target(
        self,
        T_base_tcp: Mat4,
        *,
        stamp_s: float,
        v_base_mps: NDArray[np.float64] | None = None,
        tracking: bool = False,
        near_hand_ok: bool = False,
        free_space: bool = False,
    ) -> Mat4:
        T = np.asarray(T_base_tcp, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"set_target needs a finite 4x4 pose, got shape {T.shape}")
        if not math.isfinite(stamp_s):
            raise ValueError(f"stamp_s must be finite, got {stamp_s}")
        v: NDArray[np.float64] | None = None
        if v_base_mps is not None:
            v = np.asarray(v_base_mps, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"v_base_mps must be finite, got {v}")
        # Re-orthonormalise: perception's rotations carry rounding, the trajectory must not.
        R = orthonormalize(T[:3, :3])
        p, clamped = clamp_to_box(T[:3, 3], self._box_lo, self._box_hi)
        if np.any(clamped):
            if self._events.add(
                "workspace_clamp",
                f"setpoint {np.round(T[:3, 3], 3).tolist()} outside the workspace box, clamped to {np.round(p, 3).tolist()}",
                {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3]), "dist_m": float(np.linalg.norm(T[:3, 3] - p))},
            ):
                logger.warning("setpoint %s clamped into the workspace box to %s", np.round(T[:3, 3], 3), np.round(p, 3))
        with self._lock:
            self._seq += 1
            self._setpoint = _Setpoint(p, R, v, float(stamp_s), tracking, near_hand_ok, self._seq,
                                       free_space=free_space and not tracking)
        sent = np.eye(4)
        sent[:3, :3] = R
        sent[:3, 3] = p
        return sent

    def set_hand_points(self, points_base: Points | None, stamp_s: float) -> None:
        with self._lock:
            if points_base is None or len(points_base) == 0:
                self._hand = None
            else:
                pts = np.array(points_base, dtype=np.float64).reshape(-1, 3)
                self._hand = _HandPoints(pts[np.all(np.isfinite(pts), axis=1)], float(stamp_s))

    def set_speed_factor(self, factor: float) -> float:
        """The application's speed factor (0..1); it multiplies the envelope's own caps, so it can
        only slow the arm. Values above 1 count as 1. Returns the factor in effect."""
        f = combine_speed_factors(float(factor))
        with self._lock:
            self._app_factor = f
        return f

    def hold(self) -> None:
        with self._lock:
            self._setpoint = None

    def set_force_guard(self, limit_n: float | None, tare_n: float = 0.0, *, below: bool = False) -> bool:
        if limit_n is not None and not (math.isfinite(limit_n) and limit_n > 0 and math.isfinite(tare_n)):
            raise ValueError(f"set_force_guard needs a positive finite limit and a finite tare, got {limit_n}, {tare_n}")
        with self._lock:
            self._guard = None if limit_n is None else (float(limit_n), float(tare_n), bool(below))
            self._guard_tripped_n = None
        return True

    def _check_force_guard(self, sample: RobotSample) -> None:
        """In the control thread, before the setpoint is read: a tripped guard stops the arm at
        the measured pose this cycle. A deceleration within the motion limits would run on for
        several millimetres (about 6 mm from 0.12 m/s), pressing a set-down object into the table
        with tens of newtons; the 50 Hz state machine noticing it even later made that 30-180 N
        (measured in the sim), enough to tip a bottle over as the fingers opened."""
        guard = self._guard
        force = sample.tcp_force_base_n
        if guard is None or force is None:
            return
        push_n = abs(float(force[2]) - guard[1])
        if (push_n >= guard[0]) == guard[2]:
            return
        with self._lock:
            if self._guard is None:
                return
            self._guard = None
            self._guard_tripped_n = push_n
            self._setpoint = None
        self._reset_trajectory(sample)
        self._events.add("force_guard", f"the TCP force changed by {push_n:.1f} N (guard {guard[0]:.1f} N): the arm stops",
                         {"push_n": push_n, "limit_n": guard[0]}, always=True)

    def state(self) -> ArmState:
        s = self._state
        if s is None:
            raise RuntimeError("ServoArm.state() called before start()")
        return s

    def drain_events(self) -> list[SafetyEvent]:
        return self._events.drain()

    def stats(self) -> dict[str, float]:
        out = self._stats.summary()
        out["servo_rejects"] = float(self._rejects)
        return out

    def close(self) -> None:
        """Decelerate to a stop (at most ``control.stop_timeout_s``), servo stop, disconnect."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._closing.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(self._ccfg.stop_timeout_s + 1.0)
            if th.is_alive():
                logger.error("%s: control thread did not stop within %.1f s", self.backend.name, self._ccfg.stop_timeout_s + 1.0)
        try:
            self.backend.servo_stop()
        except Exception:  # close must never raise; the backend's own errors are logged there
            logger.exception("%s: servo stop failed during close", self.backend.name)
        try:
            self.backend.disconnect()
        except Exception:
            logger.exception("%s: disconnect failed during close", self.backend.name)
        if self._old_switch_interval is not None:
            sys.setswitchinterval(self._old_switch_interval)
            self._old_switch_interval = None

    # -- control thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        self._set_realtime_priority()
        try:
            self._loop()
        except HardwareError as exc:
            self._enter_fault(str(exc))
        except Exception as exc:  # a bug must still stop the arm and reach the operator
            logger.exception("control thread crashed")
            self._enter_fault(f"The control thread failed ({exc!r}) and stopped the arm: restart, and report this with the run log.")

    def _set_realtime_priority(self) -> None:
        prio = self._ccfg.realtime_priority
        if prio <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            logger.info("control thread runs SCHED_FIFO priority %d", prio)
        except (OSError, AttributeError) as exc:
            logger.warning("control thread keeps normal priority (SCHED_FIFO %d refused: %s)", prio, exc)

    def _enter_fault(self, message: str) -> None:
        logger.error("%s: %s", self.backend.name, message)
        try:
            self.backend.servo_stop()
        except Exception:
            logger.exception("servo stop after a fault failed")
        self._safety = SafetyStatus.FAULT
        self._fault = message
        self._events.add("fault", message, always=True)
        prev = self._state
        if prev is not None:
            self._state = ArmState(
                t_s=self._clock(),
                T_base_tcp=prev.T_base_tcp,
                T_base_cmd=prev.T_base_cmd,
                tcp_speed_mps=0.0,
                settled=False,
                safety=SafetyStatus.FAULT,
                fault=message,
                speed_factor=0.0,
                joints_rad=prev.joints_rad,
                tcp_force_base_n=prev.tcp_force_base_n,
            )

    def _loop(self) -> None:
        last_start: float | None = None
        stop_deadline: float | None = None
        while True:
            t0 = time.perf_counter()
            self.backend.begin_cycle()
            sample = self.backend.read()
            for ev in self.backend.drain_events():
                self._events.add(ev.kind, ev.detail, ev.data)
            closing = self._closing.is_set()
            if closing and stop_deadline is None:
                stop_deadline = t0 + self._ccfg.stop_timeout_s
            ruckig_us = 0.0
            if sample.safety is not SafetyStatus.NORMAL:
                self._on_safety_stop(sample)
                if closing:
                    return
            else:
                if self._safety is not SafetyStatus.NORMAL:
                    self._on_safety_cleared(sample)
                stopped, ruckig_us = self._cycle(sample, closing)
                if closing and (stopped or t0 >= stop_deadline):  # type: ignore[operator]
                    self.backend.servo_stop()
                    return
            work_s = time.perf_counter() - t0
            self._stats.add(None if last_start is None else t0 - last_start, work_s, ruckig_us)
            last_start = t0
            self.backend.end_cycle()

    def _on_safety_stop(self, sample: RobotSample) -> None:
        if self._safety is SafetyStatus.NORMAL or self._safety is not sample.safety:
            detail = sample.safety_detail or f"The robot reports {sample.safety.value}."
            logger.error("%s: %s", self.backend.name, detail)
            self._events.add(sample.safety.value, detail, always=True)
            # The robot-side script would resume the last servo target once the stop clears.
            self.backend.servo_stop()
            with self._lock:
                self._setpoint = None
        self._safety = sample.safety
        if sample.safety is SafetyStatus.FAULT:
            raise HardwareError(sample.safety_detail or "The robot controller reports a fault: clear it on the pendant and restart.")
        self._reset_trajectory(sample)
        self._publish(sample, speed_mps=self._measured_speed(sample)[0], settled=False, factor=0.0)
        self._last_sample = sample

    def _on_safety_cleared(self, sample: RobotSample) -> None:
        logger.info("%s: safety stop cleared; holding at the measured pose", self.backend.name)
        self.backend.recover()
        self._events.add("safety_cleared", "the robot left its safety stop; the arm holds until a new setpoint", always=True)
        self._safety = SafetyStatus.NORMAL
        with self._lock:
            self._setpoint = None
        self._reset_trajectory(sample)

    def _reset_trajectory(self, sample: RobotSample) -> None:
        """Restart the trajectory at the measured pose, at rest."""
        self._p_cmd = sample.T_base_tcp[:3, 3].copy()
        self._R_cmd = sample.T_base_tcp[:3, :3].copy()
        self._v_cmd = np.zeros(6)
        self._a_cmd = np.zeros(6)
        self._track_err_since = None

    @staticmethod
    def _is_retreat(p_cmd: NDArray[np.float64], p_target: NDArray[np.float64], d_now_m: float, hand_points: Points) -> bool:
        """Whether the way to ``p_target`` starts by opening the distance to the hand."""
        to_go = p_target - p_cmd
        n = float(np.linalg.norm(to_go))
        if n < DIRECTION_MIN_M:
            return False
        step = to_go / n * min(n, RETREAT_PROBE_M)
        for frac in (0.5, 1.0):  # both halves of the probe must gain distance
            if nearest_distance_m(p_cmd + frac * step, hand_points) < d_now_m + RETREAT_MIN_GAIN * frac * float(np.linalg.norm(step)):
                return False
        return True

    def _measured_speed(self, sample: RobotSample) -> tuple[float, float]:
        prev = self._last_sample
        if prev is None:
            return 0.0, 0.0
        ang = rotation_angle(prev.T_base_tcp[:3, :3], sample.T_base_tcp[:3, :3]) / self._dt
        if sample.tcp_speed_mps is not None:
            return sample.tcp_speed_mps, ang
        lin = float(np.linalg.norm(sample.T_base_tcp[:3, 3] - prev.T_base_tcp[:3, 3])) / self._dt
        return lin, ang

    def _cycle(self, sample: RobotSample, closing: bool) -> tuple[bool, float]:
        """One normal cycle. Returns (at rest with the trajectory finished, Ruckig time in us)."""
        now = self._clock()
        self._check_force_guard(sample)
        with self._lock:
            sp = self._setpoint
            hand = self._hand
            app_factor = self._app_factor
        inp = self._inp
        v_cmd = self._v_cmd[:3]
        p_cmd = self._p_cmd

        # Hand zone: distance from the commanded TCP, less the way it goes before a deceleration
        # can start (_reaction_time_s: the jerk ramp from the present acceleration plus two
        # cycles); outside the zone the cap is the speed that can still brake to the zone's speed
        # at its edge. The motion's own top speed (free space or toward a person) is the ceiling.
        near_ok = sp.near_hand_ok if sp is not None else False
        top_mps = self._cap_free_mps if sp is not None and sp.free_space else self._cap_lin_mps
        hand_cap = top_mps
        if hand is not None:
            stale = now - hand.stamp_s > self._scfg.hand_points_max_age_s
            d = nearest_distance_m(p_cmd, hand.points_base)
            d_eff = d - float(np.linalg.norm(v_cmd)) * self._reaction_time_s(v_cmd, self._a_cmd[:3])
            hand_cap = hand_speed_cap_mps(
                d_eff,
                max_speed_mps=top_mps,
                slow_zone_m=self._scfg.hand_slow_zone_m,
                slow_speed_mps=self._scfg.hand_slow_speed_mps,
                stop_m=self._scfg.hand_stop_m,
                near_hand_ok=near_ok,
                near_hand_speed_mps=self._scfg.near_hand_speed_mps,
                brake_decel_mps2=self._scfg.hand_brake_decel_mps2,
            )
            if sp is not None and hand_cap < self._scfg.hand_slow_speed_mps and self._is_retreat(p_cmd, sp.p_m, d, hand.points_base):
                # Moving away from the hand is always allowed at the zone's speed: a person who
                # steps into the arm must never pin it in place next to their hand.
                hand_cap = min(self._scfg.hand_slow_speed_mps, top_mps)
                self._events.add("hand_retreat", f"retreating from the hand at up to {hand_cap:.3f} m/s, {d:.3f} m from it",
                                 {"cap_mps": hand_cap, "distance_m": d})
            if stale:
                # Old points say where the hand was, not where it is: it may have followed the
                # arm. Nowhere faster than the zone's speed until the hand is seen again (the
                # braking curve near the old points still applies).
                hand_cap = min(hand_cap, self._scfg.hand_slow_speed_mps)
                self._events.add(
                    "hand_points_stale",
                    f"hand points are {now - hand.stamp_s:.2f} s old; the arm moves at most at the hand zone's "
                    f"speed ({self._scfg.hand_slow_speed_mps:.2f} m/s) until the hand is seen again",
                    {"age_s": now - hand.stamp_s, "cap_mps": hand_cap},
                )
            elif hand_cap < top_mps:
                self._events.add("hand_speed_cap", f"TCP speed capped to {hand_cap:.3f} m/s, {d:.3f} m from the hand", {"cap_mps": hand_cap, "distance_m": d})
        factor = combine_speed_factors(app_factor, hand_cap / top_mps)
        cap_lin = top_mps * factor
        cap_ang = self._cap_ang_rps * factor

        brake = closing or sp is None
        if not brake and sp is not None and sp.tracking and now - sp.stamp_s > self._scfg.setpoint_max_age_s:
            brake = True
            if self._watchdog_seq != sp.seq:
                self._watchdog_seq = sp.seq
                age = now - sp.stamp_s
                self._events.add("watchdog_stop", f"tracking setpoint is {age:.3f} s old (max {self._scfg.setpoint_max_age_s} s); decelerating to a stop", {"age_s": age}, always=True)
                logger.warning("watchdog: setpoint %.3f s old, stopping", age)
        if cap_lin < MIN_CAP_MPS and not brake:
            brake = True
            self._events.add("hand_stop", "within hand_stop_m of the hand: the arm stops", {"factor": factor})

        # Ruckig plans in a frame that moves with the target (constant velocity v_ref from p_ref):
        # aiming at the target's present position would always arrive where it was, not where it
        # is, and the lag would shrink only slowly. Rotations are re-based on the commanded
        # orientation (position 0, target = the rotation-vector error).
        if brake:
            p_ref, v_ref = p_cmd, np.zeros(3)
            self._brake_input()
        else:
            _require_setpoint(sp)
            p_ref, v_ref = self._target_now(sp, now)
            rot_err = rotvec_from_matrix(sp.R @ self._R_cmd.T)
            ang_lim = axis_limits(rot_err, cap_ang)
            speed_ref = float(np.linalg.norm(v_ref))
            if speed_ref < MOVING_TARGET_MPS:
                # A still target: limits along the straight line to it, so it moves at the cap.
                # Close to it the direction is noise; keep the last limits (scaled to the cap).
                v_ref = np.zeros(3)
                to_go = p_ref - p_cmd
                if float(np.linalg.norm(to_go)) > DIRECTION_MIN_M or self._last_dir is None:
                    self._last_dir = to_go
                lin_lim = np.asarray(axis_limits(self._last_dir, cap_lin))
            else:
                self._last_dir = None
                if speed_ref > TARGET_VELOCITY_FRACTION * cap_lin:
                    # Faster than the arm may go: follow at the cap and fall behind, never speed up.
                    v_ref = v_ref * (TARGET_VELOCITY_FRACTION * cap_lin / speed_ref)
                lin_lim = np.asarray(tracking_axis_limits(v_ref, cap_lin))
            inp.control_interface = ruckig.ControlInterface.Position
            inp.max_velocity = [*(lin_lim - v_ref).tolist(), *ang_lim]
            inp.min_velocity = [*(-lin_lim - v_ref).tolist(), *(-a for a in ang_lim)]
            inp.current_position = [*(p_cmd - p_ref).tolist(), 0.0, 0.0, 0.0]
            inp.current_velocity = [*(v_cmd - v_ref).tolist(), *self._v_cmd[3:].tolist()]
            inp.current_acceleration = self._a_cmd.tolist()
            inp.target_position = [0.0, 0.0, 0.0, *rot_err.tolist()]
            inp.target_velocity = [0.0] * 6
            inp.target_acceleration = [0.0] * 6

        result, ruckig_us = self._update()
        if result is None:
            self._events.add("trajectory_error", "the trajectory generator found no profile; braking")
            p_ref, v_ref = p_cmd, np.zeros(3)
            self._brake_input()
            result, more_us = self._update()
            ruckig_us += more_us
            if result is None:
                raise HardwareError("The trajectory generator failed and the arm was stopped: restart, and report this with the run log.")
        out = self._out
        new_pos = out.new_position
        p_new = p_ref + v_ref * self._dt + np.asarray(new_pos[:3])
        vel = np.asarray(out.new_velocity)
        vel[:3] += v_ref
        acc = np.asarray(out.new_acceleration)
        self._R_cmd = matrix_from_rotvec(new_pos[3:]) @ self._R_cmd
        # Last line of defence: the target is inside the box, but a moving target can carry the
        # profile past it. Stop the offending axes at the wall. An arm that starts outside the box
        # may only move inward (clamping it onto the wall in one cycle would be a jump).
        p_sent, clamped = clamp_to_box(p_new, np.minimum(self._box_lo, p_cmd), np.maximum(self._box_hi, p_cmd))
        if np.any(clamped):
            vel[:3][clamped] = 0.0
            acc[:3][clamped] = 0.0
            self._events.add("command_clamp", f"commanded TCP {np.round(p_new, 3).tolist()} held at the workspace box", {"dist_m": float(np.linalg.norm(p_new - p_sent))})
        self._p_cmd = p_sent
        self._v_cmd = vel
        self._a_cmd = acc

        T_cmd = np.eye(4)
        T_cmd[:3, :3] = self._R_cmd
        T_cmd[:3, 3] = p_sent
        if self.backend.servo(T_cmd):
            self._rejects = 0
        else:
            self._rejects += 1
            self._events.add("servo_rejected", "the controller rejected a servo command")
            if self._rejects >= self._servo_reject_limit:
                raise HardwareError(
                    f"The robot controller rejected {self._rejects} servo commands in a row: check the pendant for a "
                    "popup or a stopped program and that remote control is on, then restart."
                )

        speed, ang_speed = self._measured_speed(sample)
        self._check_tracking(sample, T_cmd, now)
        at_rest = speed < self._ccfg.settle_speed_mps and ang_speed < self._ccfg.settle_angular_speed_rps
        settled = result == ruckig.Result.Finished and at_rest
        self._publish(sample, speed_mps=speed, settled=settled, factor=factor, T_cmd=T_cmd)
        self._last_sample = sample
        return settled, ruckig_us

    def _reaction_time_s(self, v_mps: NDArray[np.float64], a_mps2: NDArray[np.float64]) -> float:
        """Time (s) before a full deceleration takes hold from the commanded motion: the jerk ramp
        from the present acceleration along the motion to full deceleration, plus two cycles (one
        to see, one to act). From full acceleration that is 2 a / j + 2 cycles (0.18 s with the
        defaults); an arm cruising at the zone's cap needs about half of it."""
        lim = self._ccfg.limits
        speed = float(np.linalg.norm(v_mps))
        a_along = float(np.dot(a_mps2, v_mps)) / speed if speed > 1e-9 else float(np.linalg.norm(a_mps2))
        a_along = min(max(a_along, -lim.max_accel_mps2), lim.max_accel_mps2)
        return (lim.max_accel_mps2 + a_along) / lim.max_jerk_mps3 + 2.0 * self._dt

    def _update(self) -> tuple[ruckig.Result | None, float]:
        """One Ruckig step; None when it finds no profile. Returns the calculation time in us too.

        Time synchronisation (all DoFs arrive together, a straight line) can fail numerically for
        nearly finished states whose limits just changed; each DoF on its own always has a
        solution, so that is the fallback for the cycle.
        """
        spent_us = 0.0
        for sync in (ruckig.Synchronization.Time, ruckig.Synchronization.No):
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

    def _brake_input(self) -> None:
        """Ruckig input that brings the commanded motion to rest within the limits."""
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position = [0.0] * 6
        inp.current_velocity = self._v_cmd.tolist()
        inp.current_acceleration = self._a_cmd.tolist()
        inp.max_velocity = [self._cap_env_mps] * 3 + [self._cap_ang_rps] * 3
        inp.min_velocity = [-self._cap_env_mps] * 3 + [-self._cap_ang_rps] * 3
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6

    def _target_now(self, sp: _Setpoint, now: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The setpoint moved on by its velocity to now, clamped into the box (axes at a wall stop)."""
        if sp.v_mps is None:
            return sp.p_m, np.zeros(3)
        age = min(max(now - sp.stamp_s, 0.0), self._scfg.setpoint_max_age_s)
        p, clamped = clamp_to_box(sp.p_m + sp.v_mps * age, self._box_lo, self._box_hi)
        v = np.where(clamped, 0.0, sp.v_mps)
        return p, v

    def _check_tracking(self, sample: RobotSample, T_cmd: Mat4, now: float) -> None:
        err = float(np.linalg.norm(sample.T_base_tcp[:3, 3] - T_cmd[:3, 3]))
        if err <= self._scfg.tracking_error_m:
            self._track_err_since = None
            return
        if self._track_err_since is None:
            self._track_err_since = now
            return
        if now - self._track_err_since > self._scfg.tracking_error_time_s:
            msg = f"the arm is {err:.3f} m from its command for {now - self._track_err_since:.2f} s; holding at the measured pose"
            logger.error(msg)
            self._events.add("tracking_error", msg, {"error_m": err}, always=True)
            with self._lock:
                self._setpoint = None
            self._reset_trajectory(sample)

    def _publish(self, sample: RobotSample, *, speed_mps: float, settled: bool, factor: float, T_cmd: Mat4 | None = None) -> None:
        if T_cmd is None:
            T_cmd = np.eye(4)
            T_cmd[:3, :3] = self._R_cmd
            T_cmd[:3, 3] = self._p_cmd
        self._state = ArmState(
            t_s=self._clock(),
            T_base_tcp=sample.T_base_tcp,
            T_base_cmd=T_cmd,
            tcp_speed_mps=speed_mps,
            settled=settled,
            safety=self._safety,
            fault=self._fault,
            speed_factor=factor,
            joints_rad=sample.joints_rad,
            tcp_force_base_n=sample.tcp_force_base_n,
            force_guard_n=self._guard_tripped_n,
        )
