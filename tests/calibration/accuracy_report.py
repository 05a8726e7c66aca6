"""Accuracy of ``calibrate-handeye solve`` on rendered datasets: ``python -m tests.calibration.accuracy_report``.

Renders 20-sample datasets of three layouts, ``--seeds`` of each (default 5) at each corner-noise
level (default 0.3 px, with 0.7 px blur and 2 grey levels of noise):

- ``e2h-facing``: a tripod camera squarely facing the robot at 0.6 m (a rotation of exactly 180 deg);
- ``e2h-side``: issue 17's side camera, 1280 x 720, f = 910 px, 1.2 m from a 6 x 8 board of 30 mm
  squares 5 cm in front of the flange, looking across the workspace (137 deg), the ``--auto`` poses;
- ``e2h-side-0.15``: the same with ``calibration.translation_m`` 0.15 (what solve's warning advises there);
- ``eye-in-hand``: a wrist camera 0.4-0.5 m above the board on the table.

Each is solved by every method asked for through the CLI function, with the refinement (the
written result: refined or, when that predicts left-out images worse, the closed form) and with
``--no-refine``, and the error of the written transform against the truth is printed (mean and
worst over the seeds), with how often the refinement was kept, the mean held-out corner error, the
stated one-sd position uncertainty (the largest camera axis) and the worst ratio of the position
error to the stated 3-D sd (about 1 to 2.5 when the stated uncertainty is honest).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import yaml

from handover.calibrate import main
from calibration.result import load_result
from core.geometry import rotation_angle
from tests.calibration.synthetic import Dataset, eye_in_hand, eye_to_hand, eye_to_hand_side, write_dataset

LAYOUTS: dict[str, tuple[str, Callable[..., Dataset]]] = {
    "e2h-facing": ("eye-to-hand", eye_to_hand),
    "e2h-side": ("eye-to-hand", eye_to_hand_side),
    "e2h-side-0.15": ("eye-to-hand", partial(eye_to_hand_side, translation_m=0.15)),
    "eye-in-hand": ("eye-in-hand", eye_in_hand),
}
METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")


def _solve(d: Path, ds: Dataset, setup: str, method: str, refine: bool) -> tuple[float, float, dict] | None:
    out = d / f"out-{method}-{refine}.yaml"
    args = ["solve", str(d), "--setup", setup, "--method", method, "--out", str(out)]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main(args + ([] if refine else ["--no-refine"]))
    if rc != 0:
        return None
    X = load_result(out).X
    data = yaml.safe_load(out.read_text(encoding="utf-8"))
    return (1000 * float(np.linalg.norm(X[:3, 3] - ds.X[:3, 3])), float(np.rad2deg(rotation_angle(X[:3, :3], ds.X[:3, :3]))),
            data)


def run(seeds: int, methods: tuple[str, ...], noise_levels: tuple[float, ...], layouts: tuple[str, ...],
        refine_modes: tuple[bool, ...] = (True, False)) -> None:
    print(f"{'layout':<12} {'noise px':>8} {'method':<11} {'refine':>6} {'kept':>5} {'mean mm':>8} {'max mm':>8} "
          f"{'mean deg':>9} {'max deg':>8} {'held-out px':>11} {'sd mm':>6} {'err/sd max':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in layouts:
            setup, make = LAYOUTS[name]
            for noise in noise_levels:
                dirs = []
                for seed in range(seeds):
                    ds = make(20, seed=seed + 10)
                    d = write_dataset(ds, Path(tmp) / f"{name}-{noise}-{seed}", corner_noise_px=noise,
                                      blur_sigma=0.7 if noise else 0.0, grey_noise=2.0 if noise else 0.0, seed=seed)
                    dirs.append((d, ds))
                for method in methods:
                    for refine in refine_modes:
                        rows = [_solve(d, ds, setup, method, refine) for d, ds in dirs]
                        ok = [r for r in rows if r is not None]
                        e = np.array([(r[0], r[1]) for r in ok] + [(np.inf, np.inf)] * (len(rows) - len(ok)))
                        kept = sum(bool(r[2].get("refined")) for r in ok)
                        held = [r[2]["held_out"]["refined_px" if r[2].get("refined") else "closed_form_px"] for r in ok]
                        sd = [max(r[2]["uncertainty"]["position_mm"]) for r in ok]
                        ratio = [r[0] / float(np.linalg.norm(r[2]["uncertainty"]["position_mm"])) for r in ok]
                        print(f"{name:<12} {noise:8.1f} {method:<11} {str(refine):>6} {kept:>2}/{len(rows):<2} "
                              f"{e[:, 0].mean():8.3f} {e[:, 0].max():8.3f} {e[:, 1].mean():9.4f} {e[:, 1].max():8.4f} "
                              f"{np.mean(held):11.3f} {np.mean(sd):6.2f} {max(ratio):10.2f}", flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", nargs="?", type=int, default=5, help="data sets per layout and noise level")
    parser.add_argument("methods", nargs="*", default=list(METHODS))
    parser.add_argument("--noise", default="0.3", help="corner noise levels (px), comma separated")
    parser.add_argument("--layouts", default=",".join(LAYOUTS), help=f"comma separated, of {', '.join(LAYOUTS)}")
    parser.add_argument("--refined-only", action="store_true", help="skip the --no-refine solves")
    a = parser.parse_args()
    run(a.seeds, tuple(a.methods), tuple(float(v) for v in a.noise.split(",")), tuple(a.layouts.split(",")),
        (True,) if a.refined_only else (True, False))
