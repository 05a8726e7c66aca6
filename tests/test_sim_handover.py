"""Closed-loop handovers in the MuJoCo cell, through the real runtime (the issue's four cases)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handover.config import load_config
from core.errors import ExitCode
from handover.records import RunRecords
from handover.cell import TrialSpec
from handover.simrun import run_trials

pytestmark = pytest.mark.slow


def run_one(tmp_path: Path, spec: TrialSpec, seed: int = 0, **overrides: str) -> dict:
    cfg = load_config(None, [f"{k}={v}" for k, v in overrides.items()])
    records = RunRecords(tmp_path, cfg, command="test")
    try:
        code = run_trials(cfg, records, iter([(spec, seed)]), trials_each=1)
    finally:
        records.close()
    summary = json.loads((tmp_path / "summary.json").read_text())
    summary["code"] = code
    return summary


def test_a_full_handover_is_delivered(tmp_path: Path) -> None:
    s = run_one(tmp_path, TrialSpec("small_white_cup", False, 2, "hold"))
    t = s["trials"][0]
    assert t["outcome"] == "delivered", t["failure"]
    assert s["code"] == ExitCode.OK
    assert t["scores"]["G"] == 1.0 and t["scores"]["D"] == 1.0
    assert t["hand_contacts"] == 0
    assert t["d_mm"] is not None and t["d_mm"] < 100
    assert 0 < t["t_s"] < 15


def test_nobody_comes_so_the_trial_aborts_after_10_s(tmp_path: Path) -> None:
    s = run_one(tmp_path, TrialSpec("red_cup", False, 1, "never"))
    t = s["trials"][0]
    assert t["outcome"] == "aborted" and "no hand-object pair" in t["failure"] and "10 s" in t["failure"]
    # The 10 s count from the trial's start, which is a moment before the state machine enters
    # waiting_for_object (a few ms, more on a loaded machine): idle + waiting is what the rule measures.
    assert t["phases_s"]["idle"] + t["phases_s"]["waiting_for_object"] >= 10.0
    assert t["hand_contacts"] == 0


def test_a_withdrawn_object_makes_the_arm_back_off_and_home(tmp_path: Path) -> None:
    s = run_one(tmp_path, TrialSpec("beer_cup", False, 2, "withdraw"))
    t = s["trials"][0]
    assert t["outcome"] == "aborted" and "withdrawn" in t["failure"]
    assert t["hand_contacts"] == 0 and t["scores"]["G"] == 0.0
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    path = [e["dst"] for e in events if e["kind"] == "transition"]
    assert path[-3:] == ["aborted", "homing", "done"]


def test_a_filled_container_is_delivered_upright(tmp_path: Path) -> None:
    s = run_one(tmp_path, TrialSpec("small_white_cup", True, 2, "hold"), seed=3)
    t = s["trials"][0]
    assert t["outcome"] == "delivered", t["failure"]
    assert t["filled"] and t["scores"]["mu"] is not None and t["scores"]["mu"] > 0.9  # upright: content kept
