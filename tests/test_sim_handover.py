"""Closed-loop handovers in the MuJoCo cell, through the real runtime (the issue's four cases)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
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
    summary["folder"] = tmp_path
    return summary


# A trial the machine could not run in real time is run again, at most this many times in all.
ATTEMPTS_ON_A_SLOW_MACHINE = 3


def run_expecting(tmp_path: Path, spec: TrialSpec, ok: Callable[[dict], bool], seed: int = 0) -> dict:
    """``run_one`` for a trial whose record should satisfy ``ok``: a trial that did not, in a run
    whose own figures say the machine could not keep the cell in real time
    (``simrun.degraded_reasons``: the physics fell behind the wall clock, control cycles overran,
    frames past ``task.target_max_age_s``), is run again in a fresh folder. On such a machine the
    arm holds on stale perception, as it must: a loaded CI machine held a cup trial so for its
    whole 15 s. A trial that fails on a machine that kept up, or on every attempt, fails the
    test; the attempts' reasons are in the last summary's ``slow_attempts``."""
    slow: list[str] = []
    for attempt in range(ATTEMPTS_ON_A_SLOW_MACHINE):
        s = run_one(tmp_path / f"attempt_{attempt}", spec, seed)
        degraded = [r for c in s["configurations"] for r in c["degraded"]]
        t = s["trials"][0]
        if ok(t) or not degraded:
            break
        slow.append(f"attempt {attempt}: {t['outcome']} (t_s {t['t_s']}) {t['failure']} ({'; '.join(degraded)})")
    s["slow_attempts"] = slow
    return s


def delivered_within(t_max_s: float) -> Callable[[dict], bool]:
    return lambda t: t["outcome"] == "delivered" and t["t_s"] < t_max_s


def test_a_full_handover_is_delivered(tmp_path: Path) -> None:
    s = run_expecting(tmp_path, TrialSpec("small_white_cup", False, 2, "hold"), delivered_within(15.0))
    t = s["trials"][0]
    assert t["outcome"] == "delivered", (t["failure"], s["slow_attempts"])
    assert s["code"] == ExitCode.OK
    assert t["scores"]["G"] == 1.0 and t["scores"]["D"] == 1.0
    assert t["hand_contacts"] == 0
    assert t["d_mm"] is not None and t["d_mm"] < 100
    assert 0 < t["t_s"] < 15, s["slow_attempts"]


def test_nobody_comes_so_the_trial_aborts_after_10_s(tmp_path: Path) -> None:
    s = run_one(tmp_path, TrialSpec("red_cup", False, 1, "never"))
    t = s["trials"][0]
    assert t["outcome"] == "aborted" and "no hand-object pair" in t["failure"] and "10 s" in t["failure"]
    # The 10 s count from the trial's start, which is a moment before the state machine enters
    # waiting_for_object (a few ms, more on a loaded machine): idle + waiting is what the rule measures.
    assert t["phases_s"]["idle"] + t["phases_s"]["waiting_for_object"] >= 10.0
    assert t["hand_contacts"] == 0


def test_a_withdrawn_object_makes_the_arm_back_off_and_home(tmp_path: Path) -> None:
    s = run_expecting(tmp_path, TrialSpec("beer_cup", False, 2, "withdraw"),
                      lambda t: t["outcome"] == "aborted" and "withdrawn" in t["failure"])
    t = s["trials"][0]
    assert t["outcome"] == "aborted" and "withdrawn" in t["failure"], (t["failure"], s["slow_attempts"])
    assert t["hand_contacts"] == 0 and t["scores"]["G"] == 0.0
    events = [json.loads(x) for x in (s["folder"] / "events.jsonl").read_text().splitlines()]
    path = [e["dst"] for e in events if e["kind"] == "transition"]
    assert path[-3:] == ["aborted", "homing", "done"]


def test_a_filled_container_is_delivered_upright(tmp_path: Path) -> None:
    s = run_expecting(tmp_path, TrialSpec("small_white_cup", True, 2, "hold"), delivered_within(math.inf), seed=3)
    t = s["trials"][0]
    assert t["outcome"] == "delivered", (t["failure"], s["slow_attempts"])
    assert t["filled"] and t["scores"]["mu"] is not None and t["scores"]["mu"] > 0.9  # upright: content kept
