"""Run records and reports: schema names, atomic summary, events that survive a cut line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handover.config import HandoverConfig
from handover.records import RunRecords, TrialRecord
from handover.report import write_plots, write_report
from handover.scores import efficiency_score, delivery_score, score_trial


def test_scores_follow_the_paper() -> None:
    assert delivery_score(0.0) == 1.0 and delivery_score(250.0) == 0.5 and delivery_score(600.0) == 0.0
    assert efficiency_score(1.0) == 1.0 and efficiency_score(8.0) == pytest.approx(0.5)
    assert efficiency_score(15.0) == 0.0 and efficiency_score(3.0, tau_s=5.0) == pytest.approx(0.5)
    s = score_trial(grasped=True, delivered=False, t_s=4.0, d_mm=10.0, filled=True)
    assert (s.G, s.D, s.delta, s.gamma, s.mu) == (1.0, 0.0, 0.0, 0.0, 0.0)


# Each object's phases (s); the handovers' t_s is 5.0 (the phases of a real trial add up to it).
PHASES = {"red_cup": {"waiting_for_object": 1.0, "approaching": 1.0, "standoff": 0.2, "grasping": 1.3,
                      "retracting": 0.5, "delivering": 2.0, "homing": 3.0},
          "wine_glass": {"approaching": 0.8, "standoff": 0.4, "grasping": 2.4, "retracting": 0.6,
                         "delivering": 0.8}}


def make_run(tmp_path: Path) -> RunRecords:
    rec = RunRecords(tmp_path, HandoverConfig(), command="test")
    for i, (obj, outcome) in enumerate([("red_cup", "delivered"), ("red_cup", "aborted"), ("wine_glass", "delivered")]):
        rec.event("trial_started", trial=i)
        rec.event("transition", src="idle", dst="waiting_for_object", trigger="begin", reason="")
        rec.event("arm", state="approaching", speed_mps=0.3, p_m=[0.4, 0, 0.4], factor=1.0)
        delivered = outcome == "delivered"
        scores = score_trial(grasped=delivered, delivered=delivered, t_s=5.0, d_mm=20.0).as_dict()
        rec.add_trial(TrialRecord(trial=i, object=obj, location=1, style="still", outcome=outcome,
                                  failure="" if delivered else "object withdrawn by 0.20 m", t_s=5.0 if delivered else None,
                                  d_mm=20.0 if delivered else None, scores=scores, hand_contacts=0,
                                  min_hand_clearance_m=0.05,
                                  phases_s=PHASES[obj] if delivered else {"waiting_for_object": 10.0}))
        rec.event("trial_finished", trial=i, outcome=outcome, failure="", handover_t_s=5.0)
    return rec


def test_summary_schema_and_aggregate(tmp_path: Path) -> None:
    rec = make_run(tmp_path)
    rec.close()
    summary = json.loads((tmp_path / "summary.json").read_text())
    t = summary["trials"][0]
    for key in ("object", "filled", "location", "style", "seed", "outcome", "failure", "t_s", "d_mm", "scores",
                "hand_contacts", "min_hand_clearance_m"):
        assert key in t
    assert set(t["scores"]) == {"delta", "gamma", "gamma_5s", "mu", "G", "D"}
    agg = summary["aggregate"]
    assert set(agg) == {"G", "D", "delta", "gamma", "gamma_5s", "mu", "median_t_s", "hand_contacts", "trials"}
    assert agg["trials"] == 3 and agg["D"] == pytest.approx(2 / 3) and agg["median_t_s"] == 5.0
    assert not (tmp_path / "summary.json.tmp").exists()


def test_events_reserve_their_own_fields(tmp_path: Path) -> None:
    rec = RunRecords(tmp_path, HandoverConfig(), command="test")
    with pytest.raises(ValueError, match="own fields"):
        rec.event("x", t_s=1.0)
    rec.close()


def test_report_and_plots_from_a_run_folder(tmp_path: Path) -> None:
    rec = make_run(tmp_path)
    rec.close()
    with open(tmp_path / "events.jsonl", "a") as fh:
        fh.write('{"t_s": 9.9, "kind": "cut')  # a line cut by a kill
    plots = write_plots(tmp_path)
    assert {p.name for p in plots} == {"scores.png", "phases.png", "timeline.png"}
    assert all(p.stat().st_size > 1000 and p.read_bytes()[:4] == b"\x89PNG" for p in plots)
    text = write_report(tmp_path).read_text()
    assert "| red_cup | 2 | 0.50 | 0.50 |" in text and "### wine_glass" in text
    assert "1x object withdrawn by 0.20 m" in text and "![scores.png](scores.png)" in text
    # The time budget: per object the median / p90 of each phase, the slowest in bold.
    assert "| red_cup | 1.00 / 1.00 | 0.20 / 0.20 | 1.30 / 1.30 | 0.50 / 0.50 | **2.00** / 2.00 | 5.00 / 5.00 |" in text
    assert "| wine_glass | 0.80 / 0.80 | 0.40 / 0.40 | **2.40** / 2.40 | 0.60 / 0.60 | 0.80 / 0.80 |" in text
    # "all": the medians of two trials (their mean), the p90 near the larger.
    assert "| all | 0.90 / 0.98 | 0.30 / 0.38 | **1.85** / 2.29 |" in text


def test_the_events_alone_rebuild_the_summary(tmp_path: Path) -> None:
    """Every field of a finished run's summary.json can be rebuilt from events.jsonl."""
    from handover.rebuild import rebuild_summary

    rec = make_run(tmp_path)
    rec.extra.update(stopped_by="signal SIGTERM", cameras={"stereo_frames": 12})
    rec.close()
    written = json.loads((tmp_path / "summary.json").read_text())
    (tmp_path / "summary.json").unlink()
    rebuilt = rebuild_summary(tmp_path)
    assert rebuilt.pop("rebuilt_from") == "events.jsonl"
    # The aggregate is the mean of the recorded (6-decimal) scores: equal to the last decimal.
    assert rebuilt.pop("aggregate") == pytest.approx(written.pop("aggregate"), abs=2e-6)
    assert rebuilt == written
    assert json.loads((tmp_path / "summary.json").read_text())["trials"] == written["trials"]


def test_records_cut_while_opening_are_finished_by_the_interrupt(tmp_path: Path) -> None:
    """A signal inside RunRecords' constructor (events.jsonl open, no summary yet): the records are
    closed with the signal as stopped_by."""
    from handover.rebuild import finish_interrupted

    RunRecords(tmp_path, HandoverConfig(), command="test")
    (tmp_path / "summary.json").unlink()
    finish_interrupted(tmp_path, "signal SIGTERM")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["trials"] == [] and summary["stopped_by"] == "signal SIGTERM" and "rebuilt_from" not in summary
    kinds = [json.loads(x)["kind"] for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert kinds == ["run_started", "stop_requested", "run_finished"]
