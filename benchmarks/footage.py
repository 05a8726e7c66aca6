"""Part-real two-camera handover footage, composited from ``../shared/real/`` (no real handover clip exists here).

    python benchmarks/footage.py --out /tmp/composite [--frames 40] [--seed 0]

The background is the real calibrated D435i stereo pair of ``lode_bottle`` (white wall, wooden
table, a green bottle standing on it: a distractor). Into both views the real-background-free
cut-out of ``choc_handheld`` (a rendered MANO hand holding a drinking glass, with its ground-truth
mask) is pasted so that the glass's mask centroid lands on the projection of one 3-D point that
moves along a hold-and-lift trajectory, scaled by each view's depth to a 6.5 cm glass (the hand
then ~80-100 px, the glass ~45-60 px). A person is drawn in dark clothes (a sleeve from the wrist
to a shoulder behind the hand, a torso), projected from 3-D so that it is consistent in the two
views; the right view sees the cut-out slightly rotated and shaded. Sensor noise and JPEG
compression are added. The first ``empty_frames`` frames show no person.

Written: a recording folder (``recording.yaml``, ``left/`` ``right/`` JPEGs), ``background/<cam>.png``
(the empty cell, a different noise draw), ``masks/<cam>/<frame>.png`` (the glass's ground truth,
255 = object, as visible after the hand is pasted over it), ``hand_masks/<cam>/<frame>.png`` and
``reference.json`` (``[{"frame", "centroid_base"}]``: the 3-D point the glass was placed on).

What this footage is not: the hand is the same rendered hand in both views (not a second
viewpoint of it), the fingers never lie behind the glass, the person is a drawn silhouette.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

_ROOT = Path(__file__).resolve().parents[1]
# Run as a script: the project root first, and not this folder (its perception.py would shadow the package).
sys.path[:] = [str(_ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from core.types import CameraCalibration  # noqa: E402
from perception.cameras.calibration_file import calibration_from_mapping  # noqa: E402
from perception.triangulation import project_base_points  # noqa: E402

REAL = _ROOT.parent / "shared" / "real"
GLASS_HEIGHT_M = 0.065
CHOC_OBJECT, CHOC_HAND = 100, 200


@dataclass(frozen=True)
class Cutout:
    rgb: NDArray[np.uint8]  # crop of the choc image
    obj: NDArray[np.bool_]
    hand: NDArray[np.bool_]
    centroid: tuple[float, float]  # of the object mask, crop pixels
    glass_px: float  # object mask height in the crop
    wrist: tuple[float, float]  # where the forearm leaves the hand (top of the hand mask), crop pixels


def load_cutout(real: Path = REAL) -> Cutout:
    rgb = cv2.cvtColor(cv2.imread(str(real / "choc_handheld" / "rgb.png")), cv2.COLOR_BGR2RGB)
    mask = cv2.imread(str(real / "choc_handheld" / "mask.png"), cv2.IMREAD_UNCHANGED)
    ys, xs = np.nonzero(mask)
    x0, y0, x1, y1 = xs.min() - 4, ys.min() - 4, xs.max() + 5, ys.max() + 5
    crop, m = rgb[y0:y1, x0:x1].copy(), mask[y0:y1, x0:x1]
    obj, hand = m == CHOC_OBJECT, m == CHOC_HAND
    oy, ox = np.nonzero(obj)
    hy, hx = np.nonzero(hand)
    top = hy.min()
    wrist = (float(hx[hy <= top + 6].mean()), float(top))
    return Cutout(crop, obj, hand, (float(ox.mean()), float(oy.mean())), float(oy.max() - oy.min() + 1), wrist)


def load_stereo(real: Path = REAL) -> tuple[list[CameraCalibration], list[NDArray[np.uint8]]]:
    meta = yaml.safe_load((real / "lode_bottle" / "recording.yaml").read_text())
    calibs, images = [], []
    for entry in meta["cameras"]:
        calibs.append(calibration_from_mapping(entry, entry["name"], "lode_bottle"))
        img = cv2.imread(str(real / "lode_bottle" / entry["source"] / "000000.png"))
        images.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    return calibs, images


def trajectory(n: int, empty: int) -> list[NDArray[np.float64] | None]:
    """The glass centre (lode base frame, m) per frame: held beside the table, moved, then lifted."""
    out: list[NDArray[np.float64] | None] = [None] * empty
    m = max(n - empty, 1)
    for k in range(m):
        s = k / max(m - 1, 1)
        x = -0.10 + 0.22 * s
        y = 0.05 + 0.06 * np.sin(2 * np.pi * s)
        z = 0.16 + 0.12 * max(0.0, s - 0.5) * 2 + 0.02 * np.sin(5 * s)
        out.append(np.array([x, y, z]))
    return out


def _person(img: NDArray[np.uint8], calib: CameraCalibration, p: NDArray[np.float64], wrist_px: NDArray[np.float64],
            rng: np.random.Generator) -> None:
    """A dark sleeve from the wrist to a shoulder behind the hand and a torso, drawn in place."""
    shoulder = p + np.array([-0.12, 0.28, 0.22])
    torso = [shoulder + d for d in (np.array([-0.40, 0.05, 0.05]), np.array([0.04, 0.05, 0.05]),
                                    np.array([0.04, 0.10, -0.55]), np.array([-0.40, 0.10, -0.55]))]
    uv, _ = project_base_points(calib, np.array([shoulder, *torso]))
    colour = np.array([38, 40, 52]) + rng.integers(-4, 5, 3)
    cv2.fillConvexPoly(img, np.round(uv[1:]).astype(np.int32), tuple(int(c) for c in colour), cv2.LINE_AA)
    depth = float((calib.T_cam_base @ np.append(p, 1.0))[2])
    width = max(3, int(calib.K[0, 0] * 0.075 / depth))
    cv2.line(img, tuple(int(v) for v in np.round(wrist_px)), tuple(int(v) for v in np.round(uv[0])),
             tuple(int(c) for c in colour + 8), width, cv2.LINE_AA)


def composite_view(bg: NDArray[np.uint8], calib: CameraCalibration, cut: Cutout, p: NDArray[np.float64] | None,
                   angle_deg: float, gain: float, rng: np.random.Generator
                   ) -> tuple[NDArray[np.uint8], NDArray[np.bool_], NDArray[np.bool_]]:
    """One view: background + person + hand-with-glass; returns (image, object mask, hand mask)."""
    img = bg.astype(np.float32).copy()
    h, w = bg.shape[:2]
    obj_full = np.zeros((h, w), bool)
    hand_full = np.zeros((h, w), bool)
    if p is not None:
        uv, _ = project_base_points(calib, p[None])
        depth = float((calib.T_cam_base @ np.append(p, 1.0))[2])
        scale = calib.K[0, 0] * GLASS_HEIGHT_M / (depth * cut.glass_px)
        M = cv2.getRotationMatrix2D(cut.centroid, angle_deg, scale)
        M[:, 2] += uv[0] - np.asarray(cut.centroid)
        wrist = M @ np.array([*cut.wrist, 1.0])
        canvas = img.astype(np.uint8)
        _person(canvas, calib, p, wrist, rng)
        img = canvas.astype(np.float32)
        warp = lambda a, interp: cv2.warpAffine(a, M, (w, h), flags=interp, borderValue=0)  # noqa: E731
        alpha = warp((cut.obj | cut.hand).astype(np.float32), cv2.INTER_LINEAR)[..., None]
        fg = warp(cut.rgb.astype(np.float32) * gain, cv2.INTER_LINEAR)
        img = img * (1 - alpha) + fg * alpha
        obj_full = warp(cut.obj.astype(np.uint8), cv2.INTER_NEAREST) > 0
        hand_full = warp(cut.hand.astype(np.uint8), cv2.INTER_NEAREST) > 0
    noise = rng.normal(0, 3.0, img.shape).astype(np.float32)
    out = np.clip(img + noise, 0, 255).astype(np.uint8)
    return out, obj_full, hand_full


def write_footage(out: Path, frames: int = 40, seed: int = 0, empty_frames: int = 3, real: Path = REAL) -> Path:
    """Write the composite recording folder with its ground truth; returns ``out``."""
    rng = np.random.default_rng(seed)
    calibs, backgrounds = load_stereo(real)
    cut = load_cutout(real)
    out.mkdir(parents=True, exist_ok=True)
    traj = trajectory(frames, empty_frames)
    cams = []
    for v, (calib, bg) in enumerate(zip(calibs, backgrounds)):
        for sub in (calib.name, f"masks/{calib.name}", f"hand_masks/{calib.name}", "background"):
            (out / sub).mkdir(parents=True, exist_ok=True)
        plate = np.clip(bg + rng.normal(0, 3.0, bg.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(out / "background" / f"{calib.name}.png"), cv2.cvtColor(plate, cv2.COLOR_RGB2BGR))
        for i, p in enumerate(traj):
            angle = (8.0 if v else -4.0) + 6.0 * np.sin(i / 5.0)
            img, obj, hand = composite_view(bg, calib, cut, p, angle, 0.92 if v else 1.0, rng)
            cv2.imwrite(str(out / calib.name / f"{i:06d}.jpg"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 90])
            cv2.imwrite(str(out / "masks" / calib.name / f"{i:06d}.png"), obj.astype(np.uint8) * 255)
            cv2.imwrite(str(out / "hand_masks" / calib.name / f"{i:06d}.png"), hand.astype(np.uint8) * 255)
        cams.append({"name": calib.name, "source": calib.name, "K": calib.K.tolist(),
                     "dist": np.asarray(calib.dist).tolist(), "width": calib.width, "height": calib.height,
                     "T_base_cam": calib.T_base_cam.tolist()})
    reference = [{"frame": i, "centroid_base": [round(float(x), 6) for x in p]} for i, p in enumerate(traj)
                 if p is not None]
    (out / "recording.yaml").write_text(yaml.safe_dump({"fps": 15.0, "cameras": cams}, sort_keys=False))
    (out / "reference.json").write_text(json.dumps(reference, indent=1))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(write_footage(Path(args.out), args.frames, args.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
