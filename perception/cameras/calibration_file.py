"""Camera calibration files: YAML with K (3x3), dist (5 or more), width, height, T_base_cam (4x4)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from core.errors import InputError
from core.types import CameraCalibration


def calibration_from_mapping(data: Mapping[str, Any], name: str, where: str) -> CameraCalibration:
    """A ``CameraCalibration`` from a mapping with K, dist, width, height and T_base_cam.

    ``where`` prefixes every error (the file, and the camera). Raises ``InputError`` naming the bad
    entry: a missing key, a wrong shape, fewer than 5 distortion coefficients, NaN, a non-rotation.
    """
    shapes = {"K": (3, 3), "T_base_cam": (4, 4)}
    arrays: dict[str, np.ndarray] = {}
    for key in ("K", "dist", "T_base_cam"):
        if key not in data:
            raise InputError(f"{where}: camera {name} has no calibration {key}")
        try:
            arr = np.asarray(data[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where}: camera {name}: {key} is not numeric") from None
        want = shapes.get(key)
        if want is not None and arr.shape != want:
            raise InputError(f"{where}: camera {name}: {key} must be {want[0]}x{want[1]}, got shape {arr.shape}")
        if key == "dist" and (arr.ndim != 1 or arr.size < 5):
            raise InputError(f"{where}: camera {name}: dist needs 5 or more coefficients, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{where}: camera {name}: {key} contains NaN or infinity")
        arrays[key] = arr
    R = arrays["T_base_cam"][:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise InputError(f"{where}: camera {name}: T_base_cam's rotation is not a rotation")
    try:
        width, height = int(data["width"]), int(data["height"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: camera {name}: width and height must be integers") from None
    if width <= 0 or height <= 0:
        raise InputError(f"{where}: camera {name}: width and height must be positive")
    return CameraCalibration(name=name, K=arrays["K"], dist=arrays["dist"], width=width, height=height,
                             T_base_cam=arrays["T_base_cam"])


def load_calibration(path: str | Path, name: str) -> CameraCalibration:
    """Read one camera's calibration file. Raises ``InputError`` naming the file and the bad entry."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"camera {name}: calibration file {p} does not exist (run calibrate-handeye, "
                         f"or fix cameras.views[].calibration)")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"camera {name}: calibration file {p} cannot be read ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise InputError(f"camera {name}: calibration file {p} must be a mapping")
    return calibration_from_mapping(data, name, str(p))


def save_calibration(path: str | Path, calib: CameraCalibration) -> None:
    data = {"K": calib.K.tolist(), "dist": np.asarray(calib.dist).tolist(), "width": calib.width,
            "height": calib.height, "T_base_cam": calib.T_base_cam.tolist()}
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
