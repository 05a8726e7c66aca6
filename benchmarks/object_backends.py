"""Latency of the object backends with weights, on one 1280x720 view, printed as p50 / p95 in ms.

    python benchmarks/object_backends.py [--backends doh100,fastsam] [--repeats 5] [--threads 2]
                                         [--proposals 300] [--fastsam-scale s] [--device cpu]

The networks are the real architectures with random weights (the 100DOH ResNet-101 in the released
checkpoint's layout; FastSAM-s/x as YOLOv8-seg built by ultralytics), saved and loaded through the
backends' loaders: the time of a forward pass does not depend on the weights' values. doh100 is the
detector alone (``Doh100Detector.detect``); fastsam is ``FastSAMObjects.segment`` (prompt and mask).
Not a timed test: the figures depend on the machine. Exit codes: 0 done, 2 a backend's package is
missing or bad arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
# Run as a script from anywhere: the project (and the synthetic scenes in tests/) first, before this
# folder, whose control.py would otherwise shadow the control package.
sys.path[:] = [str(_ROOT)] + [p for p in sys.path if p not in (str(_ROOT), str(Path(__file__).resolve().parent))]

import numpy as np  # noqa: E402

from core.errors import InputError  # noqa: E402
from perception.config import Doh100ObjectConfig, FastSAMObjectConfig, HandConfig  # noqa: E402


def _frame() -> tuple[np.ndarray, object, np.ndarray]:
    from perception.hands.base import HandDetection, box_from_landmarks
    from perception.hands.mask import hand_silhouette
    from benchmarks.synthetic_hand import scene

    img, lm = scene(1280, 720, palm_px=45, wrist=(640.0, 520.0))
    hand = HandDetection(lm, None, "right", 0.9, box_from_landmarks(lm, 1280, 720))
    return img, hand, hand_silhouette(lm, 1280, 720, HandConfig())


def bench_doh100(tmp: Path, args: argparse.Namespace) -> list[float]:
    from perception.objects.doh100 import Doh100Detector, require_torchvision
    from benchmarks.random_weights import authors_state_dict, save_checkpoint, save_random_model

    require_torchvision()
    path = tmp / "faster_rcnn_1_8_132028.pth"
    save_checkpoint(path, authors_state_dict())
    det = Doh100Detector(Doh100ObjectConfig(weights=str(path), device=args.device,
                                      doh100_proposals=args.proposals))
    img, _, _ = _frame()
    det.detect(img)  # warm-up: kernels and allocations
    out = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        det.detect(img)
        out.append(time.perf_counter() - t0)
    return out


def bench_fastsam(tmp: Path, args: argparse.Namespace) -> list[float]:
    from perception.objects.fastsam import FastSAMObjects, require_ultralytics

    os.environ.setdefault("YOLO_CONFIG_DIR", str(tmp / "ultralytics"))
    ultralytics = require_ultralytics()
    path = tmp / f"FastSAM-{args.fastsam_scale}.pt"
    save_random_model(ultralytics, path, scale=args.fastsam_scale)
    seg = FastSAMObjects(FastSAMObjectConfig(weights=str(path), device=args.device))
    img, hand, hand_mask = _frame()
    seg.segment(img, hand, hand_mask)
    out = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        seg.segment(img, hand, hand_mask)
        out.append(time.perf_counter() - t0)
    return out


BENCHES = {"doh100": bench_doh100, "fastsam": bench_fastsam}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backends", default="doh100,fastsam")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--proposals", type=int, default=300, help="doh100 RPN proposals (the reference: 300)")
    p.add_argument("--fastsam-scale", default="s", choices=["n", "s", "m", "l", "x"], help="s: FastSAM-s, x: FastSAM-x")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    args = p.parse_args(argv)
    names = [n for n in args.backends.split(",") if n]
    unknown = [n for n in names if n not in BENCHES]
    if unknown or args.repeats < 1:
        print(f"--backends: unknown {unknown} (known: {', '.join(BENCHES)}); --repeats >= 1", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, device {args.device}, 1280x720 RGB")
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            try:
                s = np.asarray(BENCHES[name](Path(d), args)) * 1000
            except InputError as exc:
                print(f"{name}: {exc}", file=sys.stderr)
                return 2
            extra = f", {args.proposals} proposals" if name == "doh100" else f", FastSAM-{args.fastsam_scale}"
            print(f"{name:8s} p50 {np.percentile(s, 50):8.1f} ms  p95 {np.percentile(s, 95):8.1f} ms"
                  f"  ({args.repeats} runs{extra})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
