"""``handover doctor``: read-only checks of the robot and the gripper. Nothing here moves anything."""

from __future__ import annotations

import logging
import socket
import time
from dataclasses import dataclass

from control.config import GripperConfig, RobotConfig
from control.dashboard import DASHBOARD_PORT, DashboardProbe
from core.errors import HardwareError

logger = logging.getLogger(__name__)

# Dashboard robot modes and safety states that mean "ready to be driven".
READY_ROBOT_MODES = {"RUNNING"}
READY_SAFETY = {"NORMAL", "REDUCED"}


@dataclass(frozen=True)
class CheckResult:
    """One line of the doctor's report; ``detail`` is one sentence, with the fix when ``ok`` is False."""

    name: str
    ok: bool
    detail: str


def check_devices(robot_cfg: RobotConfig, gripper_cfg: GripperConfig, timeout_s: float = 5.0) -> list[CheckResult]:
    """Check the robot (reachable, remote control, robot and safety mode) and the gripper
    (reachable, activated, no fault). Blocks at most about ``timeout_s`` in all; never raises for
    an unreachable or misconfigured device (that is a failing line)."""
    deadline = time.monotonic() + timeout_s
    results = _check_robot(robot_cfg, timeout_s / 2.0)
    results += _check_gripper(gripper_cfg, max(0.1, deadline - time.monotonic()))
    return results


def _check_robot(cfg: RobotConfig, timeout_s: float, *, port: int = DASHBOARD_PORT) -> list[CheckResult]:
    if cfg.type == "sim":
        return [CheckResult("robot", True, f"simulated {cfg.model}, nothing to check.")]
    try:
        probe = DashboardProbe(cfg.host, timeout_s=timeout_s, port=port)
    except OSError as exc:
        return [
            CheckResult(
                "robot reachable",
                False,
                f"The UR dashboard server at {cfg.host}:{port} does not answer ({_reason(exc)}): check that the robot "
                "is powered on, robot.host is its address and the network cable is in.",
            )
        ]
    try:
        info = probe.info()
    except OSError as exc:
        return [CheckResult("robot reachable", False, f"The UR dashboard server at {cfg.host} stopped answering ({_reason(exc)}): restart PolyScope and retry.")]
    finally:
        probe.close()
    version = ".".join(map(str, info.polyscope_version)) if info.polyscope_version else "unknown"
    out = [CheckResult("robot reachable", True, f"UR controller at {cfg.host} answers, PolyScope {version}.")]
    if info.remote_control is None:
        out.append(CheckResult("remote control", True, "This controller has no remote-control mode (CB3), nothing to enable."))
    elif info.remote_control:
        out.append(CheckResult("remote control", True, "Remote Control is on."))
    else:
        out.append(CheckResult("remote control", False, "Remote Control is off: on the pendant enable it (Settings > System > Remote Control) and switch to Remote."))
    mode = (info.robot_mode or "unknown").upper()
    if mode in READY_ROBOT_MODES:
        out.append(CheckResult("robot mode", True, f"Robot mode is {mode}."))
    else:
        out.append(CheckResult("robot mode", False, f"Robot mode is {mode}: power on the arm and release the brakes on the pendant."))
    safety = (info.safety_status or "unknown").upper()
    if safety in READY_SAFETY:
        out.append(CheckResult("safety mode", True, f"Safety mode is {safety}."))
    else:
        out.append(CheckResult("safety mode", False, f"Safety mode is {safety}: clear the stop on the pendant (release the e-stop, unlock the protective stop)."))
    return out


def _check_gripper(cfg: GripperConfig, timeout_s: float) -> list[CheckResult]:
    if cfg.type == "sim":
        return [CheckResult("gripper", True, "simulated 2F-85, nothing to check.")]
    from control.gripper.urcap import FAULTS, STA_ACTIVE, RobotiqURCapGripper

    short = cfg.model_copy(update={"connect_timeout_s": min(cfg.connect_timeout_s, timeout_s)})
    gripper = RobotiqURCapGripper(short)
    try:
        st = gripper.status()
    except HardwareError as exc:
        return [CheckResult("gripper reachable", False, str(exc))]
    finally:
        gripper.close()
    out = [CheckResult("gripper reachable", True, f"Robotiq URCap at {cfg.host}:{cfg.port} answers.")]
    if st["FLT"]:
        out.append(CheckResult("gripper fault", False, f"The gripper reports fault {st['FLT']}: {FAULTS.get(st['FLT'], 'unknown fault')}."))
    if st["STA"] == STA_ACTIVE:
        out.append(CheckResult("gripper activated", True, "The gripper is activated."))
    else:
        out.append(
            CheckResult(
                "gripper activated",
                False,
                f"The gripper is not activated (STA {st['STA']}): activate it from the URCap toolbar on the pendant, or let `handover run` activate it.",
            )
        )
    return out


def _reason(exc: OSError) -> str:
    if isinstance(exc, socket.timeout):
        return "no answer in time"
    return exc.strerror or str(exc) or type(exc).__name__
