"""Accuracy of ``calibrate-handeye solve`` on rendered datasets: ``python -m tests.calibration.accuracy_report``.

Renders 20-sample datasets of both setups (eye-to-hand: the camera squarely facing the robot, a
rotation of exactly 180 deg; eye-in-hand: a wrist camera) at several corner-noise levels and
seeds, solves each with every method through the CLI function, and prints the error of the
written transform against the truth (mean and worst over the seeds).
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
from pathlib import Path

import numpy as np

from calibration.cli import main
from calibration.result import load_result
from handover.geometry import rotation_angle
from tests.calibration.synthetic import eye_in_hand, eye_to_hand, write_dataset

NOISE = (0.0, 0.3, 0.5)


def run(seeds: int = 5, methods: tuple[str, ...] = ("tsai", "park", "horaud", "andreff", "daniilidis")) -> None:
    print(f"{'setup':<12} {'noise px':>8} {'method':<11} {'refined':>7} {'mean mm':>8} {'max mm':>8} {'mean deg':>9} {'max deg':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for setup, make in (("eye-to-hand", eye_to_hand), ("eye-in-hand", eye_in_hand)):
            for noise in NOISE:
                dirs = []
                for seed in range(seeds):
                    ds = make(20, seed=seed + 10)
                    d = write_dataset(ds, Path(tmp) / f"{setup}-{noise}-{seed}", corner_noise_px=noise,
                                      blur_sigma=0.7 if noise else 0.0, grey_noise=2.0 if noise else 0.0, seed=seed)
                    dirs.append((d, ds))
                for method in methods:
                    for refine in (True, False):
                        errs = []
                        for d, ds in dirs:
                            out = d / "out.yaml"
                            args = ["solve", str(d), "--setup", setup, "--method", method, "--out", str(out)]
                            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                                rc = main(args + ([] if refine else ["--no-refine"]))
                            if rc != 0:
                                errs.append((np.inf, np.inf))
                                continue
                            X = load_result(out).X
                            errs.append((1000 * np.linalg.norm(X[:3, 3] - ds.X[:3, 3]),
                                         np.rad2deg(rotation_angle(X[:3, :3], ds.X[:3, :3]))))
                        e = np.array(errs)
                        print(f"{setup:<12} {noise:8.1f} {method:<11} {str(refine):>7} {e[:, 0].mean():8.3f} "
                              f"{e[:, 0].max():8.3f} {e[:, 1].mean():9.4f} {e[:, 1].max():8.4f}", flush=True)


if __name__ == "__main__":
    run(int(sys.argv[1]) if len(sys.argv) > 1 else 5, tuple(sys.argv[2:]) or ("tsai", "park", "horaud", "andreff", "daniilidis"))
