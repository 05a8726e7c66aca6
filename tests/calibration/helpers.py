"""Small helpers of the calibration tests: run the CLI function, compare transforms."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from handover.calibrate import main
from core.geometry import rotation_angle


def solve(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(["solve", *args])
    out, err = capsys.readouterr()
    return rc, out, err


def error_mm_deg(T: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return (1000.0 * float(np.linalg.norm(T[:3, 3] - truth[:3, 3])),
            float(np.rad2deg(rotation_angle(T[:3, :3], truth[:3, :3]))))


def copy_folder(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def one_sentence(err: str) -> bool:
    """A single line, no traceback."""
    lines = [line for line in err.strip().splitlines() if line]
    return len(lines) == 1 and "Traceback" not in err
