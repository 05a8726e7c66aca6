"""Reconstruction against the ground truth of held-out MuJoCo cell scenes (``benchmarks/reconstruction.py``).

Scenes: every object of ``sim.objects`` in the cell's hand at the 3 handover locations, random
wrist rotations and grips, seen by the cell's calibrated left and right cameras (the held-out
seed ``BENCH_SEED``, never a training seed), plus empty hands. Backends: the visual hull with and
without depth carving, the depth baseline, StereoHO's raw decoder output and StereoHO after the
shared post-processing (``postprocess.finish``). Per scene, backend and view setting (both views,
each view alone): object and hand Chamfer distance (the paper's cm^2 sum over 2048-point sets, and
the mean form), F-score at 5 and 10 mm, the fraction of the planner's top-10 grasps that are
antipodal on the *true* object surface with the clearance box free of the *true* hand, and the
latency of the reconstruction call.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from core.configbase import retype
from core.types import Observation, StereoFrame
from perception.config import (DepthReconstructionConfig, GraspConfig, ReconstructionConfig, StereoHOReconstructionConfig,
                               VisualHullConfig)
from perception.grasps.antipodal import AntipodalPlanner
from perception.stereoho.metrics import chamfer_cm2, resample
from perception.stereoho.synthetic import Part

logger = logging.getLogger(__name__)

BENCH_SEED = 424242
SETTINGS: dict[str, tuple[int, ...]] = {"stereo": (0, 1), "left": (0,), "right": (1,)}
GT_POINTS = 2048  # points per set for the Chamfer sums (the paper's fixed-size sets)
TOP_K = 10
FSCORE_M = (0.005, 0.010)

Recon = Callable[[StereoFrame, Observation], "tuple[NDArray, NDArray] | None"]


@dataclass(frozen=True)
class GroundTruth:
    hand: Part
    object: Part | None
    hand_points: NDArray[np.float64]  # (GT_POINTS, 3) wrist frame
    object_points: NDArray[np.float64] | None
    hand_dense: NDArray[np.float64]  # denser hand surface for the clearance-box test


def ground_truth(scene: Any, seed: int) -> GroundTruth:
    rng = np.random.default_rng([seed, 99])
    obj = scene.object
    return GroundTruth(hand=scene.hand, object=obj, hand_points=scene.hand.surface_points(GT_POINTS, rng),
                       object_points=None if obj is None else obj.surface_points(GT_POINTS, rng),
                       hand_dense=scene.hand.surface_points(6000, rng))


def bench_scenes(renderer: Any, *, per_object: int = 3, empty: int = 3, seed: int = BENCH_SEED,
                 objects: tuple[str, ...] | None = None) -> list[Any]:
    """Held-out scenes: ``per_object`` per object (locations 1, 2, 3 in turn), then ``empty`` empty hands."""
    from sim.training_scenes import OBJECT_NAMES, make_scene

    names = list(objects or OBJECT_NAMES)
    jobs = [(n, k % 3) for n in names for k in range(per_object)] + [(None, k % 3) for k in range(empty)]
    return [make_scene(renderer, np.random.default_rng([seed, i]), train=False, object_name=n, location=loc)
            for i, (n, loc) in enumerate(jobs)]


def fscore(gt: NDArray, pred: NDArray, tau_m: float) -> float:
    """F-score at ``tau_m``: harmonic mean of precision (pred near gt) and recall (gt near pred); 0 if empty."""
    if gt.shape[0] == 0 or pred.shape[0] == 0:
        return 0.0
    precision = float(np.mean(cKDTree(gt).query(pred)[0] < tau_m))
    recall = float(np.mean(cKDTree(pred).query(gt)[0] < tau_m))
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def grasps_true_ok(T_wrist_grasp: NDArray, gt: GroundTruth, gcfg: GraspConfig) -> NDArray[np.bool_]:
    """Per grasp: antipodal on the true object surface (the closing line's outermost contacts within
    the friction cone of the true normals, the object narrower than the open fingers) and the
    clearance box free of the true hand."""
    m = T_wrist_grasp.shape[0]
    if m == 0 or gt.object is None:
        return np.zeros(m, dtype=bool)
    x = T_wrist_grasp[:, :3, 0]
    z = T_wrist_grasp[:, :3, 2]
    centre = T_wrist_grasp[:, :3, 3] - gcfg.grasp_depth_m * z  # the contacts lie grasp_depth_m behind the tips
    half = gcfg.max_width_m / 2
    ts = np.linspace(-half, half, int(gcfg.max_width_m / 0.0005) + 1)
    line = centre[:, None, :] + ts[None, :, None] * x[:, None, :]
    inside = gt.object.sdf(line.reshape(-1, 3)).reshape(m, ts.size) <= 0
    ok = inside.any(axis=1) & ~inside[:, 0] & ~inside[:, -1]
    first = np.argmax(inside, axis=1)
    last = ts.size - 1 - np.argmax(inside[:, ::-1], axis=1)
    width = ts[last] - ts[first]
    ok &= width <= gcfg.max_width_m - gcfg.width_margin_m
    p1 = centre + ts[first][:, None] * x
    p2 = centre + ts[last][:, None] * x
    cos_cone = math.cos(math.atan(gcfg.friction_coeff))
    n1 = gt.object._grad(p1)
    n2 = gt.object._grad(p2)
    ok &= (np.sum(n1 * -x, axis=1) >= cos_cone) & (np.sum(n2 * x, axis=1) >= cos_cone)
    clear = AntipodalPlanner(gcfg).hand_clear(T_wrist_grasp, gt.hand_dense)
    return ok & clear


def approach_hint(obs: Observation, gt: GroundTruth) -> NDArray[np.float64] | None:
    """As ``perception.chain``: horizontal, from the robot base towards the object, in the wrist frame."""
    T = np.asarray(obs.T_base_wrist)
    c_w = gt.object_points.mean(axis=0) if gt.object_points is not None else np.zeros(3)
    hint = T[:3, :3] @ c_w + T[:3, 3]
    hint[2] = 0.0
    n = float(np.linalg.norm(hint))
    return T[:3, :3].T @ (hint / n) if n > 1e-6 else None


def score(pred: tuple[NDArray, NDArray] | None, gt: GroundTruth, obs: Observation, planner: AntipodalPlanner,
          rng: np.random.Generator) -> dict[str, float]:
    """The figures of one reconstruction (``pred``: hand and object points, wrist frame; None: none)."""
    row: dict[str, float] = {"ok": float(pred is not None)}
    hand, obj = (np.zeros((0, 3)), np.zeros((0, 3))) if pred is None else (np.asarray(pred[0]), np.asarray(pred[1]))
    for part, p, g in (("hand", hand, gt.hand_points), ("object", obj, gt.object_points)):
        row[f"{part}_points"] = float(p.shape[0])
        if g is None:
            continue
        ps = resample(p, GT_POINTS, rng)
        row[f"{part}_cd_sum_cm2"] = chamfer_cm2(g, ps, "sum")
        row[f"{part}_cd_mean_cm2"] = chamfer_cm2(g, ps, "mean")
        for tau in FSCORE_M:
            row[f"{part}_f{int(tau * 1000)}mm"] = fscore(g, p, tau)
    if gt.object is not None:
        good, n = 0, 0
        if obj.shape[0] >= 4 and hand.shape[0] > 0:
            grasps = planner.plan(obj, hand, approach_hint_wrist=approach_hint(obs, gt))
            top = grasps.T_wrist_grasp[:TOP_K]
            good, n = int(np.count_nonzero(grasps_true_ok(top, gt, planner.cfg))), len(top)
        row["grasps"] = float(n)
        # Of the (up to) 10 best grasps planned, the fraction good on the true shapes; no grasp: 0.
        row["grasp_ok_top10"] = good / n if n else 0.0
        row["grasp_any_ok"] = float(good > 0)
    return row


def make_backends(rec: ReconstructionConfig, *, stereoho: bool = True) -> dict[str, Recon]:
    """name -> reconstruct(frame, obs) returning (hand, object) wrist-frame points or None."""
    from perception.reconstruction import make_reconstructor

    def wrap(r: Any) -> Recon:
        def run(frame: StereoFrame, obs: Observation) -> tuple[NDArray, NDArray] | None:
            res = r.reconstruct(frame, obs)
            if res.reconstruction is None:
                return None
            return res.reconstruction.hand_points_wrist, res.reconstruction.object_points_wrist
        return run

    out: dict[str, Recon] = {
        "visual_hull": wrap(make_reconstructor(retype(rec, VisualHullConfig, depth_carving=False))),
        "visual_hull+depth": wrap(make_reconstructor(retype(rec, VisualHullConfig, depth_carving=True))),
        "depth": wrap(make_reconstructor(retype(rec, DepthReconstructionConfig))),
    }
    if stereoho:
        sho = make_reconstructor(retype(rec, StereoHOReconstructionConfig))
        out["stereoho_raw"] = raw_stereoho(sho)
        out["stereoho"] = wrap(sho)
    return out


def raw_stereoho(backend: Any) -> Recon:
    """StereoHO's decoder output, thresholded, before the shared post-processing."""
    from perception.reconstruction.base import views_and_wrist
    from perception.stereoho.inference import prepare_view

    def run(frame: StereoFrame, obs: Observation) -> tuple[NDArray, NDArray] | None:
        views, T, _ = views_and_wrist(frame, obs)
        if T is None:
            return None
        images = {f.camera: f.image for f in frame.frames}
        inputs = [prepare_view(backend.model_cfg, images[v.camera], v.hand_mask, v.object_mask, v.calib, T,
                               backend.predictor.cells) for v in views]
        pts = backend.predictor.predict([i for i in inputs if i is not None])
        return pts["hand"], pts["object"]
    return run


def run_benchmark(scenes: list[Any], backends: dict[str, Recon], gcfg: GraspConfig, *,
                  settings: dict[str, tuple[int, ...]] = SETTINGS, seed: int = BENCH_SEED,
                  depth: bool = True, oracle: bool = True) -> list[dict[str, Any]]:
    """One row per (scene, backend, setting) with ``score``'s figures and ``latency_s``; with
    ``oracle`` also the ground-truth points themselves (backend ``ground_truth``: the ceiling of
    the grasp figure, which checks the check)."""
    planner = AntipodalPlanner(gcfg)
    rows = []
    for i, scene in enumerate(scenes):
        gt = ground_truth(scene, seed + i)
        for setting, views in settings.items():
            frame, obs = scene.frame(views=views, depth=depth), scene.observation(views=views)
            named = dict(backends)
            if oracle and setting == "stereo":
                named["ground_truth"] = lambda f, o: (gt.hand_points, gt.object_points)  # noqa: B023
            for name, fn in named.items():
                t0 = time.perf_counter()
                pred = fn(frame, obs) if scene.object is not None or name == "stereoho_raw" else None
                dt = time.perf_counter() - t0
                row = score(pred, gt, obs, planner, np.random.default_rng([seed, i, 5]))
                rows.append({"scene": i, "object": scene.plan.object_name or "(empty)", "location": scene.plan.location + 1,
                             "backend": name, "views": setting, "latency_s": dt, **row})
    return rows


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (backend, views): p50 Chamfer (a failed reconstruction counts as infinitely far), mean
    F-scores and grasp fraction (failures count 0), failure rate, p50 latency; held-object scenes only."""
    out = []
    keys = sorted({(r["backend"], r["views"]) for r in rows}, key=lambda k: (list(SETTINGS).index(k[1]) if k[1] in SETTINGS else 9, k[0]))
    for backend, views in keys:
        rs = [r for r in rows if r["backend"] == backend and r["views"] == views and r["object"] != "(empty)"]
        s: dict[str, Any] = {"backend": backend, "views": views, "scenes": len(rs)}
        for k in ("object_cd_sum_cm2", "object_cd_mean_cm2", "hand_cd_sum_cm2", "hand_cd_mean_cm2"):
            s[k + "_p50"] = float(np.median([r.get(k, math.inf) for r in rs])) if rs else math.nan
        for k in ("object_f5mm", "object_f10mm", "hand_f5mm", "hand_f10mm", "grasp_ok_top10", "grasp_any_ok"):
            s[k] = float(np.mean([r.get(k, 0.0) for r in rs])) if rs else math.nan
        s["failed"] = float(np.mean([1.0 - r["ok"] for r in rs])) if rs else math.nan
        s["latency_ms_p50"] = float(np.median([r["latency_s"] for r in rs]) * 1e3) if rs else math.nan
        empties = [r for r in rows if r["backend"] == backend and r["views"] == views and r["object"] == "(empty)"]
        s["empty_hand_object_points"] = float(np.mean([r["object_points"] for r in empties])) if empties else math.nan
        out.append(s)
    return out
