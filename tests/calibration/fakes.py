"""A fake UR arm and a fake camera that renders the board on the gripper where the arm holds it."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibration.dataset import Intrinsics
from core.types import Mat4, invert
from tests.calibration.synthetic import BOARD, HEIGHT, K_D435, WIDTH, render


class FakeRobot:
    """Holds a TCP pose; moveL jumps there (and records the call). ``drift`` moves it between reads."""

    def __init__(self, T_start: Mat4, *, drift_m: float = 0.0, accepts: bool | None = None) -> None:
        self.T = T_start.copy()
        self.moves: list[tuple[Mat4, float, float]] = []
        self.reads = 0
        self.drift_m = drift_m
        self.accepts = accepts
        self.closed = False

    def tcp_pose(self) -> Mat4:
        self.reads += 1
        T = self.T.copy()
        if self.drift_m:
            self.T[0, 3] += self.drift_m
        return T

    def joints(self) -> NDArray[np.float64] | None:
        return None

    def controller_accepts(self, T_base_tcp: Mat4) -> bool | None:
        return self.accepts

    def move_linear(self, T_base_tcp: Mat4, speed_mps: float, accel_mps2: float) -> None:
        self.moves.append((T_base_tcp.copy(), speed_mps, accel_mps2))
        self.T = T_base_tcp.copy()

    def close(self) -> None:
        self.closed = True


class FakeCamera:
    """A static camera at ``T_base_cam`` seeing the board at ``T_tcp_board`` on the fake robot."""

    def __init__(self, name: str, robot: FakeRobot, T_base_cam: Mat4, T_tcp_board: Mat4) -> None:
        self.name = name
        self.robot = robot
        self.T_base_cam = T_base_cam
        self.T_tcp_board = T_tcp_board
        self.grabs = 0
        self.closed = False

    def intrinsics(self) -> Intrinsics:
        return Intrinsics(K_D435.copy(), np.zeros(5), WIDTH, HEIGHT, {"name": self.name, "serial": "fake"})

    def grab(self) -> NDArray[np.uint8]:
        self.grabs += 1
        V = invert(self.T_base_cam) @ self.robot.T @ self.T_tcp_board
        if V[2, 3] <= 0.05:
            return np.full((HEIGHT, WIDTH, 3), 110, np.uint8)
        return render(V, BOARD)

    def close(self) -> None:
        self.closed = True
