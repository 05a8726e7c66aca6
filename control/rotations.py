"""Rotation-vector conversions fast enough for every control cycle.

``scipy.spatial.transform.Rotation`` costs ~100 us per conversion of a single matrix, a twentieth
of a 500 Hz period; these scalar versions cost a few microseconds. Near a half turn the axis is
badly conditioned in the antisymmetric part, so that case goes to scipy (it is rare: the error is
re-based on the commanded orientation every cycle).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

# Below this angle (rad) sin(theta)/theta is replaced by its series; above pi minus this the
# antisymmetric part no longer gives the axis reliably.
SMALL_ANGLE_RAD = 1e-6
NEAR_PI_RAD = 1e-3


def rotvec_from_matrix(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector (axis times angle, |v| <= pi) of a rotation matrix."""
    r = R.tolist()
    c = max(-1.0, min(1.0, (r[0][0] + r[1][1] + r[2][2] - 1.0) * 0.5))
    theta = math.acos(c)
    if theta > math.pi - NEAR_PI_RAD:
        return Rotation.from_matrix(R).as_rotvec()
    w = (r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1])
    k = 0.5 + theta * theta / 12.0 if theta < SMALL_ANGLE_RAD else theta / (2.0 * math.sin(theta))
    return np.array((w[0] * k, w[1] * k, w[2] * k))


def matrix_from_rotvec(v: NDArray[np.float64] | list[float]) -> NDArray[np.float64]:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < SMALL_ANGLE_RAD:
        # First order plus the symmetric second-order term keeps it orthonormal to ~1e-12.
        return np.array(
            [
                [1.0 - 0.5 * (y * y + z * z), -z + 0.5 * x * y, y + 0.5 * x * z],
                [z + 0.5 * x * y, 1.0 - 0.5 * (x * x + z * z), -x + 0.5 * y * z],
                [-y + 0.5 * x * z, x + 0.5 * y * z, 1.0 - 0.5 * (x * x + y * y)],
            ]
        )
    kx, ky, kz = x / theta, y / theta, z / theta
    s, c = math.sin(theta), math.cos(theta)
    t = 1.0 - c
    return np.array(
        [
            [c + kx * kx * t, kx * ky * t - kz * s, kx * kz * t + ky * s],
            [ky * kx * t + kz * s, c + ky * ky * t, ky * kz * t - kx * s],
            [kz * kx * t - ky * s, kz * ky * t + kx * s, c + kz * kz * t],
        ]
    )


def orthonormalize(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation nearest ``R`` (polar decomposition). Raises ``ValueError`` for a reflection
    or a degenerate matrix."""
    U, s, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64).reshape(3, 3))
    if s[-1] < 1e-6 or np.linalg.det(U @ Vt) < 0:
        raise ValueError("the rotation part of the pose is degenerate or a reflection")
    return U @ Vt
