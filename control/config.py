"""Config sections of the robot, the gripper, the control thread and the safety envelope.

Limits are data: the safety envelope lives here, each margin with a comment on why it is what it
is. Layers below can only tighten these limits (speed factors multiply).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from core.configbase import Section, backends

Vec3 = list[float]
PoseVec = list[float]  # UR pose vector [x, y, z, rx, ry, rz] (m, axis-angle rad), base frame


class _RobotCommon(Section):
    """The keys of every arm backend."""

    model: Literal["ur5", "ur5e"] = "ur5"
    # CB3 servos at 125 Hz, e-Series at 500 Hz; "auto" reads the controller version (the simulator:
    # the model's controller).
    controller: Literal["auto", "cb3", "e_series"] = "auto"
    rate_hz: float | None = Field(default=None, gt=0, le=1000)
    # Flange to the point between the fingertips of a Robotiq 2F-85 on its coupling.
    tcp_offset_m: float = Field(default=0.174, ge=0.0, le=0.5)
    # Consecutive servo commands the controller may reject (False) before the link counts as lost:
    # a few cycles ride out a hiccup, 25 at 500 Hz is 50 ms.
    servo_reject_limit: int = Field(default=25, ge=1, le=1000)


class SimRobotConfig(_RobotCommon):
    """``robot.type: sim``: the arm of the simulated world (the MuJoCo cell), else the kinematic simulator."""

    type: Literal["sim"] = "sim"
    # Joint speed of the simulated arm: the UR5/UR5e datasheet's 180 deg/s on every joint.
    sim_max_joint_speed_rps: float = Field(default=3.14159, gt=0, le=6.3)
    # Joint configuration the simulated arm starts in (rad): the elbow-up IK solution of the
    # default task.home_pose. The real arm starts where it is and homes before each trial.
    sim_start_joints_rad: list[float] = Field(
        default=[2.543, -2.1407, 2.0189, 0.1218, 0.9722, 0.0], min_length=6, max_length=6
    )


class URRtdeConfig(_RobotCommon):
    """``robot.type: ur_rtde``: a UR (CB3 or e-Series) over ur-rtde."""

    type: Literal["ur_rtde"] = "ur_rtde"
    host: str = "127.0.0.1"
    servo_lookahead_s: float = Field(default=0.1, ge=0.03, le=0.2)
    servo_gain: float = Field(default=300.0, ge=100.0, le=2000.0)
    # Budget for all connection attempts together (ur-rtde's constructor, retries and back-off).
    connect_timeout_s: float = Field(default=2.0, gt=0, le=30)
    connect_retries: int = Field(default=3, ge=0, le=20)
    # First back-off between attempts, doubled each time: right after a stop the controller often
    # refuses the first reconnect for a fraction of a second.
    connect_backoff_s: float = Field(default=0.25, ge=0, le=5)
    # ur-rtde's robot-side watchdog: the script stops the arm when our kicks come slower than this.
    # 10 Hz tolerates a 100 ms stall (GC, page fault) yet stops well within one hand-zone length.
    watchdog_min_hz: float = Field(default=10.0, gt=0, le=500)
    # Deceleration of servoStop (m/s^2): the datasheet's default tool deceleration.
    servo_stop_decel_mps2: float = Field(default=10.0, gt=0, le=40)


# The ``robot`` section: one class per backend, chosen by ``type``.
RobotConfig = backends(SimRobotConfig, URRtdeConfig)


class MotionLimits(Section):
    """Cartesian limits of the Ruckig trajectory (translation and rotation)."""

    # The top speed of the motions toward a person: the approach, the grasp and the retract.
    max_speed_mps: float = Field(default=0.6, gt=0, le=1.5)
    # The top speed of the motions away from people (the carry to the table, the way home): about
    # a UR5's practical Cartesian limit. The hand zone's braking curve still caps every motion
    # near a hand (it allows 1 m/s only from about 0.6 m away with the defaults).
    free_space_speed_mps: float = Field(default=1.0, gt=0, le=1.5)
    max_accel_mps2: float = Field(default=2.5, gt=0, le=10)
    max_jerk_mps3: float = Field(default=30.0, gt=0, le=500)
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
    # The envelope: no TCP motion is ever faster (control.limits.free_space_speed_mps is capped by
    # it). Near a hand the braking curve below sets the speed: at the zone's edge it is
    # hand_slow_speed_mps, the order of ISO/TS 15066 guidance for transient contact with a hand.
    max_tcp_speed_mps: float = Field(default=1.0, gt=0, le=1.5)
    # Within this distance of the nearest hand point the speed cap falls along a braking curve ... (inside the
    # 0.15 m standoff, so the arm reaches the standoff at full speed and slows for the grasp)
    hand_slow_zone_m: float = Field(default=0.12, ge=0, le=1.0)
    # ... from this speed at the zone's edge (ISO 10218-1's reduced speed, 250 mm/s) ...
    hand_slow_speed_mps: float = Field(default=0.25, gt=0, le=1.0)
    # ... to zero at this distance (the gripper pad thickness plus perception noise).
    hand_stop_m: float = Field(default=0.02, ge=0, le=0.5)
    # A tracking setpoint older than this makes the arm decelerate to a stop (watchdog).
    setpoint_max_age_s: float = Field(default=0.3, gt=0, le=5)
    # Hand points older than this are reported stale (a safety event); the zone keeps using the
    # last known points, because a perception stall must never make the arm faster near a hand.
    hand_points_max_age_s: float = Field(default=1.0, gt=0, le=10)
    # With near_hand_ok (the grasp pose itself) the cap inside hand_stop_m stays at this creep
    # speed instead of zero: contact with the fingers at 5 cm/s is harmless and is the point
    # (quasi-static contact with a hand, ISO/TS 15066, is limited by force, not speed).
    near_hand_speed_mps: float = Field(default=0.05, ge=0, le=0.2)
    # Outside the hand zone the cap is the speed that can brake to hand_slow_speed_mps at the
    # zone's edge at this deceleration (after the reaction allowance for the jerk ramp and two
    # cycles), so the arm enters the zone already slow: 40 % of max_accel_mps2, the rest is margin.
    # A motion receding from the hand may go as fast as braking at max_accel_mps2 itself allows
    # (control.hand_zone), so it can still brake in time should it turn toward the hand.
    hand_brake_decel_mps2: float = Field(default=1.0, gt=0, le=10)
    # The hand's approach toward the arm, measured between its point sets, counts up to this
    # speed (ISO 13855's hand speed, 2 m/s): the zone takes that much more way off the distance.
    hand_max_speed_mps: float = Field(default=2.0, ge=0, le=5)
    # Measured TCP more than this from the command for longer than tracking_error_time_s: the arm
    # is not following (servo commands report success as soon as they are sent), so hold. The
    # margin covers the servo lookahead lag (0.6 m/s x 0.2 s = 0.12 m).
    tracking_error_m: float = Field(default=0.15, gt=0, le=1.0)
    tracking_error_time_s: float = Field(default=0.5, gt=0, le=5)

    @model_validator(mode="after")
    def _zones(self) -> "SafetyConfig":
        if self.hand_stop_m > self.hand_slow_zone_m:
            raise ValueError("hand_stop_m must not exceed hand_slow_zone_m")
        return self


class ControlConfig(Section):
    limits: MotionLimits = MotionLimits()
    # Overruns: a cycle longer than this multiple of the period is counted as an overrun.
    overrun_factor: float = Field(default=1.5, gt=1.0, le=10)
    # "Settled": trajectory finished and the measured TCP slower than these (noise of a still arm).
    settle_speed_mps: float = Field(default=0.005, gt=0, le=0.1)
    settle_angular_speed_rps: float = Field(default=0.02, gt=0, le=0.5)
    # The simulator's periodic sleep wakes this long before the deadline and spins the rest: the
    # kernel's wake-up is late by up to a few hundred us, spinning is not (0.5 ms measured enough
    # with SCHED_FIFO on a 2-core machine; more only burns CPU).
    spin_s: float = Field(default=0.0005, ge=0, le=0.01)
    # SCHED_FIFO priority for the control thread (0 = leave the scheduler alone). Needs root or
    # CAP_SYS_NICE (rtprio in limits.conf); without it a warning is logged and the thread runs at
    # normal priority, where a busy perception worker makes the 500 Hz period jitter by ~4 ms p99.
    realtime_priority: int = Field(default=50, ge=0, le=99)
    # Python's GIL switch interval (s) set when the arm starts; None leaves it. The default 5 ms
    # lets a busy perception thread delay the control thread by a whole 500 Hz period and more.
    gil_switch_interval_s: float | None = Field(default=0.0005, gt=0, le=0.01)
    # Cycle statistics keep the last this many cycles (10 min at 500 Hz).
    stats_window: int = Field(default=300_000, ge=100, le=10_000_000)
    # A repeated safety intervention of one kind is reported at most once per this interval.
    event_repeat_s: float = Field(default=1.0, gt=0, le=60)
    # close() lets the arm decelerate within the limits for at most this long before servoStop.
    stop_timeout_s: float = Field(default=2.0, gt=0, le=10)


class _GripperCommon(Section):
    """The keys of every gripper backend."""

    stroke_m: float = Field(default=0.085, gt=0, le=0.2)
    # A move (open or grasp) must end within this time; the 2F-85 strokes in under 1 s at full speed.
    timeout_s: float = Field(default=3.0, gt=0, le=30)


class SimGripperConfig(_GripperCommon):
    """``gripper.type: sim``: the 2F-85 of the simulated world, else one that closes on nothing."""

    type: Literal["sim"] = "sim"
    # Simulated finger travel time from open to closed.
    sim_stroke_time_s: float = Field(default=0.6, gt=0, le=10)

    @property
    def closing_speed_mps(self) -> float:
        """How fast the simulated opening shrinks while the fingers close freely (m/s)."""
        return self.stroke_m / self.sim_stroke_time_s


class RobotiqURCapConfig(_GripperCommon):
    """``gripper.type: robotiq_urcap``: a Robotiq 2F-85 on the URCap's socket."""

    type: Literal["robotiq_urcap"] = "robotiq_urcap"
    host: str = "127.0.0.1"
    port: int = Field(default=63352, ge=1, le=65535)
    # Calibrated register positions of fully open and fully closed (0-255).
    open_pos: int = Field(default=0, ge=0, le=255)
    closed_pos: int = Field(default=230, ge=0, le=255)
    speed: int = Field(default=255, ge=0, le=255)
    force: int = Field(default=100, ge=0, le=255)
    # Activation (reset, then ACT 1 until STA 3) takes a few seconds on the real gripper.
    activate_timeout_s: float = Field(default=8.0, gt=0, le=60)
    # TCP connect and per-reply time-out of the URCap socket.
    connect_timeout_s: float = Field(default=2.0, gt=0, le=30)
    # Status polling interval while waiting for a move; the URCap updates at about 100 Hz.
    poll_interval_s: float = Field(default=0.01, gt=0, le=1)

    @model_validator(mode="after")
    def _positions(self) -> "RobotiqURCapConfig":
        if self.closed_pos <= self.open_pos:
            raise ValueError(f"closed_pos {self.closed_pos} must be above open_pos {self.open_pos}")
        return self


# The ``gripper`` section: one class per backend, chosen by ``type``.
GripperConfig = backends(SimGripperConfig, RobotiqURCapConfig)
