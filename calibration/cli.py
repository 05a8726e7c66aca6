"""``calibrate-handeye``: hand-eye calibration of the static cameras (capture, solve, check)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="calibrate-handeye", description="Tsai hand-eye calibration of the cameras.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    p = sub.add_parser("capture", help="capture board images and TCP poses")
    p.add_argument("--config", metavar="FILE")
    p.add_argument("--camera", metavar="NAME", required=True)
    p.add_argument("--out", metavar="DIR", required=True)
    p.add_argument("--auto", action="store_true")
    p = sub.add_parser("solve", help="solve the hand-eye transform from a sample folder")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--setup", choices=["eye-to-hand", "eye-in-hand"], default="eye-to-hand")
    p.add_argument("--method", choices=["tsai", "park", "horaud", "andreff", "daniilidis", "all"], default="tsai")
    p.add_argument("--out", metavar="FILE.yaml")
    p = sub.add_parser("check", help="check a calibration against a sample folder")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--calibration", metavar="FILE.yaml")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    print(f"calibrate-handeye {args.command}: not available yet: hand-eye calibration is not part of this "
          f"release", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
