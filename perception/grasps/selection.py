"""Choose the grasp to act on: nearest to the gripper and clear of the hand, reachable, inside the workspace, stable.

Grasps stay in the wrist frame and are moved with the latest wrist pose every frame
(T_base_grasp = T_base_wrist @ T_wrist_grasp), so the choice follows the hand.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from core.geometry import standoff_pose
from core.types import GraspSet, Mat4
from perception.config import GraspConfig
from perception.geometry_utils import is_rigid
from perception.grasps.frames import FLIP_Z, grasps_in_base, rotation_angles

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GraspChoice:
    """The selected grasp (already flipped when the flip is nearer) and its standoff, base frame."""

    index: int  # into the GraspSet
    flipped: bool  # rotated 180 deg about the approach axis relative to the GraspSet's grasp
    T_wrist_grasp: Mat4
    T_base_grasp: Mat4
    T_base_standoff: Mat4
    width_m: float
    score: float
    cost_m: float  # position distance + rotation_weight * angle to the gripper


@dataclass(frozen=True)
class SelectionResult:
    choice: GraspChoice | None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.choice is not None


class GraspSelector:
    """Picks, every frame, the grasp nearest to the current gripper pose and clear of the hand, with hysteresis.

    ``reachable(T_base_tcp) -> bool`` (e.g. an IK check from control) is called lazily, nearest
    grasps first, for the grasp and its standoff; it must be fast and must not block. The
    workspace box (base frame, metres) applies to both positions. ``standoff_m`` is the task's
    standoff distance (``task.standoff_m``) back along the approach axis. The previous choice is kept
    while it stays valid and no other grasp is nearer by more than ``hysteresis_m``. Not
    thread-safe; call ``reset`` at the start of every handover.
    """

    def __init__(
        self,
        cfg: GraspConfig,
        *,
        reachable: Callable[[Mat4], bool] | None = None,
        workspace_min_m: ArrayLike | None = None,
        workspace_max_m: ArrayLike | None = None,
        standoff_m: float = 0.15,
    ) -> None:
        if not np.isfinite(standoff_m) or standoff_m < 0:
            raise ValueError(f"standoff_m must be a non-negative distance, got {standoff_m}")
        self.cfg = cfg
        self.standoff_m = standoff_m
        self.reachable = reachable
        self.ws_min = None if workspace_min_m is None else np.asarray(workspace_min_m, dtype=np.float64).reshape(3)
        self.ws_max = None if workspace_max_m is None else np.asarray(workspace_max_m, dtype=np.float64).reshape(3)
        if self.ws_min is not None and self.ws_max is not None and np.any(self.ws_min >= self.ws_max):
            raise ValueError(f"workspace box: min {self.ws_min} must be below max {self.ws_max} on every axis")
        self._last_T_wrist_grasp: Mat4 | None = None

    def reset(self) -> None:
        """Forget the previous choice (no hysteresis for the first selection of a handover)."""
        self._last_T_wrist_grasp = None

    def select(self, grasps: GraspSet, T_base_wrist: Mat4, T_base_gripper: Mat4,
               hand_room_m: NDArray[np.float64] | None = None) -> SelectionResult:
        """The grasp to act on now, or no choice with a reason. Blocks only for ``reachable`` calls.

        With ``hand_room_m`` (per grasp, its clearance box's distance to the hand: the planner's
        ``hand_room_m``, computed once per plan) a grasp farther from the hand costs less
        (``hand_distance_weight``, up to ``hand_distance_cap_m``)."""
        if len(grasps) == 0:
            return SelectionResult(None, grasps.reason or "no grasp candidates")
        if not is_rigid(T_base_wrist):
            return SelectionResult(None, "the wrist pose is not a finite rigid transform")
        if not is_rigid(T_base_gripper):
            return SelectionResult(None, "the gripper pose is not a finite rigid transform")
        c = self.cfg
        n = len(grasps)
        # Both flips of every grasp: rows 0..n-1 as planned, n..2n-1 rotated 180 deg about z.
        T_wrist = np.concatenate([grasps.T_wrist_grasp, grasps.T_wrist_grasp @ FLIP_Z])
        T_base = grasps_in_base(T_base_wrist, T_wrist)
        cost = (np.linalg.norm(T_base[:, :3, 3] - T_base_gripper[:3, 3], axis=1)
                + c.rotation_weight_m_per_rad * rotation_angles(T_base_gripper[:3, :3], T_base[:, :3, :3]))
        if hand_room_m is not None and c.hand_distance_weight > 0:
            # The clearance box (the open gripper's sweep) is the same for both flips of a grasp.
            room = np.minimum(np.asarray(hand_room_m, dtype=np.float64).reshape(n), c.hand_distance_cap_m)
            cost = cost - c.hand_distance_weight * np.tile(room, 2)
        if c.score_weight_m > 0:
            cost = cost + c.score_weight_m * np.tile(float(np.max(grasps.scores)) - grasps.scores, 2)
        T_standoff = standoff_pose(T_base, self.standoff_m)
        in_ws = self._in_workspace(T_base[:, :3, 3]) & self._in_workspace(T_standoff[:, :3, 3])
        if not np.any(in_ws):
            return SelectionResult(None, f"all {n} grasps (or their standoffs) lie outside the workspace box")

        def valid(i: int) -> bool:
            if not in_ws[i]:
                return False
            return self.reachable is None or (
                bool(self.reachable(T_base[i])) and bool(self.reachable(T_standoff[i])))

        best = next((int(i) for i in np.argsort(cost, kind="stable") if valid(int(i))), None)
        if best is None:
            return SelectionResult(None, f"none of the {n} grasps is reachable")
        chosen = best
        incumbent = self._incumbent(T_wrist)
        if incumbent is not None and incumbent != best and cost[incumbent] <= cost[best] + c.hysteresis_m and valid(incumbent):
            chosen = incumbent
        self._last_T_wrist_grasp = T_wrist[chosen].copy()
        i = chosen % n
        choice = GraspChoice(
            index=i, flipped=chosen >= n, T_wrist_grasp=T_wrist[chosen].copy(), T_base_grasp=T_base[chosen].copy(),
            T_base_standoff=T_standoff[chosen].copy(), width_m=float(grasps.widths_m[i]),
            score=float(grasps.scores[i]), cost_m=float(cost[chosen]),
        )
        return SelectionResult(choice)

    def _in_workspace(self, p: NDArray[np.float64]) -> NDArray[np.bool_]:
        ok = np.ones(p.shape[0], dtype=bool)
        if self.ws_min is not None:
            ok &= np.all(p >= self.ws_min, axis=1)
        if self.ws_max is not None:
            ok &= np.all(p <= self.ws_max, axis=1)
        return ok

    def _incumbent(self, T_wrist: NDArray[np.float64]) -> int | None:
        """Row of the grasp (either flip) that is the previous choice: the nearest one in the wrist
        frame, if within hysteresis_m (a new plan rarely reproduces a grasp exactly)."""
        if self._last_T_wrist_grasp is None:
            return None
        last = self._last_T_wrist_grasp
        d = (np.linalg.norm(T_wrist[:, :3, 3] - last[:3, 3], axis=1)
             + self.cfg.rotation_weight_m_per_rad * rotation_angles(last[:3, :3], T_wrist[:, :3, :3]))
        i = int(np.argmin(d))
        return i if d[i] <= self.cfg.hysteresis_m else None
