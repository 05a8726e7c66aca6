"""The control thread: Ruckig online trajectory toward the latest motion's target, at the
controller's rate, with the safety envelope applied every cycle.

Each cycle runs the same named stages (``_cycle``): read the state and the present motion
(evaluating its stop condition), the hand zone's speed cap, the watchdog and the other reasons to
brake, the Ruckig step (``control.trajectory``), the safety envelope's box on the command, send,
publish. The hand zone is ``control.hand_zone``; motions and stop conditions ``control.motion``.

Threads: ``move``, ``set_hand_points``, ``hold``, ``state``, ``drain_events`` and ``stats`` run on
the caller's thread and only take a short lock; the robot is touched only by the thread named
``control`` (and by ``close`` once that thread has ended).
"""

from __future__ import annotations

import dataclasses
import logging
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
from control.hand_zone import HandPoints, HandZone
from control.interface import Arm, ArmState, SafetyEvent, SafetyStatus
from control.motion import Motion, StopReport
from control.rotations import orthonormalize
from control.safety import EventLog, clamp_to_box, combine_speed_factors
from control.timing import CycleStats
from control.trajectory import CartesianTrajectory, target_now
from core.errors import HardwareError
from core.geometry import rotation_angle
from core.types import Mat4, Points

logger = logging.getLogger(__name__)

# Below this Cartesian cap (m/s) the arm is stopped rather than crawled toward the target.
MIN_CAP_MPS = 1e-4


@dataclass(frozen=True)
class _Setpoint:
    """A motion as the control thread keeps it: its target orthonormalised and clamped into the box."""

    p_m: NDArray[np.float64]
    R: NDArray[np.float64]
    motion: Motion
    seq: int
    free_space: bool  # the motion's free_space, never for a tracking motion


@dataclass(frozen=True)
class _Caps:
    """The speed caps of one cycle: the motion's top speed, the combined factor and the caps."""

    top_mps: float
    factor: float
    lin_mps: float
    ang_rps: float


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
        self._hand: HandPoints | None = None
        self._stopped_by: StopReport | None = None  # the present motion's stop condition that fired
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._close_lock = threading.Lock()
        self._closed = False
        self._started = False
        self._old_switch_interval: float | None = None
        self._events = EventLog(control_cfg.event_repeat_s, clock)
        self._state: ArmState | None = None
        # The servo period is known once the backend is connected (ur-rtde may read it from the
        # controller's version), so start() builds the period's parts again when it differs.
        self._dt = backend.period_s
        self._build_periodic_parts()
        # Loop bookkeeping; only the control thread writes.
        self._safety = SafetyStatus.NORMAL
        self._fault = ""
        self._last_sample: RobotSample | None = None
        self._rejects = 0
        self._watchdog_seq = -1
        self._track_err_since: float | None = None

    def _build_periodic_parts(self) -> None:
        """The parts that depend on the servo period: cycle statistics, hand zone, trajectory."""
        lim = self._ccfg.limits
        self._stats = CycleStats(self._dt, window=self._ccfg.stats_window, overrun_factor=self._ccfg.overrun_factor)
        self.hand_zone = HandZone(lim, self._scfg, self._dt, self._events)
        self._traj = CartesianTrajectory(lim, self._dt, cap_env_mps=self._cap_env_mps, cap_ang_rps=self._cap_ang_rps,
                                         cap_lin_mps=self._cap_lin_mps)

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
            self._build_periodic_parts()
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

    def move(self, motion: Motion) -> Mat4:
        T = motion.T_base_tcp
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
            self._setpoint = _Setpoint(p, R, motion, self._seq, free_space=motion.free_space and not motion.tracking)
            self._stopped_by = None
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
                self._hand = HandPoints(pts[np.all(np.isfinite(pts), axis=1)], float(stamp_s))

    def hold(self) -> None:
        with self._lock:
            self._setpoint = None
            self._stopped_by = None

    def state(self) -> ArmState:
        """The newest cycle's state. Its ``stopped_by`` is the present motion's: a move or hold
        since that cycle clears it (the snapshot said the motion before had stopped, and the
        set-down took the press of the descent for the end of the easing off that had just begun)."""
        s = self._state
        if s is None:
            raise RuntimeError("ServoArm.state() called before start()")
        if s.stopped_by is not None:
            with self._lock:
                if self._stopped_by is None:
                    return dataclasses.replace(s, stopped_by=None)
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
            self._state = dataclasses.replace(prev, t_s=self._clock(), tcp_speed_mps=0.0, settled=False,
                                              safety=SafetyStatus.FAULT, fault=message, speed_factor=0.0, stopped_by=None)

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
        self._traj.reset(sample.T_base_tcp)
        self._track_err_since = None

    def _measured_speed(self, sample: RobotSample) -> tuple[float, float]:
        prev = self._last_sample
        if prev is None:
            return 0.0, 0.0
        ang = rotation_angle(prev.T_base_tcp[:3, :3], sample.T_base_tcp[:3, :3]) / self._dt
        if sample.tcp_speed_mps is not None:
            return sample.tcp_speed_mps, ang
        lin = float(np.linalg.norm(sample.T_base_tcp[:3, 3] - prev.T_base_tcp[:3, 3])) / self._dt
        return lin, ang

    # -- one cycle, stage by stage ----------------------------------------------------------------
    def _cycle(self, sample: RobotSample, closing: bool) -> tuple[bool, float]:
        """One normal cycle. Returns (at rest with the trajectory finished, Ruckig time in us)."""
        now = self._clock()
        sp, hand = self._read_motion(sample)
        caps = self._speed_caps(sp, hand, now)
        brake = self._must_brake(sp, closing, caps, now)
        result, ruckig_us = self._step_trajectory(sp, brake, caps, now)
        T_cmd = self._apply_envelope()
        self._send(T_cmd)
        return self._publish_cycle(sample, result, caps.factor, T_cmd, now), ruckig_us

    def _read_motion(self, sample: RobotSample) -> tuple[_Setpoint | None, HandPoints | None]:
        """Stage "read state": the present motion and hand points; a motion whose stop condition
        holds for this sample ends here, before anything moves on it."""
        with self._lock:
            sp = self._setpoint
            hand = self._hand
        stop = sp.motion.stop if sp is not None else None
        push_n = stop.check(sample.tcp_force_base_n) if stop is not None else None
        if sp is None or stop is None or push_n is None:
            return sp, hand
        with self._lock:
            if self._setpoint is not sp:  # a newer motion came in meanwhile: that one runs
                return self._setpoint, self._hand
            self._setpoint = None
            self._stopped_by = StopReport(stop, push_n, self._clock())
        self._on_stop_condition(sample, push_n, stop.limit_n)
        return None, hand

    def _on_stop_condition(self, sample: RobotSample, push_n: float, limit_n: float) -> None:
        """Hold at the measured pose this cycle. A deceleration within the motion limits would run
        on for several millimetres (about 6 mm from 0.12 m/s), pressing a set-down object into the
        table with tens of newtons; the 50 Hz state machine noticing it even later made that
        30-180 N (measured in the sim), enough to tip a bottle over as the fingers opened."""
        self._reset_trajectory(sample)
        self._events.add("force_guard", f"the TCP force changed by {push_n:.1f} N (guard {limit_n:.1f} N): the arm stops",
                         {"push_n": push_n, "limit_n": limit_n}, always=True)

    def _speed_caps(self, sp: _Setpoint | None, hand: HandPoints | None, now: float) -> _Caps:
        """Stage "hand zone": the motion's top speed (free space or toward a person), capped near
        the hand, times the motion's own speed factor."""
        top_mps = self._cap_free_mps if sp is not None and sp.free_space else self._cap_lin_mps
        traj = self._traj
        hand_cap = self.hand_zone.cap_mps(
            hand, p_cmd=traj.p_cmd, v_cmd=traj.v_cmd[:3], a_cmd=traj.a_cmd[:3],
            p_target=None if sp is None else sp.p_m, near_hand_ok=sp is not None and sp.motion.near_hand_ok,
            top_mps=top_mps, now_s=now)
        factor = combine_speed_factors(sp.motion.speed_factor if sp is not None else 1.0, hand_cap / top_mps)
        return _Caps(top_mps, factor, top_mps * factor, self._cap_ang_rps * factor)

    def _must_brake(self, sp: _Setpoint | None, closing: bool, caps: _Caps, now: float) -> bool:
        """Stage "watchdog": brake when closing, without a motion, on a stale tracking motion, or
        when the hand zone leaves no speed at all."""
        if closing or sp is None:
            return True
        if sp.motion.tracking and now - sp.motion.stamp_s > self._scfg.setpoint_max_age_s:
            if self._watchdog_seq != sp.seq:
                self._watchdog_seq = sp.seq
                age = now - sp.motion.stamp_s
                self._events.add("watchdog_stop", f"tracking setpoint is {age:.3f} s old (max {self._scfg.setpoint_max_age_s} s); decelerating to a stop", {"age_s": age}, always=True)
                logger.warning("watchdog: setpoint %.3f s old, stopping", age)
            return True
        if caps.lin_mps < MIN_CAP_MPS:
            self._events.add("hand_stop", "within hand_stop_m of the hand: the arm stops", {"factor": caps.factor})
            return True
        return False

    def _step_trajectory(self, sp: _Setpoint | None, brake: bool, caps: _Caps, now: float) -> tuple[ruckig.Result, float]:
        """Stage "Ruckig step": toward the motion's target (moved on by its velocity to now), or to
        rest; a step without a profile brakes instead, and a brake without one is a fault."""
        traj = self._traj
        if brake or sp is None:
            traj.plan_brake()
        else:
            p_ref, v_ref = target_now(sp.p_m, sp.motion.v_base_mps, now - sp.motion.stamp_s,
                                      self._scfg.setpoint_max_age_s, self._box_lo, self._box_hi)
            # The grasp approach (a tracked grasp pose) gets onto its approach axis before it goes in.
            traj.plan(p_ref, v_ref, sp.R, caps.lin_mps, caps.ang_rps,
                      approach=sp.motion.tracking and sp.motion.near_hand_ok)
        result, ruckig_us = traj.update()
        if result is None:
            self._events.add("trajectory_error", "the trajectory generator found no profile; braking")
            traj.plan_brake()
            result, more_us = traj.update()
            ruckig_us += more_us
            if result is None:
                raise HardwareError("The trajectory generator failed and the arm was stopped: restart, and report this with the run log.")
        return result, ruckig_us

    def _apply_envelope(self) -> Mat4:
        """Stage "safety envelope": the last line of defence. The target is inside the box, but a
        moving target can carry the profile past it: the offending axes stop at the wall. An arm
        that starts outside the box may only move inward (clamping it onto the wall in one cycle
        would be a jump). Commits the step and returns the pose to send."""
        traj = self._traj
        p_cmd = traj.p_cmd
        p_new, vel, acc = traj.advance()
        p_sent, clamped = clamp_to_box(p_new, np.minimum(self._box_lo, p_cmd), np.maximum(self._box_hi, p_cmd))
        if np.any(clamped):
            vel[:3][clamped] = 0.0
            acc[:3][clamped] = 0.0
            self._events.add("command_clamp", f"commanded TCP {np.round(p_new, 3).tolist()} held at the workspace box", {"dist_m": float(np.linalg.norm(p_new - p_sent))})
        traj.commit(p_sent, vel, acc)
        return traj.T_cmd()

    def _send(self, T_cmd: Mat4) -> None:
        """Stage "send": one servo command; too many rejected in a row count as a lost link."""
        if self.backend.servo(T_cmd):
            self._rejects = 0
            return
        self._rejects += 1
        self._events.add("servo_rejected", "the controller rejected a servo command")
        if self._rejects >= self._servo_reject_limit:
            raise HardwareError(
                f"The robot controller rejected {self._rejects} servo commands in a row: check the pendant for a "
                "popup or a stopped program and that remote control is on, then restart."
            )

    def _publish_cycle(self, sample: RobotSample, result: ruckig.Result, factor: float, T_cmd: Mat4, now: float) -> bool:
        """Stage "publish": the tracking check and the new ``ArmState``; returns whether the arm
        is at rest with the trajectory finished."""
        speed, ang_speed = self._measured_speed(sample)
        self._check_tracking(sample, T_cmd, now)
        at_rest = speed < self._ccfg.settle_speed_mps and ang_speed < self._ccfg.settle_angular_speed_rps
        settled = result == ruckig.Result.Finished and at_rest
        self._publish(sample, speed_mps=speed, settled=settled, factor=factor, T_cmd=T_cmd)
        self._last_sample = sample
        return settled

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
        self._state = ArmState(
            t_s=self._clock(), T_base_tcp=sample.T_base_tcp, T_base_cmd=self._traj.T_cmd() if T_cmd is None else T_cmd,
            tcp_speed_mps=speed_mps, settled=settled, safety=self._safety, fault=self._fault, speed_factor=factor,
            joints_rad=sample.joints_rad, tcp_force_base_n=sample.tcp_force_base_n, stopped_by=self._stopped_by,
        )
