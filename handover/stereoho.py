"""Command line of StereoHO training and evaluation (a front end: it loads the whole config, and its
``sim:cell:N`` data is rendered by the MuJoCo cell, ``sim.cell_data``).

    python -m handover.stereoho train-vqvae --part object --data sim:2000 --steps 20000 --out runs/sho
    python -m handover.stereoho train-vqvae --part hand   --data sim:2000 --steps 20000 --out runs/sho
    python -m handover.stereoho train-encoder --data sim:2000 --steps 50000 --out runs/sho [--imagenet resnet18.pth]
    python -m handover.stereoho eval --data sim:200 --out runs/sho            # reads runs/sho/stereoho.pt

Model sizes come from ``perception.reconstruction.stereoho`` (and ``cube_m``) of ``--config``
(default: the packaged default config), changed with ``--set key.path=value`` like ``handover``.
Multi-GPU: ``torchrun --nproc_per_node 4 -m handover.stereoho train-encoder ... --device cuda``.
Exit codes: 0 done, 2 bad input (config, data, checkpoint), 1 anything else.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

from core.errors import InputError, exit_code_for

logger = logging.getLogger(__name__)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m handover.stereoho", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--data", required=True, help="sim:N | sim:cell:N | obman:PATH | dexycb:PATH")
        p.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, metrics)")
        p.add_argument("--steps", type=int, default=1000, help="total optimiser steps (eval: samples, 0 = all)")
        p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
        p.add_argument("--dtype", choices=("float32", "bfloat16", "float16"), default="float32",
                       help="autocast dtype on CUDA")
        p.add_argument("--resume", action="store_true", help="continue from the run folder's train state")
        p.add_argument("--config", type=Path, default=None, help="handover config YAML (model sizes)")
        p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
        p.add_argument("--split", default="train", help="dataset split (obman: train/val/test)")
        p.add_argument("--image-size", default="320x240", help="sim: rendered image size WxH")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--cache", default="", help="obman/dexycb: folder for the voxelised ground truth; sim:cell: "
                       "folder for the rendered split (built on first use)")
        p.add_argument("--workers", type=int, default=1, help="sim:cell: processes that render a new cache")
        p.add_argument("--shapenet", default="", help="obman: ShapeNetCore.v2 folder (default ROOT/ShapeNetCore.v2)")
        p.add_argument("--mano-faces", default="", help="obman: folder with mano_faces_{right,left}.pkl (default ROOT)")
        p.add_argument("--serials", default="", help="dexycb: the cameras to use, comma-separated (default: first two)")
        p.add_argument("--frame-stride", type=int, default=10, help="dexycb: every n-th frame")
        p.add_argument("--limit", type=int, default=0, help="obman/dexycb: use the first n samples only")
        p.add_argument("-v", "--verbose", action="store_true")

    def training(p: argparse.ArgumentParser) -> None:
        p.add_argument("--batch", type=int, default=8)
        p.add_argument("--lr", type=float, default=3e-4)
        p.add_argument("--ckpt-every", type=int, default=500, help="checkpoint every K steps")
        p.add_argument("--log-every", type=int, default=10)

    p = sub.add_parser("train-vqvae", help="train one part's patch-wise VQ-VAE on T-SDFs")
    p.add_argument("--part", choices=("object", "hand"), required=True)
    p.add_argument("--restart-dead", type=int, default=0, metavar="N",
                   help="every N steps re-initialise unused codes from encoder outputs (0: never, as the paper)")
    p.add_argument("--surface-weight", type=float, default=1.0,
                   help="L1 weight of voxels inside the truncation band (1: the paper's plain L1; ~10 for small parts)")
    common(p)
    training(p)
    p = sub.add_parser("train-encoder", help="train the image-to-shape encoder against the VQ-VAEs' codes")
    common(p)
    training(p)
    p.add_argument("--vqvae-hand", type=Path, default=None, help="default: OUT/vqvae_hand.pt")
    p.add_argument("--vqvae-object", type=Path, default=None, help="default: OUT/vqvae_object.pt")
    p.add_argument("--imagenet", default="", help="torchvision-format ResNet-18 ImageNet state dict (.pth)")
    p = sub.add_parser("eval", help="Chamfer distances (cm^2), stereo and single view, hand and object")
    common(p)
    p.add_argument("--weights", default=None, help="kind-model checkpoint; default OUT/stereoho.pt")
    p.add_argument("--points", type=int, default=2048, help="points per set for the Chamfer sums")
    return ap


def _model_config(args: argparse.Namespace):
    from handover.config import load_config
    from perception.stereoho.model import ModelConfig

    from core.configbase import retype
    from perception.config import StereoHOReconstructionConfig

    cfg = load_config(args.config, args.overrides)
    # The stereoho backend's sizes, whichever backend the config runs (its shared keys, cube_m, kept).
    rec = retype(cfg.perception.reconstruction, StereoHOReconstructionConfig)
    return ModelConfig.from_section(rec.stereoho, rec.cube_m), rec.stereoho


def _image_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--image-size {text!r}: expected WxH, e.g. 320x240") from None
    if w < 32 or h < 32:
        raise InputError(f"--image-size {text!r}: at least 32x32")
    return w, h


def _dataset_kwargs(args: argparse.Namespace) -> dict:
    kind = args.data.partition(":")[0]
    if args.data.startswith("sim:cell:"):
        return {"cache_dir": args.cache or None, "workers": max(1, args.workers)}
    kw: dict = {"cache_dir": args.cache or None, "limit": args.limit}
    if kind == "obman":
        kw.update(shapenet_root=args.shapenet or None, mano_faces=args.mano_faces or None)
    elif kind == "dexycb":
        kw.update(serials=tuple(s for s in args.serials.split(",") if s), frame_stride=args.frame_stride)
    else:
        return {}
    return kw


def _parse_spec(spec: str, cfg: Any, **kwargs: Any) -> Any:
    """The dataset a SPEC names: the MuJoCo cell's (``sim:cell:N``, ``sim.cell_data``) or perception's."""
    if spec.startswith("sim:cell:"):
        from sim.cell_data import parse_cell_spec

        kwargs.pop("image_size", None)  # the cell renders at its cameras' size
        return parse_cell_spec(spec, cfg, **kwargs)
    from perception.stereoho.data import parse_spec

    return parse_spec(spec, cfg, **kwargs)


def run(args: argparse.Namespace) -> int:
    from perception.stereoho.train import TrainOptions, evaluate, train_encoder, train_vqvae

    if args.steps < 0:
        raise InputError(f"--steps {args.steps}: must be >= 0")
    mcfg, section = _model_config(args)
    size = _image_size(args.image_size)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.command == "eval":
        weights = args.weights or str(args.out / "stereoho.pt")
        data = _parse_spec(args.data, mcfg, split=args.split if args.split != "train" else "test", image_size=size,
                          **_dataset_kwargs(args))
        summary = evaluate(data, weights, out=args.out, device=args.device, dtype=args.dtype,
                           query_grid=section.query_grid, surface_m=section.surface_m, points=args.points,
                           limit=args.steps, seed=args.seed)
        for k in sorted(summary):
            if k.endswith("cm2") and k.startswith(("stereo", "single", "autoencoder")):
                logger.info("%-32s %10.4f", k, summary[k])
        sys.stdout.write(json.dumps(summary, sort_keys=True) + "\n")
        return 0
    opt = TrainOptions(out=args.out, steps=args.steps, batch=args.batch, lr=args.lr, device=args.device,
                       dtype=args.dtype, resume=args.resume, ckpt_every=max(1, args.ckpt_every),
                       log_every=max(1, args.log_every), seed=args.seed,
                       restart_dead=max(0, getattr(args, "restart_dead", 0)),
                       surface_weight=float(getattr(args, "surface_weight", 1.0)))
    if args.command == "train-vqvae":
        data = _parse_spec(args.data, mcfg, with_views=False, split=args.split, image_size=size, **_dataset_kwargs(args))
        last = train_vqvae(args.part, data, mcfg, opt)
    else:
        data = _parse_spec(args.data, mcfg, split=args.split, image_size=size, **_dataset_kwargs(args))
        paths = {"hand": args.vqvae_hand or args.out / "vqvae_hand.pt",
                 "object": args.vqvae_object or args.out / "vqvae_object.pt"}
        last = train_encoder(data, mcfg, opt, vqvae_paths=paths, imagenet=args.imagenet)
    if int(os.environ.get("RANK", "0")) == 0:  # under torchrun, one summary line
        sys.stdout.write(json.dumps({"command": args.command, "steps": args.steps, **last}, sort_keys=True) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return run(args)
    except Exception as exc:  # noqa: BLE001 - expected failures get one line and their exit code
        code = exit_code_for(exc)
        if code is None:
            raise
        logger.error("%s", exc)
        return int(code)


if __name__ == "__main__":  # guarded: the sim:cell cache's spawned workers import this module again
    raise SystemExit(main())
