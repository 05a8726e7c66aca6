"""The figures that show why a simulated run was degraded: the world's real-time factor, and the
per-configuration simulator, perception, control and camera figures in summary.json."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from handover.config import HandoverConfig
from handover.records import RunRecords
from handover.cell import TrialSpec
from handover.simrun import _record_runtime_figures
from tests.sim.conftest import make_world


def test_a_world_starved_of_cpu_reports_a_real_time_factor_below_one() -> None:
    w = make_world()
    w.start()
    try:
        time.sleep(0.3)
        with w.lock:  # the world thread cannot step: as on a machine with no core to spare
            time.sleep(0.6)
        time.sleep(0.3)
        st = w.realtime_stats()
    finally:
        w.stop()
    assert st["skipped_s"] > 0.3 and st["lag_events"] >= 1
    # Sim seconds per wall second: about 0.6 s of the 1.2 s were lost.
    assert st["realtime_factor"] == pytest.approx((1.2 - st["skipped_s"]) / 1.2, abs=0.12)
    assert st["realtime_factor"] < 0.8
    assert st["physics_speedup"] > 0.0 and st["wall_s"] >= 1.2


def test_each_configuration_keeps_its_figures_and_the_summary_shows_the_worst(tmp_path: Path) -> None:
    records = RunRecords(tmp_path, HandoverConfig(), command="test")
    for i, (rtf, p95, p99) in enumerate([(0.99, 40.0, 9.0), (0.62, 350.0, 31.0)]):
        # What Runtime.run leaves in the records after each configuration.
        records.extra.update(
            sim={"realtime_factor": rtf, "physics_speedup": 2.0, "skipped_s": 0.1 * i},
            perception={"frames": 50, "latency_p50_ms": p95 / 2, "latency_p95_ms": p95},
            control={"cycles": 1000, "overruns": 3 * i, "period_p99_ms": p99, "period_max_ms": 2 * p99},
            cameras={"stereo_frames": 60, "unmatched_frames": i, "frames_per_camera": {"left": 61, "right": 61},
                     "sync_problem": ""})
        _record_runtime_figures(records, TrialSpec("red_cup", False, 1, "hold"), [i])
    records.close()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [c["trials"] for c in summary["configurations"]] == [[0], [1]]
    assert summary["configurations"][1]["sim"]["realtime_factor"] == 0.62
    rt = summary["runtime"]
    assert rt["sim_realtime_factor"]["worst"] == 0.62 and rt["perception_latency_p95_ms"]["worst"] == 350.0
    assert rt["control_period_p99_ms"]["worst"] == 31.0 and rt["control_overruns"] == 3
    assert rt["stereo_frames"] == 120 and rt["camera_frames"] == 244
    assert rt["load_avg_1min"]["worst"] >= 0.0
    # The second configuration's frames were older than the state machine acts on: degraded, and why.
    assert summary["configurations"][0]["degraded"] == []
    reasons = summary["configurations"][1]["degraded"]
    assert any("0.62 of real time" in r for r in reasons) and any("target_max_age_s" in r for r in reasons)
    assert rt["degraded_configurations"] == 1
