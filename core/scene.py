"""What a simulated or scripted scene tells the runtime about each trial (real cells have none)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class TrialSetup:
    """The labels of one trial, as the benchmark names them."""

    object: str
    filled: bool
    location: int | None
    style: str
    seed: int


@dataclass(frozen=True)
class TrialMetrics:
    """What the scene measured during a trial; None where the scene cannot know."""

    d_mm: float | None = None  # delivered object's base centre to the delivery target, on the table
    hand_contacts: int | None = None  # robot-hand contact events
    min_hand_clearance_m: float | None = None  # nearest robot-hand distance before the grasp
    delivered_mass_ratio: float | None = None  # filled containers: mass delivered / mass handed over
    upright: bool | None = None  # the delivered object stands upright
    # After a release at the delivery pose: the object rests on the table (False: it fell over,
    # rolled or fell off). A release that leaves it anywhere else is not a delivery.
    placed: bool | None = None
    # Sim: p50 over the trial's reconstructions of the object Chamfer against the true surface
    # (cm^2, mean form; sim.recon_truth). None: no reconstruction, or no ground truth.
    reconstruction_object_cd_cm2_p50: float | None = None


class Scene(Protocol):
    def begin_trial(self, index: int) -> TrialSetup:
        """Reset the scene for trial ``index`` (deterministic for the configured seed)."""
        ...

    def trial_metrics(self) -> TrialMetrics:
        """Measurements of the trial that just ended."""
        ...
