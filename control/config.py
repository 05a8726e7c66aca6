"""Config sections of the robot, the gripper, the control thread and the safety envelope.

Limits are data: the safety envelope lives here, each margin with a comment on why it is what it
is. Layers below can only tighten these limits (speed factors multiply).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from handover.configbase import Section

Vec3 = list[float]
PoseVec = list[float]  # UR pose vector [x, y, z, rx, ry, rz] (m, axis-angle rad), base frame


class RobotConfig(Section):
    type: Literal["sim", "ur_rtde"] = "sim"
    model: Literal["ur5", "ur5e"] = "ur5"
    host: str = "127.0.0.1"
    # CB3 servos at 125 Hz, e-Series at 500 Hz; "auto" reads the controller version.
    controller: Literal["auto", "cb3", "e_series"] = "auto"
    rate_hz: float | None = Field(default=None, gt=0, le=1000)
    # Flange to the point between the fingertips of a Robotiq 2F-85 on its coupling.
    tcp_offset_m: float = Field(default=0.174, ge=0.0, le=0.5)
    servo_lookahead_s: float = Field(default=0.1, ge=0.03, le=0.2)
    servo_gain: float = Field(default=300.0, ge=100.0, le=2000.0)
    connect_timeout_s: float = Field(default=2.0, gt=0, le=30)
    connect_retries: int = Field(default=3, ge=0, le=20)
    # Joint configuration the simulated arm starts in (rad); the real arm starts where it is.
    sim_start_joints_rad: list[float] = Field(
        default=[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0], min_length=6, max_length=6
    )


class MotionLimits(Section):
    """Cartesian limits of the Ruckig trajectory (translation and rotation)."""

    max_speed_mps: float = Field(default=0.6, gt=0, le=1.5)
    max_accel_mps2: float = Field(default=1.5, gt=0, le=10)
    max_jerk_mps3: float = Field(default=15.0, gt=0, le=500)
    max_angular_speed_rps: float = Field(default=1.5, gt=0, le=3.2)
    max_angular_accel_rps2: float = Field(default=4.0, gt=0, le=30)
    max_angular_jerk_rps3: float = Field(default=40.0, gt=0, le=1000)


class WorkspaceBox(Section):
    """Axis-aligned box in the base frame that every TCP setpoint is clamped into."""

    min_m: Vec3 = Field(default=[-0.30, -0.70, 0.03], min_length=3, max_length=3)
    max_m: Vec3 = Field(default=[0.80, 0.70, 0.90], min_length=3, max_length=3)

    @model_validator(mode="after")
    def _ordered(self) -> "WorkspaceBox":
        if any(lo >= hi for lo, hi in zip(self.min_m, self.max_m)):
            raise ValueError(f"min_m {self.min_m} must be below max_m {self.max_m} on every axis")
        return self


class SafetyConfig(Section):
    workspace: WorkspaceBox = WorkspaceBox()
    # Overall TCP speed cap; ISO/TS 15066 guidance for transient contact with a hand is of this order.
    max_tcp_speed_mps: float = Field(default=0.6, gt=0, le=1.5)
    # Within this distance of the nearest hand point the speed cap falls linearly ...
    hand_slow_zone_m: float = Field(default=0.20, ge=0, le=1.0)
    # ... from this speed at the zone's edge ...
    hand_slow_speed_mps: float = Field(default=0.15, gt=0, le=1.0)
    # ... to zero at this distance (the gripper pad thickness plus perception noise).
    hand_stop_m: float = Field(default=0.03, ge=0, le=0.5)
    # A tracking setpoint older than this makes the arm decelerate to a stop (watchdog).
    setpoint_max_age_s: float = Field(default=0.3, gt=0, le=5)
    # Hand points older than this are ignored for the hand zone; the zone then uses the last known.
    hand_points_max_age_s: float = Field(default=1.0, gt=0, le=10)

    @model_validator(mode="after")
    def _zones(self) -> "SafetyConfig":
        if self.hand_stop_m > self.hand_slow_zone_m:
            raise ValueError("hand_stop_m must not exceed hand_slow_zone_m")
        return self


class ControlConfig(Section):
    limits: MotionLimits = MotionLimits()
    # Overruns: a cycle longer than this multiple of the period is counted as an overrun.
    overrun_factor: float = Field(default=1.5, gt=1.0, le=10)


class GripperConfig(Section):
    type: Literal["sim", "robotiq_urcap"] = "sim"
    host: str = "127.0.0.1"
    port: int = Field(default=63352, ge=1, le=65535)
    stroke_m: float = Field(default=0.085, gt=0, le=0.2)
    # Calibrated register positions of fully open and fully closed (0-255).
    open_pos: int = Field(default=0, ge=0, le=255)
    closed_pos: int = Field(default=230, ge=0, le=255)
    speed: int = Field(default=255, ge=0, le=255)
    force: int = Field(default=100, ge=0, le=255)
    timeout_s: float = Field(default=3.0, gt=0, le=30)
    # Simulated finger travel time from open to closed.
    sim_stroke_time_s: float = Field(default=0.6, gt=0, le=10)
