"""The report's time budget with the set-down's own states: "delivering" is the whole set-down."""

from __future__ import annotations

import pytest

from handover.report import HANDOVER_PHASES, phase_budget


def _trial(phases_s: dict[str, float], t_s: float) -> dict:
    return {"outcome": "delivered", "object": "cup", "t_s": t_s, "phases_s": phases_s}


def test_the_set_down_states_add_up_to_the_delivering_phase() -> None:
    new = _trial({"approaching": 1.0, "standoff": 0.5, "grasping": 0.4, "retracting": 0.3, "delivering": 1.2,
                  "lowering": 0.6, "unloading": 0.1, "releasing": 0.4, "homing": 2.0}, 4.9)
    old = _trial({"approaching": 1.0, "standoff": 0.5, "grasping": 0.4, "retracting": 0.3, "delivering": 2.3,
                  "homing": 2.0}, 4.9)  # a run folder from before the set-down had its own states
    for trial in (new, old):
        ((name, row), _) = phase_budget([trial])
        assert name == "cup" and row["delivering"][0] == pytest.approx(2.3)
        assert sum(row[ph][0] for ph in HANDOVER_PHASES) == pytest.approx(4.5)
