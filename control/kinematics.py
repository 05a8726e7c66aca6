"""Forward and analytic inverse kinematics of the UR5 and UR5e (standard DH, public parameters).

The inverse follows the closed-form solution for the UR family (shoulder, wrist 2 and elbow each
have two branches, 8 in all). Scalar ``math`` is used rather than small numpy arrays because the
simulator calls ``ik_nearest`` on the control thread every cycle, where numpy's per-call overhead
on 4x4 matrices costs more than the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.types import Mat4

TWO_PI = 2.0 * math.pi
# UR joints turn +-360 deg; IK solutions are unwrapped into this range nearest the current joints.
JOINT_LIMIT_RAD = TWO_PI
# Below this |sin(q5)| the wrist is singular (axes 4 and 6 aligned): q6 is then kept at its
# current value, which is as good as any other and avoids a spin.
WRIST_SINGULAR_SIN = 1e-9
# Tolerance on acos/asin arguments lost to rounding at the workspace boundary.
ROUNDING_TOL = 1e-9


@dataclass(frozen=True)
class DHParams:
    """Standard Denavit-Hartenberg parameters of one arm (m, rad)."""

    d: tuple[float, float, float, float, float, float]
    a: tuple[float, float, float, float, float, float]
    alpha: tuple[float, float, float, float, float, float]
    # Nominal joint speed of the simulator (the UR5 datasheet's 180 deg/s for every joint).
    max_joint_speed_rps: float = math.pi


_HALF_PI = math.pi / 2.0
UR_DH: dict[str, DHParams] = {
    "ur5": DHParams(
        d=(0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823),
        a=(0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
        alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
    ),
    "ur5e": DHParams(
        d=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
        a=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
        alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
    ),
}


def _params(model: str | DHParams) -> DHParams:
    if isinstance(model, DHParams):
        return model
    try:
        return UR_DH[model]
    except KeyError:
        raise ValueError(f"unknown arm model {model!r}; known: {sorted(UR_DH)}") from None


def _dh(theta: float, d: float, a: float, alpha: float) -> NDArray[np.float64]:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fk(joints_rad: Sequence[float] | NDArray[np.float64], model: str | DHParams = "ur5", tcp_offset_m: float = 0.0) -> Mat4:
    """Pose of the TCP in the base frame; the TCP lies ``tcp_offset_m`` along the flange z axis."""
    p = _params(model)
    q = [float(v) for v in np.asarray(joints_rad, dtype=np.float64).reshape(6)]
    T = np.eye(4)
    for i in range(6):
        T = T @ _dh(q[i], p.d[i], p.a[i], p.alpha[i])
    if tcp_offset_m:
        T[:3, 3] = T[:3, 3] + tcp_offset_m * T[:3, 2]
    return T


def ik_all(T_base_tcp: Mat4, model: str | DHParams = "ur5", tcp_offset_m: float = 0.0, *, q6_hint_rad: float = 0.0) -> NDArray[np.float64]:
    """All analytic solutions (k, 6), k <= 8, angles in (-pi, pi]; (0, 6) when out of reach.

    ``q6_hint_rad`` is used for q6 at a wrist singularity, where any q6 works.
    """
    p = _params(model)
    d1, d4, d5, d6 = p.d[0], p.d[3], p.d[4], p.d[5]
    a2, a3 = p.a[1], p.a[2]
    T = np.asarray(T_base_tcp, dtype=np.float64)
    # Flange pose from the TCP pose: step back along the tool z axis.
    r = T[:3, :3].tolist()
    px = T[0, 3] - tcp_offset_m * r[0][2]
    py = T[1, 3] - tcp_offset_m * r[1][2]
    pz = T[2, 3] - tcp_offset_m * r[2][2]
    # Wrist-2 centre (origin of frame 5).
    p5x = px - d6 * r[0][2]
    p5y = py - d6 * r[1][2]
    rho = math.hypot(p5x, p5y)
    if rho < d4 - ROUNDING_TOL:
        return np.zeros((0, 6))
    c = max(-1.0, min(1.0, d4 / rho)) if rho > 0 else 1.0
    phi = math.atan2(p5y, p5x)
    psi = math.acos(c)
    sols: list[list[float]] = []
    for q1 in (phi + psi + _HALF_PI, phi - psi + _HALF_PI):
        s1, c1 = math.sin(q1), math.cos(q1)
        arg5 = (px * s1 - py * c1 - d4) / d6
        if abs(arg5) > 1.0 + ROUNDING_TOL:
            continue
        base5 = math.acos(max(-1.0, min(1.0, arg5)))
        for q5 in (base5, -base5):
            s5 = math.sin(q5)
            # q6 from the base x and y axes seen from the flange (rows of R as columns of R^T).
            if abs(s5) < WRIST_SINGULAR_SIN:
                q6 = q6_hint_rad
            else:
                # x and y axes of frame 0 expressed in frame 6 are the first two rows of R.
                x0_in6_x, x0_in6_y = r[0][0], r[0][1]
                y0_in6_x, y0_in6_y = r[1][0], r[1][1]
                q6 = math.atan2((-x0_in6_y * s1 + y0_in6_y * c1) / s5, (x0_in6_x * s1 - y0_in6_x * c1) / s5)
            c5, c6, s6 = math.cos(q5), math.cos(q6), math.sin(q6)
            # Joint-5 axis z4 = R_06 @ (-s6, -c6, 0) and x4 = R_06 @ (c5 c6, -c5 s6, -s5), from the
            # last row / first row of R_46 = Rz(q5) Rx(-pi/2) Rz(q6); then origin 4 = origin 5 - d5 z4.
            z4 = [-s6 * r[k][0] - c6 * r[k][1] for k in range(3)]
            x4 = [c5 * c6 * r[k][0] - c5 * s6 * r[k][1] - s5 * r[k][2] for k in range(3)]
            vx = p5x - d5 * z4[0]
            vy = p5y - d5 * z4[1]
            vz = pz - d6 * r[2][2] - d5 * z4[2] - d1
            # Joints 2, 3, 4 turn about z1: a planar arm in the x1-y1 plane of R_01 = Rz(q1) Rx(pi/2).
            x14 = c1 * vx + s1 * vy
            y14 = vz
            q234 = math.atan2(x4[2], c1 * x4[0] + s1 * x4[1])
            arg3 = (x14 * x14 + y14 * y14 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(arg3) > 1.0 + ROUNDING_TOL:
                continue
            base3 = math.acos(max(-1.0, min(1.0, arg3)))
            for q3 in (base3, -base3):
                q2 = math.atan2(y14, x14) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                q4 = q234 - q2 - q3
                sols.append([_wrap(q1), _wrap(q2), _wrap(q3), _wrap(q4), _wrap(q5), _wrap(q6)])
    return np.asarray(sols, dtype=np.float64).reshape(-1, 6)


def ik_nearest(
    T_base_tcp: Mat4,
    q_current_rad: Sequence[float] | NDArray[np.float64],
    model: str | DHParams = "ur5",
    tcp_offset_m: float = 0.0,
) -> NDArray[np.float64] | None:
    """The IK solution nearest ``q_current_rad``, unwrapped within +-2 pi; ``None`` when out of reach.

    Each joint of each branch is shifted by multiples of 2 pi toward the current joint (UR joints
    turn +-360 deg), then the branch with the smallest joint-space distance wins.
    """
    q_cur = np.asarray(q_current_rad, dtype=np.float64).reshape(6)
    sols = ik_all(T_base_tcp, model, tcp_offset_m, q6_hint_rad=float(q_cur[5]))
    if sols.shape[0] == 0:
        return None
    unwrapped = sols + TWO_PI * np.round((q_cur - sols) / TWO_PI)
    # Keep every joint inside its +-2 pi range; shift back by one turn where the unwrap overshot.
    unwrapped = np.where(unwrapped > JOINT_LIMIT_RAD, unwrapped - TWO_PI, unwrapped)
    unwrapped = np.where(unwrapped < -JOINT_LIMIT_RAD, unwrapped + TWO_PI, unwrapped)
    dist = np.linalg.norm(unwrapped - q_cur, axis=1)
    return unwrapped[int(np.argmin(dist))].copy()




def _wrap(angle_rad: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi
