"""Build the arm and the gripper chosen by the config's ``type`` keys.

Hardware libraries are imported only inside the backend that needs them. ``type: sim`` is the arm
or gripper of a simulated world when the cell has one (the MuJoCo cell, the scripted person: the
application builds it and passes it in as ``world``), else the kinematic simulator.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from control.backends.base import RobotBackend
from control.config import ControlConfig, GripperConfig, RobotConfig, SafetyConfig, SimGripperConfig, SimRobotConfig
from control.interface import Gripper
from control.servo import ServoArm


class SimulatedArmWorld(Protocol):
    """A simulated world the ``type: sim`` arm and gripper live in (``sim.build.SimWorld``,
    ``sim.scripted.ScriptedWorld``); nothing connects until the arm starts or the gripper activates."""

    def robot_backend(self, cfg: SimRobotConfig, control_cfg: ControlConfig, *,
                      clock: Callable[[], float]) -> RobotBackend: ...

    def gripper(self, cfg: SimGripperConfig, *, clock: Callable[[], float],
                sleep: Callable[[float], None]) -> Gripper: ...

# Default servo rates of the simulator when robot.rate_hz is not set: the controller it mimics.
SIM_DEFAULT_RATE_HZ = {"ur5": 125.0, "ur5e": 500.0}


def sim_rate_hz(robot_cfg: SimRobotConfig) -> float:
    """The servo rate of a simulated arm: ``robot.rate_hz``, else the controller it mimics."""
    if robot_cfg.rate_hz:
        return robot_cfg.rate_hz
    if robot_cfg.controller == "e_series":
        return 500.0
    if robot_cfg.controller == "cb3":
        return 125.0
    return SIM_DEFAULT_RATE_HZ[robot_cfg.model]


def kinematic_backend(robot_cfg: SimRobotConfig, control_cfg: ControlConfig, *,
                      clock: Callable[[], float] = time.monotonic) -> RobotBackend:
    """The kinematic simulator of ``robot.type: sim`` (joints follow IK at the joint speed limit)."""
    from control.backends.sim import SimRobotBackend

    return SimRobotBackend(
        model=robot_cfg.model,
        tcp_offset_m=robot_cfg.tcp_offset_m,
        rate_hz=sim_rate_hz(robot_cfg),
        start_joints_rad=robot_cfg.sim_start_joints_rad,
        max_joint_speed_rps=robot_cfg.sim_max_joint_speed_rps,
        clock=clock,
        spin_s=control_cfg.spin_s,
    )


def make_arm(
    robot_cfg: RobotConfig,
    control_cfg: ControlConfig,
    safety_cfg: SafetyConfig,
    *,
    clock: Callable[[], float] = time.monotonic,
    world: SimulatedArmWorld | None = None,
) -> ServoArm:
    """The arm for ``robot.type`` (not started: call ``start()``, then ``close()`` in ``finally``).

    ``type: sim`` drives the arm of ``world`` when given, else the kinematic simulator.
    """
    backend: RobotBackend
    if robot_cfg.type == "sim":
        if world is not None:
            backend = world.robot_backend(robot_cfg, control_cfg, clock=clock)
        else:
            backend = kinematic_backend(robot_cfg, control_cfg, clock=clock)
    elif robot_cfg.type == "ur_rtde":
        from control.backends.ur_rtde import URRtdeBackend

        backend = URRtdeBackend(robot_cfg)
    else:
        raise ValueError(f"robot.type {robot_cfg.type!r} is not one of: sim, ur_rtde")
    return ServoArm(backend, control_cfg, safety_cfg, clock=clock, servo_reject_limit=robot_cfg.servo_reject_limit)


def make_gripper(
    gripper_cfg: GripperConfig,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    world: SimulatedArmWorld | None = None,
) -> Gripper:
    """The gripper for ``gripper.type``. Nothing connects until ``activate()``.

    ``type: sim`` is the gripper of ``world`` when given (it feels the world's object), else a
    simulated gripper that closes on nothing; ``clock`` and ``sleep`` are its time source.
    """
    if gripper_cfg.type == "sim":
        if world is not None:
            return world.gripper(gripper_cfg, clock=clock, sleep=sleep)
        from control.gripper.sim import SimGripper

        return SimGripper(gripper_cfg, clock=clock, sleep=sleep)
    if gripper_cfg.type == "robotiq_urcap":
        from control.gripper.urcap import RobotiqURCapGripper

        return RobotiqURCapGripper(gripper_cfg, clock=clock, sleep=sleep)
    raise ValueError(f"gripper.type {gripper_cfg.type!r} is not one of: sim, robotiq_urcap")
