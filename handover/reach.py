"""The grasp selector's reach test, shared by the real and the MuJoCo cell's assembly."""

from __future__ import annotations

from collections.abc import Callable

from core.types import Mat4
from handover.config import HandoverConfig


def reachable_check(cfg: HandoverConfig) -> Callable[[Mat4], bool]:
    """An IK check for the grasp selector: a pose the arm has any solution for."""
    from control.kinematics import ik_all

    model, tcp = cfg.robot.model, cfg.robot.tcp_offset_m
    return lambda T: len(ik_all(T, model, tcp)) > 0
