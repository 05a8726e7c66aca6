"""Each sim trial records its reconstructions' object Chamfer against the true object (sim.recon_truth)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from core.types import Reconstruction
from perception.config import VisualHullConfig
from perception.reconstruction import make_reconstructor
from perception.reconstruction.base import ReconstructionResult, Reconstructor
from sim.objects import get_object
from sim.recon_truth import ReconstructionScorer, object_surface


class _Fixed(Reconstructor):
    name = "fixed"

    def __init__(self, points_wrist):
        self.points = points_wrist

    def reconstruct(self, frame, obs):
        return ReconstructionResult(Reconstruction(t_s=0.0, T_base_wrist=obs.T_base_wrist, hand_points_wrist=self.points,
                                                   object_points_wrist=self.points, quality=4.0, ious={}, backend="fixed"))


def test_scorer_measures_the_reconstruction_against_the_frame_truth() -> None:
    from sim.training_scenes import CellRenderer, make_scene

    r = CellRenderer(640, 480)
    try:
        sc = make_scene(r, np.random.default_rng(3), train=False, object_name="bottle")
    finally:
        r.close()
    T_bo = sc.T_base_wrist @ sc.plan.T_wrist_obj
    frame = sc.frame()
    frame = replace(frame, frames=tuple(replace(f, truth={"T_base_object": T_bo}) for f in frame.frames))
    obs = sc.observation()
    true_w = object_surface(get_object("bottle"), seed=7) @ sc.plan.T_wrist_obj[:3, :3].T + sc.plan.T_wrist_obj[:3, 3]
    exact = ReconstructionScorer(_Fixed(true_w), get_object("bottle"))
    for _ in range(3):
        exact.reconstruct(frame, obs)
    assert exact.take_p50() < 0.3  # two samplings of one surface (~4 mm apart on the bottle)
    assert exact.take_p50() is None  # taken
    shifted = ReconstructionScorer(_Fixed(true_w + [0.02, 0.0, 0.0]), get_object("bottle"))
    shifted.reconstruct(frame, obs)
    assert shifted.take_p50() > 1.0  # 2 cm off sideways
    hull = ReconstructionScorer(make_reconstructor(VisualHullConfig()), get_object("bottle"))
    assert hull.reconstruct(frame, obs).ok
    cd = hull.take_p50()
    assert cd is not None and 0.05 < cd < 20.0
    # No truth in the frames (a real camera): nothing recorded.
    hull.reconstruct(sc.frame(), obs)
    assert hull.take_p50() is None
