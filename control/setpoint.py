"""The control thread's copy of a motion (``Setpoint``), its cycle's speed caps (``Caps``), and the
target clamped into the workspace box. Pure values and computation; nothing here locks or blocks.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.motion import Motion
from control.rotations import orthonormalize
from control.safety import EventLog, clamp_to_box

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Setpoint:
    """A motion as the control thread keeps it: its target orthonormalised and clamped into the box."""

    p_m: NDArray[np.float64]
    R: NDArray[np.float64]
    motion: Motion
    seq: int
    free_space: bool  # the motion's free_space, never for a tracking motion


@dataclass(frozen=True)
class Caps:
    """The speed caps of one cycle: the motion's top speed, the combined factor and the caps."""

    top_mps: float
    factor: float
    lin_mps: float
    ang_rps: float


def clamped_target(motion: Motion, box_lo: NDArray[np.float64], box_hi: NDArray[np.float64],
                   events: EventLog) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The motion's target position clamped into the workspace box (a clamp is reported in
    ``events`` and the log) and its rotation, re-orthonormalised (perception's rotations carry
    rounding, the trajectory must not)."""
    T = motion.T_base_tcp
    R = orthonormalize(T[:3, :3])
    p, clamped = clamp_to_box(T[:3, 3], box_lo, box_hi)
    if np.any(clamped):
        if events.add(
            "workspace_clamp",
            f"setpoint {np.round(T[:3, 3], 3).tolist()} outside the workspace box, clamped to {np.round(p, 3).tolist()}",
            {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3]), "dist_m": float(np.linalg.norm(T[:3, 3] - p))},
        ):
            logger.warning("setpoint %s clamped into the workspace box to %s", np.round(T[:3, 3], 3), np.round(p, 3))
    return p, R
