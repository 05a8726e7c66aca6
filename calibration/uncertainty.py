"""How sure a hand-eye answer is: per-axis standard deviations from the reprojection Jacobian.

The refinement's model (``solver.refine``): corner ``k`` of image ``i`` is seen at
``project(X^-1 G_i^-1 Z, P_k)``, with ``X`` and ``Z`` perturbed on the right, ``X @ D(p[:6])`` and
``Z @ D(p[6:])`` (``p`` = rotation vector, translation). For ``X`` = ``T_base_cam`` (eye-to-hand) or
``T_tcp_cam`` (eye-in-hand) a right perturbation is one in the camera frame: rotations about the
camera's axes (x right, y down, z the optical axis) and shifts of its centre along them. The
covariance of ``p`` is ``s^2 (J^T J)^-1`` (``s``: the RMS corner residual), its first six entries
the camera's; this is what 0.3 px of corner noise leaves of the answer, not robot or model errors
(the k-fold held-out error of ``holdout`` sees those). A closed-form answer is not that fit, so
its spread comes from a bootstrap over the samples instead (``bootstrap``).

A tripod camera far from a small board has one weak direction: shifting the camera sideways
while turning it back onto the board (an orbit about the board) changes the image very little.
``advice`` then says which extra views would pin it down: it adds the information of candidate
views (the board turned further about each axis, moved further along each camera axis, brought
closer, the ``--auto`` set with wider shifts) and names those that reduce the weak standard deviation most.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec, project
from core.types import Mat4, invert

if TYPE_CHECKING:
    from calibration.config import CalibrationConfig

logger = logging.getLogger(__name__)

AXES = ("x", "y", "z")
# Resamples of a closed-form answer's bootstrap (one closed-form solve each: 1-10 ms; Tsai is solved near
# the full answer, see solver.solve_handeye's ``near``).
BOOTSTRAP_REPS = 200
# Wider --auto translations tried by ``auto_advice`` (calibration.translation_m allows up to 0.3 m),
# and the share of the planned views that must show the whole board.
TRANSLATIONS_M = (0.15, 0.2, 0.25, 0.3)
VISIBLE_SHARE = 0.8
# Central-difference step of the numerical Jacobian (rad and m): the model is smooth at this scale.
STEP = 1e-6
# Candidate views for the advice: the board turned this much further than the samples already are.
EXTRA_TURN_DEG = 15.0
# ... or moved this far (at least) from the middle sample along a camera axis.
EXTRA_SHIFT_M = 0.15
# A candidate view counts as this many samples (a small cluster of poses around it).
CANDIDATE_WEIGHT = 3
# A view must show every corner at least this far inside the image and the board's face at most this far turned away.
EDGE_PX = 10.0
MAX_VIEW_ANGLE_DEG = 60.0


def _delta(p: NDArray[np.float64]) -> Mat4:
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(p[:3]).as_matrix()
    D[:3, 3] = p[3:6]
    return D


def jacobian(X: Mat4, Z: Mat4, G: Sequence[Mat4], object_points: Sequence[NDArray[np.float64]],
             K: NDArray[np.float64], dist: NDArray[np.float64]) -> NDArray[np.float64]:
    """d(corner pixels)/d(p) at p = 0, one row per corner coordinate (central differences)."""
    G_inv = [invert(g) for g in G]

    def pixels(p: NDArray[np.float64]) -> NDArray[np.float64]:
        Xi = invert(X @ _delta(p[:6]))
        Zp = Z @ _delta(p[6:])
        return np.concatenate([project(Xi @ gi @ Zp, o, K, dist).ravel() for gi, o in zip(G_inv, object_points)])

    n = sum(len(o) for o in object_points) * 2
    J = np.zeros((n, 12))
    for k in range(12):
        e = np.zeros(12)
        e[k] = STEP
        J[:, k] = (pixels(e) - pixels(-e)) / (2.0 * STEP)
    return J


@dataclass(frozen=True)
class Uncertainty:
    """One standard deviation of the camera's pose, per camera axis (x right, y down, z optical axis)."""

    position_mm: tuple[float, float, float]
    rotation_deg: tuple[float, float, float]
    sigma_px: float  # the corner noise the covariance is scaled by
    weakest_position_mm: float  # along the worst-determined direction (the largest eigenvalue)
    weakest_direction: tuple[float, float, float]  # that direction, camera frame (unit)
    correlation: float  # the largest |correlation| between a position and a rotation axis
    source: str = "reprojection Jacobian"

    def to_dict(self) -> dict[str, object]:
        return {"frame": "camera (x right, y down, z optical axis)", "source": self.source,
                "sigma_px": round(float(self.sigma_px), 4),
                "position_mm": [round(float(v), 4) for v in self.position_mm],
                "rotation_deg": [round(float(v), 5) for v in self.rotation_deg],
                "weakest_position_mm": round(float(self.weakest_position_mm), 4),
                "weakest_direction": [round(float(v), 3) for v in self.weakest_direction]}


def covariance(J: NDArray[np.float64], sigma_px: float) -> NDArray[np.float64]:
    """``sigma_px^2 (J^T J)^-1`` (pseudo-inverse: a direction the data leave free gets a huge variance)."""
    return sigma_px**2 * np.linalg.pinv(J.T @ J, rcond=1e-12)


def summarise(C: NDArray[np.float64], sigma_px: float, source: str = "reprojection Jacobian") -> Uncertainty:
    sd = np.sqrt(np.maximum(np.diag(C)[:6], 0.0))
    w, V = np.linalg.eigh(C[3:6, 3:6])
    corr = C[:6, :6] / np.sqrt(np.outer(np.diag(C)[:6], np.diag(C)[:6]) + 1e-300)
    d = V[:, -1] * np.sign(V[np.argmax(np.abs(V[:, -1])), -1])
    return Uncertainty(tuple(float(v) for v in 1000.0 * sd[3:6]),  # type: ignore[arg-type]
                       tuple(float(v) for v in np.rad2deg(sd[:3])), float(sigma_px),  # type: ignore[arg-type]
                       1000.0 * float(np.sqrt(max(w[-1], 0.0))), tuple(float(v) for v in d),  # type: ignore[arg-type]
                       float(np.max(np.abs(corr[:3, 3:6]))), source)


def bootstrap(X: Mat4, solve: Callable[[Sequence[int]], Mat4], n: int, sigma_px: float, *,
              reps: int = BOOTSTRAP_REPS, seed: int = 0) -> Uncertainty:
    """The spread of ``solve`` over resamples (with replacement) of the ``n`` samples, as a right
    perturbation of ``X``: for a closed-form answer, which the Jacobian does not describe (it is not
    the least-squares fit of the corners). ``solve`` may raise ``SolveError`` (that resample is skipped)."""
    from calibration.solver import SolveError

    rng = np.random.default_rng(seed)
    X_inv = invert(X)
    e = []
    for _ in range(reps):
        idx = rng.integers(0, n, n)
        if len(set(idx.tolist())) < 3:
            continue
        try:
            E = X_inv @ solve(idx.tolist())
        except SolveError:
            continue
        e.append(np.concatenate([Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, 3]]))
    C = np.full((12, 12), 0.0)
    C[:6, :6] = np.cov(np.array(e).T) if len(e) > 6 else np.diag(np.full(6, np.inf))
    return summarise(C, sigma_px, f"bootstrap over samples ({len(e)} resamples)")


def estimate(X: Mat4, Z: Mat4, G: Sequence[Mat4], object_points: Sequence[NDArray[np.float64]],
             image_points: Sequence[NDArray[np.float64]], K: NDArray[np.float64],
             dist: NDArray[np.float64]) -> tuple[Uncertainty, NDArray[np.float64]]:
    """The uncertainty of ``(X, Z)`` from the corners it was fitted to, and ``J^T J / s^2`` (the
    information, for ``advice``). ``s`` is the RMS corner residual corrected for the 12 fitted parameters."""
    G_inv = [invert(g) for g in G]
    X_inv = invert(X)
    r = np.concatenate([(project(X_inv @ gi @ Z, o, K, dist) - i).ravel()
                        for gi, o, i in zip(G_inv, object_points, image_points)])
    sigma = float(np.sqrt(r @ r / max(1, r.size - 12)))
    J = jacobian(X, Z, G, object_points, K, dist)
    C = covariance(J, sigma)
    return summarise(C, sigma), (J.T @ J) / sigma**2


def _grid(spec: BoardSpec) -> NDArray[np.float64]:
    return np.array([[i * spec.square_m, j * spec.square_m, 0.0] for j in range(1, spec.squares_y)
                     for i in range(1, spec.squares_x)])


def visible(V: Mat4, spec: BoardSpec, K: NDArray[np.float64], dist: NDArray[np.float64], size: tuple[int, int]) -> bool:
    """Whether every corner of the board at ``V`` = ``T_cam_board`` lies inside the image, facing the camera."""
    grid = _grid(spec)
    pts = grid @ V[:3, :3].T + V[:3, 3]
    if np.any(pts[:, 2] <= 0.05):
        return False
    centre = V[:3, :3] @ spec.centre_m() + V[:3, 3]
    if float(V[:3, 2] @ centre / np.linalg.norm(centre)) < np.cos(np.deg2rad(MAX_VIEW_ANGLE_DEG)):
        return False
    px = project(V, grid, K, dist)
    return bool(np.all((px[:, 0] >= EDGE_PX) & (px[:, 0] <= size[0] - EDGE_PX)
                       & (px[:, 1] >= EDGE_PX) & (px[:, 1] <= size[1] - EDGE_PX)))


@dataclass(frozen=True)
class Candidate:
    what: str  # what to add, in words
    weakest_position_mm: float  # predicted after adding it
    max_rotation_deg: float


def _with(info: NDArray[np.float64], X: Mat4, Z: Mat4, views: Sequence[Mat4], spec: BoardSpec,
          K: NDArray[np.float64], dist: NDArray[np.float64], sigma_px: float, weight: int) -> Uncertainty:
    """The uncertainty after adding ``weight`` samples at each camera-to-board pose in ``views``."""
    grid = _grid(spec)
    G = [Z @ invert(V) @ invert(X) for V in views]  # G_i^-1 = X V_i Z^-1
    J = jacobian(X, Z, G, [grid] * len(G), K, dist)
    C = np.linalg.pinv(info + weight * (J.T @ J) / sigma_px**2, rcond=1e-12)
    return summarise(C, sigma_px)


def _turned(V: Mat4, spec: BoardSpec, axis: NDArray[np.float64], angle_rad: float) -> Mat4:
    """``V`` with the board turned about its own centre (about ``axis`` of the board frame)."""
    C = np.eye(4)
    C[:3, 3] = spec.centre_m()
    R = np.eye(4)
    R[:3, :3] = Rotation.from_rotvec(angle_rad * axis).as_matrix()
    return V @ C @ R @ invert(C)


def _closer(V: Mat4, spec: BoardSpec, factor: float) -> Mat4:
    """``V`` with the board centre moved along its line of sight to ``factor`` times the distance."""
    c = V[:3, :3] @ spec.centre_m() + V[:3, 3]
    out = V.copy()
    out[:3, 3] += (factor - 1.0) * c
    return out


def auto_advice(X: Mat4, Z: Mat4, T_base_tcp: Sequence[Mat4], setup: str, spec: BoardSpec, K: NDArray[np.float64],
                dist: NDArray[np.float64], size: tuple[int, int], sigma_px: float, cfg: "CalibrationConfig",
                target_mm: float) -> Candidate | None:
    """The ``--auto`` pose set again, around the samples' mean pose, with a wider
    ``calibration.translation_m``: the smallest that brings the weakest direction under
    ``target_mm`` (or the widest tried), None when none helps or keeps the board in view."""
    from calibration.poses import generate_poses
    from calibration.quality import mean_pose
    from calibration.solver import opencv_inputs

    start = mean_pose(T_base_tcp, np.zeros(3))
    best: Candidate | None = None
    for t in TRANSLATIONS_M:
        if t <= cfg.translation_m + 1e-9:
            continue
        wider = cfg.model_copy(update={"translation_m": t, "auto_poses": max(15, len(T_base_tcp))})
        poses = generate_poses(start, wider)
        views = [invert(X) @ invert(g) @ Z for g in opencv_inputs(poses, setup)]
        if sum(visible(V, spec, K, dist, size) for V in views) < VISIBLE_SHARE * len(views):
            break
        after = _with(np.zeros((12, 12)), X, Z, views, spec, K, dist, sigma_px, 1)
        best = Candidate(f"capture again with --auto and calibration.translation_m {t:g} (now {cfg.translation_m:g}), "
                         f"which moves the board further along the line of sight", after.weakest_position_mm,
                         max(after.rotation_deg))
        if after.weakest_position_mm <= target_mm:
            break
    return best


def _axis_words(setup: str, Z: Mat4, axis_board: NDArray[np.float64]) -> str:
    if setup == "eye-to-hand":  # Z = T_tcp_board: name the tool axis the board axis lies along
        a = Z[:3, :3] @ axis_board
        k = int(np.argmax(np.abs(a)))
        return f"the tool's {AXES[k]} axis"
    k = int(np.argmax(np.abs(axis_board)))
    return f"the board's {AXES[k]} axis (the camera circling the board)"


def advice(u: Uncertainty, info: NDArray[np.float64], X: Mat4, Z: Mat4, views: Sequence[Mat4], setup: str,
           spec: BoardSpec, K: NDArray[np.float64], dist: NDArray[np.float64], size: tuple[int, int],
           target_mm: float) -> list[Candidate]:
    """Extra views that would shrink the weakest direction most, best first (at most 3), and the
    distance to bring the board to. ``views`` are the samples' camera-to-board poses."""
    dists = [float(np.linalg.norm(V[:3, :3] @ spec.centre_m() + V[:3, 3])) for V in views]
    mid = views[int(np.argsort(dists)[len(dists) // 2])]
    turns = [np.rad2deg(np.linalg.norm(Rotation.from_matrix(V[:3, :3] @ mid[:3, :3].T).as_rotvec())) for V in views]
    angle = np.deg2rad(float(np.max(turns)) / 2.0 + EXTRA_TURN_DEG)
    out: list[Candidate] = []
    for k in range(3):
        for sign in (1.0, -1.0):
            axis = np.eye(3)[k]
            V = _turned(mid, spec, axis, sign * angle)
            if not visible(V, spec, K, dist, size):
                continue
            after = _with(info, X, Z, [V], spec, K, dist, u.sigma_px, CANDIDATE_WEIGHT)
            what = (f"add {CANDIDATE_WEIGHT} samples with the board turned {sign * np.rad2deg(angle):+.0f} deg "
                    f"about {_axis_words(setup, Z, axis)}")
            out.append(Candidate(what, after.weakest_position_mm, max(after.rotation_deg)))
    spread_m = np.std([V[:3, :3] @ spec.centre_m() + V[:3, 3] for V in views], axis=0)
    for k in range(3):
        shift = max(EXTRA_SHIFT_M, 2.5 * float(spread_m[k]))
        for sign in (1.0, -1.0):
            V = mid.copy()
            V[k, 3] += sign * shift
            if not visible(V, spec, K, dist, size):
                continue
            after = _with(info, X, Z, [V], spec, K, dist, u.sigma_px, CANDIDATE_WEIGHT)
            where = ("towards the camera" if sign < 0 else "away from the camera") if k == 2 else \
                (("right" if sign > 0 else "left") if k == 0 else ("down" if sign > 0 else "up")) + " in the image"
            out.append(Candidate(f"add {CANDIDATE_WEIGHT} samples with the board moved {100 * shift:.0f} cm {where}",
                                 after.weakest_position_mm, max(after.rotation_deg)))
    out.sort(key=lambda c: c.weakest_position_mm)
    out = out[:2]
    here = float(np.median(dists))
    for factor in (0.85, 0.7, 0.6, 0.5, 0.4):
        moved = [_closer(V, spec, factor) for V in views]
        if not all(visible(V, spec, K, dist, size) for V in moved):
            break
        after = _with(np.zeros((12, 12)), X, Z, moved, spec, K, dist, u.sigma_px, 1)
        if after.weakest_position_mm <= target_mm or factor == 0.4:
            out.append(Candidate(f"capture the same poses with the board at {factor * here:.2f} m from the camera "
                                 f"(now {here:.2f} m)", after.weakest_position_mm, max(after.rotation_deg)))
            break
    return out
