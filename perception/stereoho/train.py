"""Training (VQ-VAE per part, then the image-to-shape encoder) and evaluation.

Single process (CPU or one GPU) or multi-GPU with ``torchrun --nproc_per_node N -m handover.stereoho
...`` (DistributedDataParallel; NCCL on CUDA, gloo on CPU). Every rank draws its own batches from a
generator seeded by (seed, rank, step), so a resumed run sees the batches it would have seen.
Rank 0 writes the checkpoints and the metrics (JSON lines) and logs progress.

Files in ``--out``:
    vqvae_<part>.pt           kind vqvae: that part's VQ-VAE and its empty-space code
    stereoho.pt               kind model: the full model (what perception.reconstruction.weights names)
    train_vqvae_<part>.pt, train_encoder.pt   kind train: resumable state (model, optimiser, step)
    metrics_<run>.jsonl       one line per logged step
    eval.json, eval_samples.jsonl              eval's summary and per-sample figures
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from core.errors import InputError
from perception.stereoho.checkpoint import CheckpointError, config_mismatch, load_state, read_checkpoint, save_checkpoint
from perception.stereoho.data import SampleDataset, collate
from perception.stereoho.inference import Predictor, autocast_context, load_model
from perception.stereoho.metrics import chamfer_cm2, resample
from perception.stereoho.model import PARTS, ModelConfig, StereoHO
from perception.stereoho.resnet import load_imagenet_weights
from perception.stereoho.vqvae import PatchVQVAE

logger = logging.getLogger(__name__)

EMPTY_WEIGHT = 0.25  # the paper's w_c for the empty-space code
OTHER_WEIGHT = 0.75  # ... and for every other code


@dataclass(frozen=True)
class TrainOptions:
    out: Path
    steps: int
    batch: int = 4
    lr: float = 3e-4
    device: str = "cpu"
    dtype: str = "float32"
    resume: bool = False
    ckpt_every: int = 500
    log_every: int = 10
    seed: int = 0
    grad_clip: float = 1.0
    surface_weight: float = 1.0  # VQ-VAE: L1 weight of the voxels inside the truncation band (1: the paper)
    restart_dead: int = 0  # VQ-VAE: every n steps, restart the codes unused in those steps (0: never, the paper)


# -- distributed -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Dist:
    rank: int
    world: int
    device: torch.device

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str) -> Dist:
    """Join the torchrun process group when launched by torchrun (WORLD_SIZE set), else one process."""
    if device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: this torch build sees no CUDA device")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 or "TORCHELASTIC_RUN_ID" in os.environ:
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device == "cuda" else "gloo")
        rank, world = dist.get_rank(), dist.get_world_size()
        if device == "cuda":
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            return Dist(rank, world, torch.device("cuda", local))
        return Dist(rank, world, torch.device("cpu"))
    return Dist(0, 1, torch.device(device))


def _wrap(module: nn.Module, d: Dist) -> nn.Module:
    if d.world == 1:
        return module
    from torch.nn.parallel import DistributedDataParallel as DDP

    return DDP(module, device_ids=[d.device.index] if d.device.type == "cuda" else None)


def _barrier(d: Dist) -> None:
    if d.world > 1:
        dist.barrier()


def _mean_across(value: float, d: Dist) -> float:
    if d.world == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=d.device)
    dist.all_reduce(t)
    return float(t.item()) / d.world


# -- progress and metrics ----------------------------------------------------------------------------

class Progress:
    """A progress line every ``every`` steps: step/total, rate, ETA and the latest metrics (rank 0)."""

    def __init__(self, name: str, start: int, total: int, every: int, enabled: bool) -> None:
        self.name, self.start, self.total, self.every, self.enabled = name, start, total, max(1, every), enabled
        self.t0 = time.monotonic()

    def update(self, step: int, metrics: dict[str, float]) -> None:
        if not self.enabled or (step % self.every and step != self.total):
            return
        done = step - self.start
        elapsed = time.monotonic() - self.t0
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else float("inf")
        width = 20
        filled = int(width * step / max(1, self.total))
        bar = "#" * filled + "." * (width - filled)
        figures = " ".join(f"{k}={v:.4g}" for k, v in metrics.items())
        logger.info("%s [%s] %d/%d %.2f it/s eta %.0fs %s", self.name, bar, step, self.total, rate, eta, figures)


class MetricsLog:
    """Appends one JSON object per line (rank 0 only)."""

    def __init__(self, path: Path, enabled: bool) -> None:
        self.path, self.enabled = path, enabled

    def write(self, row: dict[str, Any]) -> None:
        if self.enabled:
            with self.path.open("a", encoding="utf-8") as f:
                f.write(json.dumps(row, sort_keys=True) + "\n")


def _batch_indices(n: int, batch: int, seed: int, d: Dist, step: int) -> list[int]:
    rng = np.random.default_rng([seed, d.rank, step])
    return [int(i) for i in rng.integers(0, n, size=batch)]


MAX_SKIPS = 100  # bad samples (e.g. a DexYCB frame without a hand) skipped in a row before giving up


def _fetch(data: SampleDataset, indices: list[int], seed: int, step: int) -> list[dict[str, Any]]:
    """The samples at ``indices``; an unusable one (InputError) is replaced by another, with a warning."""
    out = []
    rng = np.random.default_rng([seed, step, 7])
    for i in indices:
        for _ in range(MAX_SKIPS):
            try:
                out.append(data[i])
                break
            except InputError as exc:
                logger.warning("skipping sample %d: %s", i, exc)
                i = int(rng.integers(0, len(data)))
        else:
            raise InputError(f"{MAX_SKIPS} unusable samples in a row; is the dataset broken?")
    return out


def _grad_scaler(d: Dist, dtype: str) -> torch.amp.GradScaler:
    """Loss scaling for fp16 autocast on CUDA (a pass-through otherwise; bf16 needs none)."""
    return torch.amp.GradScaler("cuda", enabled=d.device.type == "cuda" and dtype == "float16")


def _optimise(loss: torch.Tensor, optim: torch.optim.Optimizer, params, scaler: torch.amp.GradScaler, clip: float) -> None:
    optim.zero_grad(set_to_none=True)
    scaler.scale(loss).backward()
    if clip > 0:
        scaler.unscale_(optim)
        nn.utils.clip_grad_norm_(params, clip)
    scaler.step(optim)
    scaler.update()


def _rng_state() -> dict[str, Any]:
    return {"torch": torch.get_rng_state()}


def _load_train_state(path: Path, cfg: ModelConfig, run: str) -> dict[str, Any]:
    ckpt = read_checkpoint(path, kind="train", key="--resume")
    if ckpt.get("run") != run:
        raise CheckpointError(f"--resume: {path} holds the state of {ckpt.get('run')!r}, not {run!r}")
    diff = config_mismatch(cfg, ckpt["model_config"])
    if diff:
        raise CheckpointError(f"--resume: {path} was trained with another model config ({'; '.join(diff)})")
    return ckpt


# -- VQ-VAE -----------------------------------------------------------------------------------------

def normalised_tsdf(tsdf_m: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """(B, G, G, G) metres -> (B, 1, G, G, G) in [-1, 1]."""
    return (tsdf_m / cfg.truncation_m).clamp(-1.0, 1.0)[:, None]


def train_vqvae(part: str, data: SampleDataset, cfg: ModelConfig, opt: TrainOptions) -> dict[str, float]:
    """Train one part's VQ-VAE for ``opt.steps`` steps in total; returns the last logged metrics."""
    if part not in PARTS:
        raise InputError(f"--part {part!r}: expected one of {', '.join(PARTS)}")
    d = setup_distributed(opt.device)
    torch.manual_seed(opt.seed)
    model = PatchVQVAE(cfg.vqvae_spec).to(d.device)
    optim = torch.optim.Adam(model.parameters(), lr=opt.lr)
    run = f"vqvae_{part}"
    state_path = opt.out / f"train_{run}.pt"
    start = 0
    if opt.resume:
        ckpt = _load_train_state(state_path, cfg, run)
        load_state(model, ckpt["state_dict"], what="VQ-VAE", path=str(state_path))
        optim.load_state_dict(ckpt["optimizer"])
        start = int(ckpt["step"])
        logger.info("resumed %s at step %d", run, start)
    net = _wrap(model, d)
    log = MetricsLog(opt.out / f"metrics_{run}.jsonl", d.main)
    progress = Progress(run, start, opt.steps, opt.log_every, d.main)
    key = f"tsdf_{part}"
    last: dict[str, float] = {}
    used = torch.zeros(cfg.codebook_size, dtype=torch.bool, device=d.device)
    scaler = _grad_scaler(d, opt.dtype)
    model.train()

    def save(step: int) -> None:
        if not d.main:
            return
        model.eval()
        empty = model.empty_code()
        model.train()
        save_checkpoint(state_path, kind="train", model_config=cfg, state_dict=model.state_dict(), run=run, step=step,
                        optimizer=optim.state_dict(), rng=_rng_state())
        save_checkpoint(opt.out / f"vqvae_{part}.pt", kind="vqvae", model_config=cfg, state_dict=model.state_dict(),
                        part=part, empty_code=empty, meta={"step": step, "run": run})

    for step in range(start + 1, opt.steps + 1):
        batch = collate(_fetch(data, _batch_indices(len(data), opt.batch, opt.seed, d, step), opt.seed, step), [key])
        x = normalised_tsdf(batch[key].to(d.device), cfg)
        with autocast_context(d.device, opt.dtype):
            out = net(x, opt.surface_weight)
        _optimise(out["loss"], optim, model.parameters(), scaler, opt.grad_clip)
        used[out["indices"].flatten()] = True
        restarted = 0
        if opt.restart_dead and step % opt.restart_dead == 0:
            if d.world > 1:  # every rank must agree on the codebook: union of the used codes, rank 0's samples
                u = used.to(torch.int32)
                dist.all_reduce(u)
                used = u > 0
            restarted = model.quantizer.restart_dead(used, out["z_e"])
            if d.world > 1:
                dist.broadcast(model.quantizer.embedding.weight.data, 0)
            used.zero_()
        if step % opt.log_every == 0 or step == opt.steps:
            last = {k: _mean_across(float(out[k].detach()), d) for k in ("loss", "l1", "codebook", "commit")}
            last["l1_m"] = last["l1"] * cfg.truncation_m
            last["codes_used"] = int(torch.unique(out["indices"]).numel())
            if opt.restart_dead:
                last["restarted"] = restarted
            log.write({"step": step, **last})
            progress.update(step, last)
        if step % opt.ckpt_every == 0:
            save(step)
    if opt.steps > start or not (opt.out / f"vqvae_{part}.pt").is_file():
        save(max(start, opt.steps))
    _barrier(d)
    return last


# -- image-to-shape encoder ------------------------------------------------------------------------

def code_weights(num_codes: int, empty_code: int, device: torch.device) -> torch.Tensor:
    """w_c: 0.25 for the empty-space code, 0.75 for the others (the paper's parameter settings)."""
    w = torch.full((num_codes,), OTHER_WEIGHT, device=device)
    if empty_code >= 0:
        w[empty_code] = EMPTY_WEIGHT
    return w


def weighted_ce(logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Mean over cells of -w_gt log p(gt): logits (N, C, ...), target (N, ...) (one-hot p_gt)."""
    logp = F.log_softmax(logits.float(), dim=1)
    nll = -logp.gather(1, target[:, None]).squeeze(1)
    return (weights[target] * nll).mean()


def load_vqvae_into(model: StereoHO, part: str, path: Path) -> int:
    """Copy a ``kind: vqvae`` checkpoint into ``model.vqvae[part]``; returns its empty-space code."""
    ckpt = read_checkpoint(path, kind="vqvae", key=f"--vqvae-{part}")
    if ckpt.get("part") != part:
        raise CheckpointError(f"--vqvae-{part}: {path} is the VQ-VAE of {ckpt.get('part')!r}, not {part!r}")
    found: ModelConfig = ckpt["model_config"]
    diff = [x for x in config_mismatch(model.cfg, found) if x.split(":")[0] in
            ("grid", "patch", "truncation_m", "codebook_size", "embed_dim", "vqvae_channels", "cube_m", "vq_beta")]
    if diff:
        raise CheckpointError(f"--vqvae-{part}: {path} does not fit the configured model ({'; '.join(diff)})")
    load_state(model.vqvae[part], ckpt["state_dict"], what=f"{part} VQ-VAE", path=str(path))
    return int(ckpt.get("empty_code", -1))


def train_encoder(data: SampleDataset, cfg: ModelConfig, opt: TrainOptions, *, vqvae_paths: dict[str, Path],
                  imagenet: str = "") -> dict[str, float]:
    """Train the image-to-shape encoder (all layers) against the frozen VQ-VAEs' codes."""
    d = setup_distributed(opt.device)
    torch.manual_seed(opt.seed)
    model = StereoHO(cfg)
    run = "encoder"
    state_path = opt.out / "train_encoder.pt"
    start = 0
    optim_state = None
    if opt.resume:
        ckpt = _load_train_state(state_path, cfg, run)
        load_state(model, ckpt["state_dict"], what="StereoHO", path=str(state_path))
        optim_state = ckpt["optimizer"]
        start = int(ckpt["step"])
        logger.info("resumed %s at step %d", run, start)
    else:
        empties = [load_vqvae_into(model, p, vqvae_paths[p]) for p in PARTS]
        model.empty_codes.copy_(torch.tensor(empties))
        if imagenet:
            try:
                report = load_imagenet_weights(model.encoder.backbone, imagenet)
            except (FileNotFoundError, ValueError) as exc:
                raise InputError(f"--imagenet: {exc}") from None
            logger.info("ImageNet: %d tensors loaded, %d dropped", len(report["loaded"]), len(report["dropped"]))
    model.to(d.device)
    for p in model.vqvae.parameters():
        p.requires_grad_(False)
    model.vqvae.eval()
    optim = torch.optim.Adam(model.encoder.parameters(), lr=opt.lr)
    if optim_state is not None:
        optim.load_state_dict(optim_state)
    encoder = _wrap(model.encoder, d)
    weights = {p: code_weights(cfg.codebook_size, int(model.empty_codes[i]), d.device) for i, p in enumerate(PARTS)}
    log = MetricsLog(opt.out / f"metrics_{run}.jsonl", d.main)
    progress = Progress(run, start, opt.steps, opt.log_every, d.main)
    keys = ["crops", "uv", "geom", "tsdf_hand", "tsdf_object"]
    last: dict[str, float] = {}
    scaler = _grad_scaler(d, opt.dtype)

    def save(step: int) -> None:
        if d.main:
            save_checkpoint(state_path, kind="train", model_config=cfg, state_dict=model.state_dict(), run=run,
                            step=step, optimizer=optim.state_dict(), rng=_rng_state())
            save_checkpoint(opt.out / "stereoho.pt", kind="model", model_config=cfg, state_dict=model.state_dict(),
                            meta={"step": step, "run": run})

    model.encoder.train()
    for step in range(start + 1, opt.steps + 1):
        b = collate(_fetch(data, _batch_indices(len(data), opt.batch, opt.seed, d, step), opt.seed, step), keys)
        b = {k: v.to(d.device) for k, v in b.items()}
        B, V = b["crops"].shape[:2]
        with torch.no_grad():
            targets = {p: model.vqvae[p].code_indices(normalised_tsdf(b[f"tsdf_{p}"], cfg)) for p in PARTS}
        with autocast_context(d.device, opt.dtype):
            logits = encoder(b["crops"].flatten(0, 1), b["uv"].flatten(0, 1), b["geom"].flatten(0, 1))
        losses = {}
        accs = {}
        for i, p in enumerate(PARTS):
            tgt = targets[p].repeat_interleave(V, dim=0)  # every view predicts the sample's codes
            losses[p] = weighted_ce(logits[p], tgt, weights[p])
            with torch.no_grad():
                pred = logits[p].argmax(1)
                occupied = tgt != int(model.empty_codes[i])
                accs[p] = float((pred == tgt).float().mean())
                accs[f"{p}_occ"] = float((pred[occupied] == tgt[occupied]).float().mean()) if occupied.any() else float("nan")
        loss = sum(losses.values())
        _optimise(loss, optim, model.encoder.parameters(), scaler, opt.grad_clip)
        if step % opt.log_every == 0 or step == opt.steps:
            last = {"loss": _mean_across(float(loss.detach()), d)}
            last.update({f"ce_{p}": _mean_across(float(v.detach()), d) for p, v in losses.items()})
            last.update({f"acc_{k}": _mean_across(v, d) for k, v in accs.items()})
            log.write({"step": step, **last})
            progress.update(step, last)
        if step % opt.ckpt_every == 0:
            save(step)
    if opt.steps > start or not (opt.out / "stereoho.pt").is_file():
        save(max(start, opt.steps))
    _barrier(d)
    return last


# -- evaluation ---------------------------------------------------------------------------------------

def evaluate(data: SampleDataset, weights: str, *, out: Path, device: str = "cpu", dtype: str = "float32",
             query_grid: int = 40, surface_m: float = 0.01, points: int = 2048, limit: int = 0,
             seed: int = 0) -> dict[str, Any]:
    """Chamfer distances (cm^2) of stereo (all views fused) and single-view predictions, hand and object."""
    model = load_model(weights, key="--weights")
    pred = Predictor(model, device=device, dtype=dtype, query_grid=query_grid, surface_m=surface_m)
    from perception.stereoho.inference import ViewTensors

    n = len(data) if limit <= 0 else min(limit, len(data))
    rows = []
    rng = np.random.default_rng(seed)
    t_model = []
    skipped = 0
    for i in range(n):
        try:
            s = data[i]
        except InputError as exc:
            logger.warning("eval: skipping sample %d: %s", i, exc)
            skipped += 1
            continue
        V = s["crops"].shape[0]
        views = [ViewTensors(s["crops"][v], s["uv"][v], s["geom"][v], None) for v in range(V)]  # type: ignore[arg-type]
        settings = {"stereo": views} if V > 1 else {}
        settings.update({f"view{v}": [views[v]] for v in range(V)})
        row: dict[str, Any] = {"index": i}
        for name, vs in settings.items():
            t0 = time.perf_counter()
            got = pred.predict(vs)
            t_model.append(time.perf_counter() - t0)
            for part in PARTS:
                gt = resample(s[f"points_{part}"], points, rng)
                pr = got[part]
                prs = resample(pr, points, rng)
                row[f"{name}/{part}/cd_sum_cm2"] = chamfer_cm2(gt, prs, "sum")
                row[f"{name}/{part}/cd_mean_cm2"] = chamfer_cm2(gt, prs, "mean")
                row[f"{name}/{part}/points"] = int(pr.shape[0])
        # The auto-encoders alone (ground-truth T-SDF -> codes -> decoder): the paper's footnote figure
        # and the upper bound of what the encoder can reach with these codebooks.
        for part in PARTS:
            with torch.inference_mode():
                x = normalised_tsdf(torch.from_numpy(s[f"tsdf_{part}"])[None].to(pred.device), model.cfg)
                idx = model.vqvae[part].code_indices(x)
                rec = model.vqvae[part].decode_indices(idx)[:, 0].float() * model.cfg.truncation_m
            pr = pred.surface_points(rec[0])
            gt = resample(s[f"points_{part}"], points, rng)
            prs = resample(pr, points, rng)
            row[f"autoencoder/{part}/cd_sum_cm2"] = chamfer_cm2(gt, prs, "sum")
            row[f"autoencoder/{part}/cd_mean_cm2"] = chamfer_cm2(gt, prs, "mean")
        rows.append(row)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "eval_samples.jsonl").open("w", encoding="utf-8") as f:
        for r in rows:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    summary: dict[str, Any] = {"samples": len(rows), "skipped": skipped, "points": points, "weights": weights, "query_grid": query_grid,
                               "surface_m": surface_m, "mean_predict_s": float(np.mean(t_model)) if t_model else 0.0}
    keys = sorted({k for r in rows for k in r if k != "index" and not k.endswith("/points")})
    for k in keys:
        vals = np.array([r[k] for r in rows if k in r], dtype=np.float64)
        finite = vals[np.isfinite(vals)]
        summary[k] = float(np.mean(finite)) if finite.size else float("inf")
        summary[k.rsplit("/", 1)[0] + "/empty"] = int(np.sum(~np.isfinite(vals)))
    # Single view: the mean over all views (the paper aggregates left and right).
    for part in PARTS:
        for red in ("cd_sum_cm2", "cd_mean_cm2"):
            vs = [summary[k] for k in keys if k.startswith("view") and k.endswith(f"/{part}/{red}")]
            if vs:
                summary[f"single/{part}/{red}"] = float(np.mean(vs))
    (out / "eval.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return summary

