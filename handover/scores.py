"""The benchmark's per-trial scores (CORSMAL protocol, as the StereoHO paper defines them)."""

from __future__ import annotations

from dataclasses import dataclass

RHO_MM = 500.0  # delivery distance beyond which delta is 0
ETA_S = 1.0  # handover time that still scores full efficiency
TAU_S = 15.0  # handover time at which efficiency reaches 0
TAU_STRICT_S = 5.0  # the stricter revised benchmark


def delivery_score(d_mm: float | None, rho_mm: float = RHO_MM) -> float:
    """delta = 1 - d / rho for d < rho, else 0; 0 when nothing was delivered."""
    if d_mm is None or d_mm >= rho_mm:
        return 0.0
    return 1.0 - max(d_mm, 0.0) / rho_mm


def efficiency_score(t_s: float | None, eta_s: float = ETA_S, tau_s: float = TAU_S) -> float:
    """gamma = 1 - (max(t, eta) - eta) / (tau - eta) for t < tau, else 0."""
    if t_s is None or t_s >= tau_s:
        return 0.0
    return 1.0 - (max(t_s, eta_s) - eta_s) / (tau_s - eta_s)


@dataclass(frozen=True)
class TrialScores:
    delta: float
    gamma: float
    gamma_5s: float
    mu: float | None  # delivered mass ratio, only for filled containers
    G: float  # grasp success: held after the retract
    D: float  # delivery success

    def as_dict(self) -> dict[str, float | None]:
        return {"delta": self.delta, "gamma": self.gamma, "gamma_5s": self.gamma_5s, "mu": self.mu,
                "G": self.G, "D": self.D}


def score_trial(*, grasped: bool, delivered: bool, t_s: float | None, d_mm: float | None,
                filled: bool = False, delivered_mass_ratio: float | None = None) -> TrialScores:
    """Score one trial. A trial that did not deliver scores 0 on delta, gamma and mu."""
    t = t_s if delivered else None
    d = d_mm if delivered else None
    mu: float | None = None
    if filled:
        mu = float(delivered_mass_ratio or 0.0) if delivered else 0.0
    return TrialScores(
        delta=delivery_score(d),
        gamma=efficiency_score(t),
        gamma_5s=efficiency_score(t, tau_s=TAU_STRICT_S),
        mu=mu,
        G=1.0 if grasped else 0.0,
        D=1.0 if delivered else 0.0,
    )
