"""UR5 / UR5e over ur-rtde: servoL at the controller's rate with every trap of the library handled.

ur-rtde's habits this backend guards against:
- Most control calls return False instead of raising; every return value is checked, and a run
  of rejected servo commands counts as a lost link (``robot.servo_reject_limit``).
- servoL returns True as soon as the command is sent, not when the arm moves; so the safety
  state is read every cycle, and the control thread compares the measured TCP with the command.
- The robot-side script keeps servoing the last target until servoStop: servoStop is sent on
  every stop, safety stop and close. This backend issues no moveL/moveJ at all (all motion goes
  through servoL), so servo mode never has to be left for another motion command.
- The robot-side watchdog is armed (setWatchdog) and kicked every cycle, so a stalled process
  stops the arm even if this code never runs again.
- servoL's lookahead must lie in [0.03, 0.2] s and its gain in [100, 2000] (the config enforces
  both); the lookahead adds about its own length of lag between command and arm.
- On PolyScope 5.6 and newer the constructor fails unless Remote Control is on, and reconnecting
  right after a stop often fails at first: connection attempts are retried with back-off inside
  one time budget, each blocking constructor runs in a worker thread with a deadline.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from control.backends.base import RobotBackend, RobotSample
from control.config import URRtdeConfig
from control.dashboard import DashboardProbe, parse_polyscope_version
from core.errors import HardwareError
from control.interface import SafetyStatus
from control.rotations import matrix_from_rotvec, rotvec_from_matrix
from core.types import Mat4

logger = logging.getLogger(__name__)

CB3_RATE_HZ = 125.0
E_SERIES_RATE_HZ = 500.0
# The version probe may use at most this share of the connection budget.
VERSION_PROBE_SHARE = 0.4
# servoL's speed and acceleration arguments are unused by the robot-side script ("NOT used in
# current version", ur-rtde's docstring) but still range-checked by ur-rtde ([0, 3.14], [0, 40]).
SERVO_UNUSED_SPEED = 0.5
SERVO_UNUSED_ACCEL = 0.5

# UR safety modes (RTDE safety_mode) -> what the application sees.
_PROTECTIVE = {3: "protective stop", 4: "recovery mode", 5: "safeguard stop", 12: "automatic-mode safeguard stop", 13: "three-position enabling stop"}
_EMERGENCY = {6: "system emergency stop", 7: "robot emergency stop"}
_FAULTS = {8: "safety violation", 9: "safety fault"}

OpenFn = Callable[[str, float], tuple[Any, Any]]


def _open_ur_rtde(host: str, frequency_hz: float) -> tuple[Any, Any]:
    """Construct the ur-rtde control and receive interfaces (blocking, may raise RuntimeError)."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise HardwareError(
            f"The ur-rtde package is not importable ({exc}): reinstall the project (`make .venv/.installed`) or set robot.type: sim."
        ) from exc
    receive = rtde_receive.RTDEReceiveInterface(host, frequency_hz)
    try:
        control = rtde_control.RTDEControlInterface(host, frequency_hz)
    except BaseException:
        receive.disconnect()
        raise
    return control, receive


class _DeadlineExceeded(Exception):
    pass


def call_with_deadline(fn: Callable[[], Any], timeout_s: float, on_late_result: Callable[[Any], None] | None = None) -> Any:
    """Run a blocking call in a worker thread; raise ``_DeadlineExceeded`` after ``timeout_s``.

    The worker cannot be cancelled (the call is in C++); if it succeeds after the deadline its
    result is handed to ``on_late_result`` so a late connection is closed, not leaked.
    """
    box: dict[str, Any] = {}
    lock = threading.Lock()

    def work() -> None:
        try:
            res = fn()
        except BaseException as exc:  # handed to the caller's thread below
            with lock:
                box["error"] = exc
            return
        with lock:
            late = box.get("abandoned", False)
            box["result"] = res
        if late and on_late_result is not None:
            on_late_result(res)

    th = threading.Thread(target=work, name="ur-rtde-connect", daemon=True)
    th.start()
    th.join(max(0.0, timeout_s))
    with lock:
        if "error" in box:
            raise box["error"]
        if "result" in box:
            return box["result"]
        box["abandoned"] = True
    raise _DeadlineExceeded()


class URRtdeBackend(RobotBackend):
    """A UR arm through ur-rtde. ``open_interfaces`` replaces the ur-rtde constructors (tests)."""

    def __init__(
        self,
        cfg: URRtdeConfig,
        *,
        open_interfaces: OpenFn | None = None,
        probe_version: Callable[[str, float], tuple[int, int] | None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.name = f"URRtdeBackend({cfg.host})"
        self._open = open_interfaces or _open_ur_rtde
        self._probe_version = probe_version or _probe_polyscope_version
        self._sleep = sleep
        self._clock = clock
        self._control: Any = None
        self._receive: Any = None
        self._t_cycle: Any = None
        self.rate_hz = self._configured_rate(None)
        self.period_s = 1.0 / self.rate_hz

    # -- connection -----------------------------------------------------------------------------
    def _configured_rate(self, version: tuple[int, int] | None) -> float:
        c = self.cfg.controller
        if c == "auto":
            if version is not None:
                c = "e_series" if version[0] >= 5 else "cb3"
            else:
                c = "e_series" if self.cfg.model == "ur5e" else "cb3"
        native = E_SERIES_RATE_HZ if c == "e_series" else CB3_RATE_HZ
        return min(self.cfg.rate_hz, native) if self.cfg.rate_hz else native

    def connect(self) -> None:
        """Connect within ``robot.connect_timeout_s`` (all retries together); arm the watchdog,
        set the TCP. Raises ``HardwareError`` with the fix when any step fails."""
        cfg = self.cfg
        deadline = self._clock() + cfg.connect_timeout_s
        if cfg.controller == "auto":
            version = None
            try:
                version = self._probe_version(cfg.host, cfg.connect_timeout_s * VERSION_PROBE_SHARE)
            except OSError as exc:
                logger.warning("%s: PolyScope version unknown (%s); assuming %s", self.name, exc, "e-Series" if cfg.model == "ur5e" else "CB3")
            self.rate_hz = self._configured_rate(version)
            self.period_s = 1.0 / self.rate_hz
        backoff = cfg.connect_backoff_s
        last = "no attempt was made"
        attempt = 0
        while True:
            remaining = deadline - self._clock()
            if remaining <= 0:
                break
            try:
                self._control, self._receive = call_with_deadline(
                    lambda: self._open(cfg.host, self.rate_hz), remaining, on_late_result=_close_pair
                )
                break
            except _DeadlineExceeded:
                last = f"no answer within {cfg.connect_timeout_s:g} s"
                break
            except HardwareError:
                raise
            except Exception as exc:  # ur-rtde raises RuntimeError / logic_error subclasses
                msg = str(exc)
                if "remote control" in msg.lower():
                    raise HardwareError(
                        f"The UR controller at {cfg.host} refuses control because Remote Control is off: on the teach "
                        "pendant switch to Remote Control (top right; enable it under Settings > System > Remote Control)."
                    ) from exc
                last = msg
                logger.info("%s: connection attempt %d failed: %s", self.name, attempt + 1, msg)
            attempt += 1
            if attempt > cfg.connect_retries or self._clock() + backoff >= deadline:
                break
            self._sleep(backoff)
            backoff *= 2.0
        if self._control is None:
            raise HardwareError(
                f"Cannot connect to the UR controller at {cfg.host} ({last}): check that the robot is powered on, "
                "that robot.host is its address and the network cable is in, and that Remote Control is on."
            )
        try:
            self._arm()
        except HardwareError:
            self.disconnect()
            raise
        logger.info("%s connected, servoing at %.0f Hz", self.name, self.rate_hz)

    def _arm(self) -> None:
        if not self._control.setWatchdog(self.cfg.watchdog_min_hz):
            raise HardwareError(f"The UR controller at {self.cfg.host} did not accept the RTDE watchdog: restart the robot program and retry.")
        if not self._control.setTcp([0.0, 0.0, self.cfg.tcp_offset_m, 0.0, 0.0, 0.0]):
            raise HardwareError(f"The UR controller at {self.cfg.host} did not accept the TCP offset: check robot.tcp_offset_m and retry.")

    def recover(self) -> None:
        """After a cleared safety stop: re-upload the control script if it stopped, re-arm."""
        if self._control is None:
            raise HardwareError("The UR connection is closed.")
        backoff = self.cfg.connect_backoff_s
        for attempt in range(self.cfg.connect_retries + 1):
            running = bool(self._control.isProgramRunning())
            if running or self._control.reuploadScript():
                self._arm()
                return
            logger.info("%s: script re-upload attempt %d failed", self.name, attempt + 1)
            self._sleep(backoff)
            backoff *= 2.0
        raise HardwareError(
            f"The UR controller at {self.cfg.host} did not restart the control script after the stop: check the pendant "
            "for a popup, make sure Remote Control is on, then restart the run."
        )

    # -- per cycle ----------------------------------------------------------------------------------
    def read(self) -> RobotSample:
        rx, ctrl = self._receive, self._control
        if rx is None or ctrl is None or not rx.isConnected() or not ctrl.isConnected():
            raise HardwareError(self._lost())
        pose = list(rx.getActualTCPPose())
        q = list(rx.getActualQ())
        if len(pose) != 6 or len(q) != 6:
            raise HardwareError(self._lost())
        T = np.eye(4)
        T[:3, :3] = matrix_from_rotvec(pose[3:])
        T[:3, 3] = pose[:3]
        speed_vec = list(rx.getActualTCPSpeed())
        speed = math.sqrt(sum(v * v for v in speed_vec[:3])) if len(speed_vec) >= 3 else None
        # The controller's TCP force estimate, base frame (the e-Series from its wrist sensor, a CB3
        # from the joint currents, noisier): the set-down feels the table with it.
        wrench = list(rx.getActualTCPForce())
        force = np.asarray(wrench[:3], dtype=np.float64) if len(wrench) >= 3 else None
        safety, detail = self._safety(rx)
        return RobotSample(T_base_tcp=T, joints_rad=np.asarray(q), safety=safety, safety_detail=detail,
                           tcp_speed_mps=speed, tcp_force_base_n=force)

    def _lost(self) -> str:
        return (
            f"Lost the connection to the UR controller at {self.cfg.host}: check the network cable and the robot's power, "
            "then restart the run."
        )

    def _safety(self, rx: Any) -> tuple[SafetyStatus, str]:
        mode = int(rx.getSafetyMode())
        if rx.isEmergencyStopped() or mode in _EMERGENCY:
            what = _EMERGENCY.get(mode, "emergency stop")
            return SafetyStatus.EMERGENCY_STOP, f"The robot is in {what}: release the emergency stop button and re-enable the arm on the pendant."
        if rx.isProtectiveStopped() or mode in _PROTECTIVE:
            what = _PROTECTIVE.get(mode, "protective stop")
            return SafetyStatus.PROTECTIVE_STOP, f"The robot is in {what}: remove the cause and press Unlock on the pendant; the arm then holds."
        if mode in _FAULTS:
            return SafetyStatus.FAULT, f"The robot controller reports a {_FAULTS[mode]}: clear it on the pendant (restart the safety system) and restart the run."
        return SafetyStatus.NORMAL, ""

    def servo(self, T_base_tcp: Mat4) -> bool:
        pose = [*T_base_tcp[:3, 3].tolist(), *rotvec_from_matrix(T_base_tcp[:3, :3]).tolist()]
        ok = bool(
            self._control.servoL(pose, SERVO_UNUSED_SPEED, SERVO_UNUSED_ACCEL, self.period_s, self.cfg.servo_lookahead_s, self.cfg.servo_gain)
        )
        kicked = bool(self._control.kickWatchdog())
        return ok and kicked

    def servo_stop(self) -> bool:
        if self._control is None:
            return True
        try:
            ok = bool(self._control.servoStop(self.cfg.servo_stop_decel_mps2))
        except Exception as exc:  # a dead link must not stop close() from finishing
            logger.warning("%s: servoStop failed: %s", self.name, exc)
            return False
        if not ok:
            logger.warning("%s: servoStop was rejected by the controller", self.name)
        return ok

    def begin_cycle(self) -> None:
        self._t_cycle = self._control.initPeriod()

    def end_cycle(self) -> None:
        self._control.waitPeriod(self._t_cycle)

    def disconnect(self) -> None:
        ctrl, rx = self._control, self._receive
        self._control = self._receive = None
        _close_pair((ctrl, rx))


def _close_pair(pair: tuple[Any, Any]) -> None:
    """Stop the script and close both interfaces, ignoring errors (used on every exit path)."""
    ctrl, rx = pair
    for step in ("servoStop", "stopScript", "disconnect"):
        if ctrl is None:
            break
        try:
            getattr(ctrl, step)()
        except Exception as exc:  # each step is best effort; the next one must still run
            logger.debug("ur-rtde %s during close failed: %s", step, exc)
    if rx is not None:
        try:
            rx.disconnect()
        except Exception as exc:
            logger.debug("ur-rtde receive disconnect failed: %s", exc)


def _probe_polyscope_version(host: str, timeout_s: float) -> tuple[int, int] | None:
    probe = DashboardProbe(host, timeout_s=timeout_s)
    try:
        return parse_polyscope_version(probe.ask("PolyscopeVersion"))
    finally:
        probe.close()
