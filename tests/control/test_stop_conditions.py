"""Motions as values and their stop conditions, evaluated by the control thread at its own rate.

The arm under test is the real ``ServoArm`` (its control thread, Ruckig, the envelope) over a fake
robot at the edge: a Cartesian robot that goes exactly where it is servoed, on a real 125 Hz clock,
pressing into a stiff table below it. It logs every read and every servo command in order, so a
test can tell in which cycle the force crossed the limit and what was sent in that same cycle.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from control.backends.base import RobotBackend, RobotSample
from control.config import ControlConfig, SafetyConfig
from control.motion import Motion, StopCondition, StopKind
from control.servo import ServoArm
from control.timing import PeriodicSleeper
from tests.control.conftest import BOX, offset, wait_until

STIFFNESS_N_PER_M = 15000.0


class TableRobot(RobotBackend):
    """A Cartesian robot that reaches every servo pose at once, above a table at ``table_z_m``."""

    def __init__(self, T_start: np.ndarray, table_z_m: float, rate_hz: float = 125.0) -> None:
        self.period_s = 1.0 / rate_hz
        self.name = "TableRobot"
        self.T = T_start.copy()
        self.table_z_m = table_z_m
        self.log: list[tuple[str, np.ndarray]] = []  # ("read", pose and force) / ("servo", pose), in order
        self._lock = threading.Lock()
        self._sleeper = PeriodicSleeper(self.period_s)

    def force(self, T: np.ndarray) -> np.ndarray:
        return np.array([0.0, 0.0, STIFFNESS_N_PER_M * max(0.0, self.table_z_m - float(T[2, 3]))])

    def connect(self) -> None:
        pass

    def read(self) -> RobotSample:
        with self._lock:
            T = self.T.copy()
            self.log.append(("read", T))
        return RobotSample(T_base_tcp=T, joints_rad=np.zeros(6), tcp_force_base_n=self.force(T))

    def servo(self, T_base_tcp: np.ndarray) -> bool:
        with self._lock:
            self.T = np.array(T_base_tcp, dtype=float)
            self.log.append(("servo", self.T.copy()))
        return True

    def servo_stop(self) -> bool:
        return True

    def begin_cycle(self) -> None:
        pass

    def end_cycle(self) -> None:
        self._sleeper.wait()

    def disconnect(self) -> None:
        pass


T_START = np.array([[1.0, 0.0, 0.0, 0.40], [0.0, -1.0, 0.0, 0.10], [0.0, 0.0, -1.0, 0.30], [0.0, 0.0, 0.0, 1.0]])


def _descend(stop: StopCondition | None, *, table_below_m: float = 0.01, speed_factor: float = 0.2):
    robot = TableRobot(T_START, table_z_m=float(T_START[2, 3]) - table_below_m)
    arm = ServoArm(robot, ControlConfig(), SafetyConfig(workspace=BOX))
    arm.start()
    return robot, arm, Motion(offset(T_START, [0.0, 0.0, -0.05]), stamp_s=time.monotonic(),
                              speed_factor=speed_factor, stop=stop)


def test_a_force_stop_holds_the_arm_in_the_cycle_the_force_crosses_the_limit() -> None:
    limit_n = 5.0
    robot, arm, motion = _descend(StopCondition.force_above(limit_n, 0.0))
    try:
        arm.move(motion)
        assert wait_until(lambda: arm.state().stopped_by is not None, 3.0), "the stop condition never fired"
        time.sleep(0.2)  # 25 more cycles: the arm must stay where it stopped
        st = arm.state()
        log = list(robot.log)
    finally:
        arm.close()
    reads = [i for i, (kind, _) in enumerate(log) if kind == "read"]
    first = next(i for i in reads if robot.force(log[i][1])[2] >= limit_n)
    # The command sent in that very cycle is the measured pose: no cycle of deceleration on, and
    # every later command holds there.
    sent_after = [T for kind, T in log[first:] if kind == "servo"]
    assert sent_after, "no command after the crossing"
    assert np.allclose(sent_after[0][:3, 3], log[first][1][:3, 3], atol=1e-9)
    assert all(np.allclose(T[:3, 3], log[first][1][:3, 3], atol=1e-9) for T in sent_after)
    # The previous cycle's command was still on its way down (the stop is what ended it).
    before = [T for kind, T in log[:first] if kind == "servo"]
    assert float(before[-1][2, 3]) < float(before[-2][2, 3])
    report = st.stopped_by
    assert report is not None and report.condition == motion.stop
    # One cycle's travel past the limit at 0.12 m/s is under a millimetre: the push stays near it.
    assert limit_n <= report.push_n < limit_n + STIFFNESS_N_PER_M * 0.12 / 125 + 1e-6
    assert st.tcp_speed_mps < 1e-6 and not np.allclose(st.T_base_tcp, T_START)


def test_without_a_stop_condition_the_same_descent_presses_on() -> None:
    robot, arm, motion = _descend(None)
    try:
        arm.move(motion)
        assert wait_until(lambda: arm.state().settled and arm.state().T_base_tcp[2, 3] < T_START[2, 3] - 0.049, 3.0)
        assert arm.state().stopped_by is None
        assert float(robot.force(arm.state().T_base_tcp)[2]) > 500.0  # 4 cm into the table
    finally:
        arm.close()


def test_a_new_motion_or_a_hold_clears_the_report() -> None:
    robot, arm, motion = _descend(StopCondition.force_above(5.0))
    try:
        arm.move(motion)
        assert wait_until(lambda: arm.state().stopped_by is not None, 3.0)
        up = dataclasses.replace(motion, T_base_tcp=T_START, stop=None)
        arm.move(up)
        # At once, not a cycle later: the state machine reads the state right after its move, and
        # the last cycle's snapshot saying "stopped" ended the set-down's easing off before it began.
        assert arm.state().stopped_by is None
        assert wait_until(lambda: arm.state().settled and np.allclose(arm.state().T_base_tcp[:3, 3], T_START[:3, 3], atol=1e-3), 3.0)
        arm.move(motion)
        assert wait_until(lambda: arm.state().stopped_by is not None, 3.0)
        arm.hold()
        assert arm.state().stopped_by is None
        t_held = arm.state().t_s
        assert wait_until(lambda: arm.state().t_s > t_held, 0.5)  # and after the next cycle too
        assert arm.state().stopped_by is None
    finally:
        arm.close()


def test_stop_conditions_compare_the_size_of_the_change_from_the_tare() -> None:
    above = StopCondition.force_above(5.0, tare_n=-10.0)
    assert above.kind is StopKind.FORCE_ABOVE
    assert above.check(None) is None  # no reading: never fires
    assert above.check(np.array([0.0, 0.0, -12.0])) is None
    assert above.check(np.array([0.0, 0.0, -15.0])) == pytest.approx(5.0)
    assert above.check(np.array([0.0, 0.0, -4.0])) == pytest.approx(6.0)  # either sign
    below = StopCondition.force_below(2.5, tare_n=0.0)
    assert below.check(np.array([0.0, 0.0, 3.0])) is None
    assert below.check(np.array([0.0, 0.0, 2.0])) == pytest.approx(2.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="positive finite limit"):
            StopCondition.force_above(bad)


def test_a_motion_is_an_immutable_value() -> None:
    T = T_START.copy()
    m = Motion(T, stamp_s=1.0, v_base_mps=[0.0, 0.1, 0.0], tracking=True)
    T[0, 3] = 9.0  # the caller's array is not the motion's
    assert m.T_base_tcp[0, 3] == pytest.approx(0.40)
    with pytest.raises(ValueError):
        m.T_base_tcp[0, 3] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.speed_factor = 0.5  # type: ignore[misc]
    assert m.speed_factor == 1.0 and m.stop is None and not m.free_space
    for kw in ({"stamp_s": float("nan")}, {"speed_factor": -0.1}, {"speed_factor": float("nan")},
               {"v_base_mps": [0.0, float("inf"), 0.0]}):
        with pytest.raises(ValueError):
            Motion(T_START, **{"stamp_s": 1.0, **kw})
    with pytest.raises(ValueError, match="finite 4x4"):
        Motion(np.eye(3), stamp_s=1.0)
