"""The object cues' ablation on a recording with a reference: detection and centroid error with each cue off.

    python benchmarks/ablation.py --recording DIR --reference FILE [--masks DIR]

Each row runs ``perception.evaluation.evaluate`` (the default config, one ``perception.object.cue_*``
key changed) over the whole recording and prints: frames with the hand in every view, frames with
an object mask in every view, valid frames (pair + triangulation check), the median centroid
error against the reference, the mean mask IoU and the observer's p50 time per frame.
``python benchmarks/footage.py --out DIR`` writes a composite recording to run it on.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
# Run as a script: the project root first, and not this folder (its perception.py would shadow the package).
sys.path[:] = [str(_ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

ROWS = [("all cues on (default)", {}), ("ring off (disc beyond the fingertips)", {"cue_ring": False}),
        ("skin off", {"cue_skin": False}), ("background plate off", {"cue_background": False}),
        ("person off", {"cue_person": False}), ("stereo choice off", {"cue_stereo": False}),
        ("tracking off", {"cue_tracking": False}), ("GrabCut on", {"cue_grabcut": True})]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recording", required=True)
    ap.add_argument("--reference", required=True)
    ap.add_argument("--masks")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    from handover.config import load_config
    from perception.evaluation import evaluate

    print("| cues | hand, all views | object, all views | valid | centroid error (median) | mask IoU (mean) | p50 ms |")
    print("|---|---|---|---|---|---|---|")
    for label, change in ROWS:
        cfg = load_config(None, [f"perception.object.{k}={str(v).lower()}" for k, v in change.items()])
        res = evaluate(cfg, args.recording, args.reference, args.masks, write=False, heights=False)
        rows, s = res.rows, res.summary
        n = len(rows)
        obj_all = sum(all(r.get(f"{c}_object", 0) for c in ("left", "right")) for r in rows)
        ious = [v for k, v in s.items() if k.endswith("_iou_mean") and v is not None]
        err = s.get("centroid_error_m_median")
        print(f"| {label} | {sum(r['hand_all_views'] for r in rows)}/{n} | {obj_all}/{n} | {sum(r['valid'] for r in rows)}/{n} "
              f"| {'-' if err is None else f'{100 * err:.1f} cm'} | {sum(ious) / len(ious) if ious else float('nan'):.2f} "
              f"| {s.get('observe_ms_p50') or float('nan'):.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
