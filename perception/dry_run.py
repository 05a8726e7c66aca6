"""Dry-run outputs: ``observations.jsonl`` (one line per stereo frame) and PLY point clouds.

Each line of ``observations.jsonl``::

    {"frame": 12, "t_s": 0.4, "views": [{"name": "left", "hand": "right", "hand_box": [x0, y0, x1, y1],
      "object_box": [...], "wrist_base": [x, y, z], "wrist_disagreement_m": 0.03}, ...],
     "object_centroid_base": [x, y, z], "wrist_base": [x, y, z], "wrist_source": "triangulated",
     "wrist_disagreeing_views": [], "reprojection_px": [1.2, 0.8], "valid": true}

``wrist_source`` is "triangulated" (two or more views' landmarks) or "pnp" (one view: flagged, its
depth is unreliable for a small hand); a view's ``wrist_disagreement_m`` is its own PnP wrist's
distance from the triangulated one, and ``wrist_disagreeing_views`` lists the views beyond
``perception.hand.max_wrist_disagreement_m``, whose wrist was not used.

Boxes in pixels, positions in metres in the robot base frame, null where not found. ``t_s`` is
seconds since the first logged frame. Every line is flushed, so a run cut short keeps what it saw.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from core.types import Observation


def _num(x: float) -> float | None:
    return round(float(x), 6) if math.isfinite(float(x)) else None


def _vec(v: Any) -> list[float | None] | None:
    return None if v is None else [_num(x) for x in np.asarray(v, dtype=np.float64).ravel()]


def observation_record(obs: Observation, t0_s: float = 0.0) -> dict[str, Any]:
    """The JSON-able line of one observation."""
    views = []
    for v in obs.views:
        views.append({"name": v.camera, "hand": v.handedness if v.hand_box is not None else None,
                      "hand_box": _vec(v.hand_box), "object_box": _vec(v.object_box),
                      "wrist_base": _vec(v.T_base_wrist[:3, 3]) if v.T_base_wrist is not None else None,
                      "wrist_disagreement_m": _num(v.wrist_disagreement_m) if v.wrist_disagreement_m is not None
                      else None})
    return {"frame": int(obs.frame_index), "t_s": _num(obs.t_s - t0_s), "views": views,
            "object_centroid_base": _vec(obs.object_centroid_base),
            "wrist_base": _vec(obs.T_base_wrist[:3, 3]) if obs.T_base_wrist is not None else None,
            "wrist_source": obs.wrist_source or None,
            "wrist_disagreeing_views": [v.camera for v in obs.views if v.hand_box is not None
                                        and v.wrist_disagreement_m is not None and v.T_base_wrist is None],
            "reprojection_px": [_num(e) for e in obs.reprojection_px] if obs.reprojection_px else None,
            "valid": bool(obs.valid)}


class ObservationLog:
    """Appends one JSON line per observation to ``path`` (usually ``<run>/observations.jsonl``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: TextIO | None = open(self.path, "a", encoding="utf-8")
        self._t0: float | None = None
        self.lines = 0
        self.valid = 0

    def write(self, obs: Observation) -> dict[str, Any]:
        if self._t0 is None:
            self._t0 = obs.t_s
        rec = observation_record(obs, self._t0)
        if self._fh is not None:
            self._fh.write(json.dumps(rec, allow_nan=False) + "\n")
            self._fh.flush()
        self.lines += 1
        self.valid += int(obs.valid)
        return rec

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> "ObservationLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_ply(path: str | Path, points: NDArray[np.floating], colors: NDArray[np.uint8] | None = None) -> Path:
    """Write (N, 3) points (metres) as an ASCII PLY, optionally with (N, 3) RGB colours."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)] if colors is None else pts
    p = Path(path)
    header = ["ply", "format ascii 1.0", f"element vertex {len(pts)}", "property float x", "property float y",
              "property float z"]
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if len(colors) != len(pts):
            raise ValueError(f"{len(colors)} colours for {len(pts)} points")
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    with open(p, "w", encoding="ascii") as fh:
        fh.write("\n".join(header) + "\n")
        if colors is None:
            np.savetxt(fh, pts, fmt="%.6f")
        else:
            for q, c in zip(pts, colors):
                fh.write(f"{q[0]:.6f} {q[1]:.6f} {q[2]:.6f} {c[0]} {c[1]} {c[2]}\n")
    return p


def read_ply(path: str | Path) -> NDArray[np.float64]:
    """The points of an ASCII PLY written by ``write_ply``."""
    lines = Path(path).read_text(encoding="ascii").splitlines()
    end = lines.index("end_header")
    n = int(next(line.split()[-1] for line in lines if line.startswith("element vertex")))
    rows = [list(map(float, line.split()[:3])) for line in lines[end + 1:end + 1 + n]]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)
