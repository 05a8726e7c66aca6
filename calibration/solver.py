"""Hand-eye solve (AX = XB) with ``cv2.calibrateHandEye``, Tsai made safe near 180 deg.

Frames: the robot reports ``T_base_tcp``; PnP gives ``T_cam_board``.

- eye-to-hand (camera on a tripod, board on the gripper): OpenCV is given the inverted robot poses
  ``T_tcp_base`` as "gripper to base" and returns ``T_base_cam`` as "camera to gripper".
- eye-in-hand (camera on the wrist, board on the table): OpenCV is given ``T_base_tcp`` and returns
  ``T_tcp_cam``.

Tsai-Lenz parameterises the rotation sought by ``tan(theta/2) * axis``, which is singular at
theta = 180 deg: exactly what a tripod camera facing the robot gives (OpenCV 4.10 and 5.1 return
a transform off by up to a metre on exact data there). ``solve_handeye(method="tsai")`` therefore
solves in an auxiliary frame ``g'`` = ``A g`` with a known rotation ``A`` (the robot poses become
``G_i A^-1`` and the answer ``A X``), chosen so that the rotation sought there is small, and undoes
``A`` afterwards; ``raw_opencv`` is the unguarded call, kept to show the difference.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from core.geometry import rotation_angle
from core.types import Mat4, invert

logger = logging.getLogger(__name__)

Setup = Literal["eye-to-hand", "eye-in-hand"]
METHODS: dict[str, int] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
# In the auxiliary frame the rotation sought is brought below this (Tsai is well conditioned there).
TSAI_SAFE_ANGLE_RAD = np.deg2rad(90.0)
# Candidate auxiliary rotations: identity and quarter turns about each axis. For any rotation X,
# one of them leaves A X at most 132 deg from identity, where Tsai is usable for a first estimate.
_CANDIDATES = [np.eye(3)] + [Rotation.from_rotvec(np.pi / 2 * np.eye(3)[k]).as_matrix() for k in range(3)]


class SolveError(ValueError):
    """The hand-eye solve failed (degenerate motions or OpenCV refused)."""


def opencv_inputs(T_base_tcp: Sequence[Mat4], setup: Setup) -> list[Mat4]:
    """The "gripper to base" transforms OpenCV expects for ``setup``."""
    if setup == "eye-to-hand":
        return [invert(T) for T in T_base_tcp]
    return [np.asarray(T, np.float64) for T in T_base_tcp]


def raw_opencv(G: Sequence[Mat4], T_cam_board: Sequence[Mat4], method: str) -> Mat4:
    """``cv2.calibrateHandEye`` as is: X ("camera to gripper") from the OpenCV inputs ``G``.

    Raises ``SolveError`` when OpenCV raises or returns a non-finite transform.
    """
    try:
        R, t = cv2.calibrateHandEye([g[:3, :3] for g in G], [g[:3, 3] for g in G],
                                    [v[:3, :3] for v in T_cam_board], [v[:3, 3] for v in T_cam_board],
                                    method=METHODS[method])
    except cv2.error as exc:
        raise SolveError(f"OpenCV's {method} hand-eye solve failed ({str(exc).strip().splitlines()[-1]})") from None
    X = np.eye(4)
    X[:3, :3] = np.asarray(R, np.float64)
    X[:3, 3] = np.asarray(t, np.float64).ravel()
    if not np.all(np.isfinite(X)):
        raise SolveError(f"OpenCV's {method} hand-eye solve returned NaN (the robot motions are degenerate)")
    # Re-orthonormalise (Tsai's and Andreff's rotations are orthonormal only to rounding).
    U, _, Vt = np.linalg.svd(X[:3, :3])
    X[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return X


def _in_aux_frame(G: Sequence[Mat4], T_cam_board: Sequence[Mat4], method: str, A: np.ndarray) -> Mat4:
    A4 = np.eye(4)
    A4[:3, :3] = A
    X_aux = raw_opencv([g @ invert(A4) for g in G], T_cam_board, method)
    return invert(A4) @ X_aux


def consistency(G: Sequence[Mat4], T_cam_board: Sequence[Mat4], X: Mat4) -> float:
    """RMS spread of the board pose in its static frame through ``X`` (m + 0.1 m per rad)."""
    Z = [g @ X @ v for g, v in zip(G, T_cam_board)]  # T_base_cv-frame_board: constant when X is right
    pos = np.array([z[:3, 3] for z in Z])
    rot = Rotation.from_matrix(np.array([z[:3, :3] for z in Z]))
    mean_rot = rot.mean()
    ang = (mean_rot.inv() * rot).magnitude()
    return float(np.sqrt(np.mean(np.sum((pos - pos.mean(axis=0)) ** 2, axis=1))) + 0.1 * np.sqrt(np.mean(ang**2)))


def solve_handeye(T_base_tcp: Sequence[Mat4], T_cam_board: Sequence[Mat4], setup: Setup, method: str, *,
                  near: Mat4 | None = None) -> Mat4:
    """X = ``T_base_cam`` (eye-to-hand) or ``T_tcp_cam`` (eye-in-hand) by ``method``.

    Tsai is solved in an auxiliary frame where the rotation sought is small: first in each candidate
    frame (the most self-consistent estimate wins), then once more in the frame that turns that
    estimate to identity. ``near``, an answer known to be close (the full data's, when solving a
    bootstrap resample), skips the search: Tsai is solved once, in the frame that turns ``near``
    to identity, which is where the search would end. Raises ``SolveError``.
    """
    if method not in METHODS:
        raise SolveError(f"unknown hand-eye method {method!r}; known: {', '.join(METHODS)}")
    G = opencv_inputs(T_base_tcp, setup)
    if method != "tsai":
        return raw_opencv(G, T_cam_board, method)
    if near is not None:
        return _in_aux_frame(G, T_cam_board, method, near[:3, :3].T)
    best: tuple[float, Mat4] | None = None
    for A in _CANDIDATES:
        try:
            X = _in_aux_frame(G, T_cam_board, method, A)
        except SolveError:
            continue
        score = consistency(G, T_cam_board, X)
        if best is None or score < best[0]:
            best = (score, X)
    if best is None:
        raise SolveError("OpenCV's tsai hand-eye solve failed in every auxiliary frame (the robot motions are degenerate)")
    X0 = best[1]
    X = _in_aux_frame(G, T_cam_board, method, X0[:3, :3].T)
    logger.debug("tsai: first estimate %.1f deg from identity, solved again in its frame (%.3f deg change)",
                 np.rad2deg(rotation_angle(X0[:3, :3], np.eye(3))), np.rad2deg(rotation_angle(X0[:3, :3], X[:3, :3])))
    return X if consistency(G, T_cam_board, X) <= best[0] * 1.001 + 1e-12 else X0


def _delta(p: np.ndarray) -> Mat4:
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(p[:3]).as_matrix()
    D[:3, 3] = p[3:6]
    return D


def refine(X: Mat4, Z: Mat4, G: Sequence[Mat4], object_points: Sequence[np.ndarray], image_points: Sequence[np.ndarray],
           K: np.ndarray, dist: np.ndarray, *, loss_scale_px: float = 1.0) -> tuple[Mat4, Mat4]:
    """Joint refinement of X and the static board pose Z by the reprojection error of every corner
    through the chain ``V_i = X^-1 G_i^-1 Z`` (robust soft-L1 loss, ``loss_scale_px``). This is
    the maximum-likelihood estimate for corner noise; the linear method only gives the start.
    Raises ``SolveError`` when the optimiser fails."""
    from scipy.optimize import least_squares

    G_inv = [invert(g) for g in G]
    obj = [np.asarray(o, np.float64).reshape(-1, 1, 3) for o in object_points]
    img = [np.asarray(i, np.float64).reshape(-1, 2) for i in image_points]

    def residuals(p: np.ndarray) -> np.ndarray:
        Xp = X @ _delta(p[:6])
        Zp = Z @ _delta(p[6:])
        X_inv = invert(Xp)
        out = []
        for gi, o, im in zip(G_inv, obj, img):
            V = X_inv @ gi @ Zp
            rvec = cv2.Rodrigues(np.ascontiguousarray(V[:3, :3]))[0]
            px, _ = cv2.projectPoints(o, rvec, V[:3, 3].copy(), K, dist)
            out.append((px.reshape(-1, 2) - im).ravel())
        return np.concatenate(out)

    # Scale: 1 mrad ~ 1 mm at the working distance; x_scale keeps the steps balanced.
    res = least_squares(residuals, np.zeros(12), method="trf", loss="soft_l1", f_scale=loss_scale_px,
                        x_scale=np.full(12, 1e-3), max_nfev=200)
    if not res.success or not np.all(np.isfinite(res.x)):
        raise SolveError(f"the reprojection refinement did not converge ({res.message})")
    return X @ _delta(res.x[:6]), Z @ _delta(res.x[6:])
