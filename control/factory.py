"""Build the arm and the gripper chosen by the config's ``type`` keys.

Hardware libraries are imported only inside the backend that needs them.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from control.config import ControlConfig, GripperConfig, RobotConfig, SafetyConfig
from control.interface import Gripper
from control.servo import ServoArm

# Default servo rates of the simulator when robot.rate_hz is not set: the controller it mimics.
SIM_DEFAULT_RATE_HZ = {"ur5": 125.0, "ur5e": 500.0}


def sim_rate_hz(robot_cfg: RobotConfig) -> float:
    """The servo rate of a simulated arm: ``robot.rate_hz``, else the controller it mimics."""
    if robot_cfg.rate_hz:
        return robot_cfg.rate_hz
    if robot_cfg.controller == "e_series":
        return 500.0
    if robot_cfg.controller == "cb3":
        return 125.0
    return SIM_DEFAULT_RATE_HZ[robot_cfg.model]


def make_arm(
    robot_cfg: RobotConfig,
    control_cfg: ControlConfig,
    safety_cfg: SafetyConfig,
    *,
    clock: Callable[[], float] = time.monotonic,
) -> ServoArm:
    """The arm for ``robot.type`` (not started: call ``start()``, then ``close()`` in ``finally``)."""
    if robot_cfg.type == "sim":
        from control.backends.sim import SimRobotBackend

        rate = sim_rate_hz(robot_cfg)
        backend = SimRobotBackend(
            model=robot_cfg.model,
            tcp_offset_m=robot_cfg.tcp_offset_m,
            rate_hz=rate,
            start_joints_rad=robot_cfg.sim_start_joints_rad,
            max_joint_speed_rps=robot_cfg.sim_max_joint_speed_rps,
            clock=clock,
            spin_s=control_cfg.spin_s,
        )
    elif robot_cfg.type == "ur_rtde":
        from control.backends.ur_rtde import URRtdeBackend

        backend = URRtdeBackend(robot_cfg)
    else:
        raise ValueError(f"robot.type {robot_cfg.type!r} is not one of: sim, ur_rtde")
    return ServoArm(backend, control_cfg, safety_cfg, clock=clock, servo_reject_limit=robot_cfg.servo_reject_limit)


def make_gripper(
    gripper_cfg: GripperConfig,
    *,
    object_probe: Callable[[], float | None] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> Gripper:
    """The gripper for ``gripper.type``. Nothing connects until ``activate()``.

    ``object_probe`` (simulator only) returns the width in m of an object between the fingers, or
    None; ``clock`` and ``sleep`` are the simulated gripper's time source.
    """
    if gripper_cfg.type == "sim":
        from control.gripper.sim import SimGripper

        return SimGripper(gripper_cfg, object_probe=object_probe, clock=clock, sleep=sleep)
    if gripper_cfg.type == "robotiq_urcap":
        from control.gripper.urcap import RobotiqURCapGripper

        return RobotiqURCapGripper(gripper_cfg, clock=clock, sleep=sleep)
    raise ValueError(f"gripper.type {gripper_cfg.type!r} is not one of: sim, robotiq_urcap")
