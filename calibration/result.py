"""The calibration file ``solve`` writes and ``check``/``crosscheck`` (and the system config) read.

Keys: ``setup, method, camera, T_base_cam`` (eye-to-hand) or ``T_tcp_cam`` (eye-in-hand),
``T_tcp_board`` or ``T_base_board``, ``residuals: {position_mm, rotation_deg, reprojection_px:
{mean, max}}, samples_used, samples_rejected, created`` and the intrinsics ``K, dist, width,
height`` the solve used, ``held_out: {folds, failed_folds, closed_form_px, refined_px, written}`` (the k-fold
corner error of images left out of the solve, for the closed form and the refined answer, and
which was written), ``uncertainty: {frame, sigma_px, position_mm: [x, y, z], rotation_deg: [x, y, z],
weakest_position_mm, weakest_direction}`` (one standard deviation along the camera axes) (the RealSense factory values), so an eye-to-hand file is also a camera
calibration file for ``cameras.views[].calibration`` (``load_calibration`` reads K, dist, width,
height and T_base_cam and ignores the rest).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from calibration.dataset import Intrinsics, intrinsics_from_dict
from calibration.pipeline import Solution
from calibration.solver import Setup
from core.errors import InputError
from core.types import Mat4

KEYS: dict[str, tuple[str, str]] = {"eye-to-hand": ("T_base_cam", "T_tcp_board"), "eye-in-hand": ("T_tcp_cam", "T_base_board")}


@dataclass(frozen=True)
class CalibrationResult:
    setup: Setup
    method: str
    camera: str
    X: Mat4
    Z: Mat4
    intrinsics: Intrinsics
    path: Path | None = None


def _mat(T: Mat4) -> list[list[float]]:
    return [[float(f"{v:.9g}") for v in row] for row in np.asarray(T)]


def result_dict(sol: Solution, intr: Intrinsics, camera: str, samples_dir: str) -> dict[str, Any]:
    x_key, z_key = KEYS[sol.setup]
    return {
        "setup": sol.setup,
        "method": sol.method,
        "camera": camera,
        x_key: _mat(sol.X),
        z_key: _mat(sol.quality.Z),
        "K": intr.K.tolist(),
        "dist": intr.dist.tolist(),
        "width": intr.width,
        "height": intr.height,
        "refined": sol.refined,
        "residuals": sol.quality.to_dict(),
        **({"held_out": {**sol.held_out.to_dict(), "written": "refined" if sol.refined else "closed_form"}}
           if sol.held_out else {}),
        **({"uncertainty": sol.uncertainty.to_dict()} if sol.uncertainty else {}),
        "samples_used": [int(s) for s in sol.used],
        "samples_rejected": [{"sample": int(s), "why": w} for s, w in sol.rejected],
        "warnings": list(sol.warnings),
        **({"linear_residuals": sol.linear_quality.to_dict()} if sol.refined and sol.linear_quality else {}),
        **({"refined_residuals": sol.refined_quality.to_dict()}
           if sol.refinement_run and not sol.refined and sol.refined_quality else {}),
        "samples_dir": samples_dir,
        "created": dt.datetime.now(dt.timezone.utc).replace(microsecond=0).isoformat(),
    }


def save_result(path: str | Path, data: dict[str, Any]) -> None:
    """Write the YAML. Raises ``InputError`` when the file cannot be written."""
    p = Path(path)
    try:
        if p.parent and not p.parent.exists():
            p.parent.mkdir(parents=True)
        p.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120), encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write {p} ({exc.strerror})") from None


def _rigid(data: dict[str, Any], key: str, origin: str) -> Mat4:
    try:
        T = np.asarray(data[key], dtype=np.float64)
    except KeyError:
        raise InputError(f"{origin} has no {key}") from None
    except (TypeError, ValueError):
        raise InputError(f"{origin}: {key} is not numeric") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4):
        raise InputError(f"{origin}: {key} must be a 4x4 rigid transform")
    return T


def load_result(path: str | Path) -> CalibrationResult:
    """Read a calibration written by ``solve``. Raises ``InputError`` naming the file and the bad key."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"calibration file {p} does not exist")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"calibration file {p} cannot be read as YAML ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise InputError(f"calibration file {p} must be a mapping")
    setup = data.get("setup")
    if setup not in KEYS:
        raise InputError(f"{p}: setup must be eye-to-hand or eye-in-hand, got {setup!r}")
    x_key, z_key = KEYS[setup]
    return CalibrationResult(setup, str(data.get("method", "")), str(data.get("camera", "")),
                             _rigid(data, x_key, str(p)), _rigid(data, z_key, str(p)),
                             intrinsics_from_dict(data, str(p)), p)
