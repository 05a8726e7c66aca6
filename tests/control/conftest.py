"""Shared set-up of the control tests: a simulated UR5 at 125 Hz in a known workspace box."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from core.configbase import backend_config
from control.config import ControlConfig, RobotConfig, SafetyConfig, WorkspaceBox
from control.factory import make_arm
from control.servo import ServoArm

# The start pose: TCP at about (0.349, 0.109, 0.235), tool pointing down.
Q0 = [math.pi, -1.9, 1.9, -1.57, -1.57, 0.0]
BOX = WorkspaceBox(min_m=[0.10, -0.40, 0.05], max_m=[0.70, 0.50, 0.70])


def sim_arm(*, robot: dict | None = None, control: dict | None = None, safety: dict | None = None) -> ServoArm:
    r = dict(type="sim", model="ur5", rate_hz=125.0, sim_start_joints_rad=Q0)
    r.update(robot or {})
    s = dict(workspace=BOX)
    s.update(safety or {})
    return make_arm(backend_config(RobotConfig, **r), ControlConfig(**(control or {})), SafetyConfig(**s))  # type: ignore[arg-type]


@pytest.fixture
def arm_factory() -> Iterator[Callable[..., ServoArm]]:
    arms: list[ServoArm] = []

    def make(**kw: dict) -> ServoArm:
        arm = sim_arm(**kw)
        arms.append(arm)
        arm.start()
        return arm

    yield make
    for a in arms:
        a.close()


def wait_until(pred: Callable[[], bool], timeout_s: float, poll_s: float = 0.004) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return pred()


def offset(T: np.ndarray, dp: list[float]) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = T[:3, 3] + np.asarray(dp)
    return out
