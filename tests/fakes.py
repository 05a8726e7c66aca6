"""Fakes at the edges for the state-machine tests: an arm, a gripper and a scripted perception feed.

They are test doubles only; the application's real backends live in control/ and sim/.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from control.interface import Arm, ArmState, GripResult, Gripper, SafetyEvent, SafetyStatus
from control.motion import Motion
from core.geometry import rotation_error, standoff_pose
from core.types import HandoverTarget, Mat4
from scipy.spatial.transform import Rotation


class FakeArm(Arm):
    """Moves its TCP straight toward the setpoint at ``speed_mps`` whenever its state is read."""

    def __init__(self, T_start: Mat4, *, speed_mps: float = 2.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.T = T_start.copy()
        self.target = T_start.copy()
        self.speed_mps = speed_mps
        self.clock = clock
        self._t = clock()
        self.safety = SafetyStatus.NORMAL
        self.fault = ""
        self.started = False
        self.closed = False
        self.holds = 0
        self.targets: list[tuple[Mat4, bool]] = []  # (pose, near_hand_ok) of every motion
        self.motions: list[Motion] = []
        self.hand_points: np.ndarray | None = None
        self.log: list[str] = []
        self.speed_factors: list[float] = []
        # A table the TCP can press on (the force a wrist sensor reads): below table_contact_z_m
        # it pushes up with table_stiffness_n_per_m; None: the arm measures no force.
        self.table_contact_z_m: float | None = None
        self.table_stiffness_n_per_m = 2000.0
        self._lock = threading.Lock()

    def start(self) -> None:
        self.started = True

    def move(self, motion: Motion) -> Mat4:
        """Takes the motion's target and speed factor; its stop condition is ignored (an arm
        without stop conditions: the state machine's own check at its tick rate stops it)."""
        with self._lock:
            self.target = np.array(motion.T_base_tcp, dtype=float)
            self.targets.append((self.target.copy(), motion.near_hand_ok))
            self.motions.append(motion)
            self.speed_factors.append(min(1.0, max(0.0, float(motion.speed_factor))))
        return self.target.copy()

    def set_hand_points(self, points_base, stamp_s):
        self.hand_points = points_base

    def hold(self) -> None:
        with self._lock:
            self.holds += 1
            self.target = self.T.copy()
        self.log.append("hold")

    def _advance(self) -> float:
        now = self.clock()
        dt = max(0.0, now - self._t)
        self._t = now
        if self.safety is not SafetyStatus.NORMAL:
            return 0.0
        step = self.speed_mps * (self.speed_factors[-1] if self.speed_factors else 1.0) * dt
        d = self.target[:3, 3] - self.T[:3, 3]
        n = float(np.linalg.norm(d))
        frac = 1.0 if n <= step else step / n
        self.T[:3, 3] += d * frac
        rv = rotation_error(self.target[:3, :3], self.T[:3, :3])
        self.T[:3, :3] = Rotation.from_rotvec(rv * min(1.0, frac if n > 0 else 1.0)).as_matrix() @ self.T[:3, :3]
        return n * frac / dt if dt > 0 else 0.0

    def state(self) -> ArmState:
        with self._lock:
            speed = self._advance()
            settled = bool(np.allclose(self.T, self.target, atol=1e-6))
            force = None
            if self.table_contact_z_m is not None:
                depth = max(0.0, self.table_contact_z_m - float(self.T[2, 3]))
                force = np.array([0.0, 0.0, self.table_stiffness_n_per_m * depth])
            return ArmState(t_s=self.clock(), T_base_tcp=self.T.copy(), T_base_cmd=self.target.copy(),
                            tcp_speed_mps=speed, settled=settled, safety=self.safety, fault=self.fault,
                            tcp_force_base_n=force)

    def drain_events(self) -> list[SafetyEvent]:
        return []

    def stats(self) -> dict[str, float]:
        return {"cycles": 0}

    def close(self) -> None:
        self.log.append("close")
        self.closed = True


class FakeGripper(Gripper):
    """Closes in ``stroke_s``; ``holds`` says whether it finds an object each time it closes."""

    def __init__(self, *, holds: Callable[[], bool] = lambda: True, stroke_s: float = 0.05,
                 object_width_m: float = 0.07, closing_speed_mps: float | None = None) -> None:
        self.holds = holds
        self.stroke_s = stroke_s
        self.object_width_m = object_width_m
        self._closing_speed_mps = closing_speed_mps
        self._width = 0.085
        self.commands: list[str] = []
        self.fault_on_grasp = False

    def activate(self) -> None:
        self.commands.append("activate")

    def open(self) -> GripResult:
        self.commands.append("open")
        time.sleep(self.stroke_s)
        self._width = 0.085
        return GripResult(False, self._width)

    def grasp(self) -> GripResult:
        self.commands.append("grasp")
        time.sleep(self.stroke_s)
        if self.fault_on_grasp:
            from core.errors import HardwareError
            raise HardwareError("gripper fault 0x0A: check the gripper cable")
        held = self.holds()
        self._width = self.object_width_m if held else 0.0
        return GripResult(held, self._width)

    def width_m(self) -> float:
        return self._width

    def closing_speed_mps(self) -> float | None:
        return self._closing_speed_mps

    def close(self) -> None:
        self.commands.append("close")


def side_grasp_target(p_base: np.ndarray, *, t_s: float, frame_index: int, standoff_m: float = 0.15,
                      valid: bool = True, reason: str = "") -> HandoverTarget:
    """A target for an object at ``p_base``, grasped from the robot side (approach along +x)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # z (approach) = +x
    T[:3, 3] = p_base
    S = standoff_pose(T, standoff_m)
    hand = p_base + np.array([[0.06, 0.0, -0.03], [0.07, 0.02, 0.0]])
    if not valid:
        return HandoverTarget(t_s=t_s, frame_index=frame_index, valid=False, reason=reason or "no pair")
    return HandoverTarget(t_s=t_s, frame_index=frame_index, valid=True, T_base_grasp=T, T_base_standoff=S,
                          width_m=0.07, object_centroid_base=p_base.copy(), hand_points_base=hand,
                          centroid_checked=True)
