"""The MuJoCo cell as a ``core.scene.Scene``: trial set-up and the trial's measurements."""

from __future__ import annotations

import logging
import math

import numpy as np

from core.scene import TrialMetrics, TrialSetup
from sim.world import World

log = logging.getLogger(__name__)

# The delivered object rests on the table: its base within this of the table top ...
ON_TABLE_M = 0.02
# ... and slower than this.
AT_REST_MPS = 0.05


class SimScene:
    """``begin_trial(i)``: person ``seed + i`` with the object in hand; ``trial_metrics()``: what happened."""

    def __init__(self, world: World, *, seed: int, object_name: str, filled: bool, location: int | None,
                 style: str) -> None:
        self.world = world
        self.seed = seed
        self.object_name = object_name
        self.filled = filled
        self.location = location
        self.style = style
        self.setup: TrialSetup | None = None
        self.reconstruction_scorer = None  # a sim.recon_truth.ReconstructionScorer, set by handover.simrun

    def begin_trial(self, index: int) -> TrialSetup:
        seed = self.seed + index
        plan = self.world.reset_trial(seed=seed, style=self.style, location=self.location)
        if self.reconstruction_scorer is not None:
            self.reconstruction_scorer.reset()
        self.setup = TrialSetup(object=self.object_name, filled=self.filled, location=plan.location_index + 1,  # 1-based, as on the CLI
                                style=self.style, seed=seed)
        return self.setup

    def trial_metrics(self) -> TrialMetrics:
        w = self.world
        st = w.object_state()
        base = np.asarray(st["base"])
        resting = (bool(st["released_by_person"]) and not st["in_gripper"] and not st["on_floor"]
                   and abs(float(base[2])) < ON_TABLE_M and float(st["speed_mps"]) < AT_REST_MPS)
        d_mm = float(np.linalg.norm(base[:2] - w.delivery_xy_m) * 1000.0) if resting else None
        if not resting and st["released_by_person"]:
            log.info("the object is not resting on the table: base %s m, speed %.3f m/s, tilt %.0f deg, in the "
                     "gripper %s, on the floor %s", np.round(base, 3).tolist(), float(st["speed_mps"]),
                     float(st["tilt_deg"]), bool(st["in_gripper"]), bool(st["on_floor"]))
        upright = bool(float(st["tilt_deg"]) <= w.cfg.upright_tilt_deg) if resting else None
        ratio = None
        if self.filled and st["released_by_person"]:
            if st["on_floor"] or (not resting and not st["in_gripper"]):
                ratio = 0.0  # dropped (or still falling)
            else:
                tilt = float(st["max_tilt_deg"])
                lo, hi = w.cfg.upright_tilt_deg, w.cfg.spill_tilt_deg
                ratio = 1.0 if tilt <= lo else max(0.0, 1.0 - (tilt - lo) / (hi - lo))
        clearance = w.min_clearance_m if math.isfinite(w.min_clearance_m) else None
        placed = resting if st["released_by_person"] and not st["in_gripper"] else None
        cd = self.reconstruction_scorer.take_p50() if self.reconstruction_scorer is not None else None
        return TrialMetrics(d_mm=d_mm, hand_contacts=w.hand_contact_events, min_hand_clearance_m=clearance,
                            delivered_mass_ratio=ratio, upright=upright, placed=placed,
                            reconstruction_object_cd_cm2_p50=cd)
