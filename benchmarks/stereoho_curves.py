"""Learning curves of a StereoHO training run folder (its ``metrics_*.jsonl``) as one PNG.

    python benchmarks/stereoho_curves.py runs/stereoho_cell [--out perception/stereoho/weights/learning_curves.png]

Panels: the VQ-VAEs' T-SDF L1 (mm) per part, the encoder's weighted cross-entropy per part and its
code accuracy on occupied cells. Prints the first and last logged figures of each run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="default: RUN/learning_curves.png")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {n: _rows(args.run / f"metrics_{n}.jsonl") for n in ("vqvae_object", "vqvae_hand", "encoder")}
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for part in ("object", "hand"):
        r = runs[f"vqvae_{part}"]
        axes[0].plot([x["step"] for x in r], [x["l1_m"] * 1e3 for x in r], label=f"{part} VQ-VAE")
        e = runs["encoder"]
        axes[1].plot([x["step"] for x in e], [x[f"ce_{part}"] for x in e], label=part)
        axes[2].plot([x["step"] for x in e], [x[f"acc_{part}_occ"] for x in e], label=part)
    for ax, title in zip(axes, ("VQ-VAE T-SDF L1 (mm)", "encoder weighted cross-entropy", "encoder code accuracy, occupied cells")):
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.legend()
    axes[0].set_yscale("log")
    fig.tight_layout()
    out = args.out or args.run / "learning_curves.png"
    fig.savefig(out, dpi=90)
    for name, r in runs.items():
        if r:
            keys = [k for k in r[-1] if k != "step"]
            first = " ".join(f"{k}={r[0][k]:.4g}" for k in keys)
            last = " ".join(f"{k}={r[-1][k]:.4g}" for k in keys)
            print(f"{name}: step {r[0]['step']}: {first}\n{name}: step {r[-1]['step']}: {last}")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
