"""Latency and peak memory of one StereoHO stereo reconstruction (the ``stereoho`` backend).

    python benchmarks/stereoho.py                          # CPU at a reduced grid, and CUDA when present
    python benchmarks/stereoho.py --grid 128 --patch 16    # the authors' sizes (slow on a CPU)
    python benchmarks/stereoho.py --device cuda --dtype bfloat16

A model with random weights at the requested sizes is written to a temporary checkpoint and loaded
through ``make_reconstructor`` (weights do not change the cost). The frame is a synthetic
640x480 stereo pair (``perception.stereoho.synthetic``). Prints p50 / p95 of the whole
``reconstruct`` call (crops, model, thresholding, the shared ``finish``) and of the model alone, and
peak memory (CUDA: ``max_memory_allocated``; CPU: the process's peak RSS growth). Target: <= 25 ms
per stereo pair on one modern GPU at the authors' sizes (128^3, 8^3 cells, codebook 256 x 128).
"""

from __future__ import annotations

import argparse
import logging
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.config import StereoHOConfig, StereoHOReconstructionConfig  # noqa: E402
from perception.reconstruction import make_reconstructor  # noqa: E402
from perception.stereoho.checkpoint import save_checkpoint  # noqa: E402
from perception.stereoho.model import ModelConfig, StereoHO  # noqa: E402
from perception.stereoho.synthetic import make_scene  # noqa: E402


def _percentiles(xs: list[float]) -> str:
    a = np.asarray(xs) * 1e3
    return f"p50 {np.percentile(a, 50):8.1f} ms   p95 {np.percentile(a, 95):8.1f} ms   (n={a.size})"


def bench(device: str, section: StereoHOConfig, cube_m: float, repeats: int, warmup: int) -> None:
    cfg = ModelConfig.from_section(section, cube_m)
    with tempfile.TemporaryDirectory() as tmp:
        torch.manual_seed(0)
        model = StereoHO(cfg)
        model.empty_codes.zero_()  # random weights: any code stands for empty space
        n_params = sum(p.numel() for p in model.parameters())
        path = save_checkpoint(Path(tmp) / "bench.pt", kind="model", model_config=cfg, state_dict=model.state_dict())
        del model
        rec_cfg = StereoHOReconstructionConfig(weights=str(path), device=device, cube_m=cube_m, stereoho=section,
                                               min_points=4)
        rec = make_reconstructor(rec_cfg)
    scene = make_scene(np.random.default_rng(0), views=2, width=640, height=480)
    frame, obs = scene.frame(), scene.observation()
    pred = rec.predictor
    cuda = device == "cuda"
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    full, model_only = [], []
    from perception.stereoho.inference import prepare_view

    views = [prepare_view(rec.model_cfg, im, hm, om, c, scene.T_base_wrist, pred.cells)
             for c, im, hm, om in zip(scene.calibs, scene.images, scene.hand_masks, scene.object_masks)]
    for i in range(warmup + repeats):
        sync()
        t0 = time.perf_counter()
        result = rec.reconstruct(frame, obs)
        sync()
        t1 = time.perf_counter()
        grids = pred.tsdf(views)
        sync()
        t2 = time.perf_counter()
        del grids
        if i >= warmup:
            full.append(t1 - t0)
            model_only.append(t2 - t1)
    peak = (torch.cuda.max_memory_allocated() / 2**20 if cuda
            else (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024)
    name = torch.cuda.get_device_name() if cuda else f"CPU, {torch.get_num_threads()} threads"
    print(f"== {name}: T-SDF {cfg.grid}^3, latent {cfg.latent}^3, codebook {cfg.codebook_size}x{cfg.embed_dim}, "
          f"crops {cfg.crop_px}px, ResNet-18 width {cfg.backbone_width}, query {section.query_grid}^3, "
          f"dtype {section.dtype if cuda else 'float32'}, {n_params / 1e6:.1f}M parameters")
    print(f"   reconstruct (stereo pair) {_percentiles(full)}")
    print(f"   model only                {_percentiles(model_only)}")
    print(f"   peak memory {'(CUDA allocated)' if cuda else '(RSS growth)'} {peak:.0f} MiB;"
          f" last result: {'ok' if result.ok else result.reason}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", choices=("cpu", "cuda", "all"), default="all",
                    help="all: CPU at --cpu-grid, CUDA (if present) at --grid")
    ap.add_argument("--grid", type=int, default=128)
    ap.add_argument("--patch", type=int, default=16)
    ap.add_argument("--cpu-grid", type=int, default=64, help="the reduced grid of the CPU run (patch = grid / 8)")
    ap.add_argument("--codebook", type=int, default=256)
    ap.add_argument("--embed", type=int, default=128)
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--query-grid", type=int, default=40)
    ap.add_argument("--dtype", choices=("float32", "bfloat16", "float16"), default="bfloat16")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    cube_m = 0.52

    def section(grid: int, patch: int) -> StereoHOConfig:
        return StereoHOConfig(grid=grid, patch=patch, codebook_size=args.codebook, embed_dim=args.embed,
                              crop_px=args.crop, query_grid=args.query_grid, dtype=args.dtype)

    if args.device in ("cpu", "all"):
        grid = args.grid if args.device == "cpu" else args.cpu_grid
        patch = args.patch if args.device == "cpu" else max(2, grid // 8)
        bench("cpu", section(grid, patch), cube_m, args.repeats, args.warmup)
    if args.device == "cuda" or (args.device == "all" and torch.cuda.is_available()):
        bench("cuda", section(args.grid, args.patch), cube_m, max(args.repeats, 50), max(args.warmup, 5))
    elif args.device == "all":
        print("== CUDA: not available in this torch build / machine")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
