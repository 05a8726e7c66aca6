"""The rerun live view against the real rerun SDK (the ``viz`` extra, which ``make test`` installs):
a short scripted run writes an .rrd with ``--viz-save`` and the SDK reads it back; the messages for
a missing or unsupported rerun are tested by hiding the module, not by hoping it is absent."""

from __future__ import annotations

import subprocess
import sys
import types
import warnings
from collections import defaultdict
from pathlib import Path

import pytest

from core.errors import NotAvailableError

ROOT = Path(__file__).resolve().parent.parent
rr = pytest.importorskip("rerun", reason="the viz extra is part of make test: pip install -e '.[viz]'")


def _read_rrd(path: Path) -> tuple[dict[str, int], dict[str, set[int]]]:
    """Rows per entity path and the ``capture`` times (ns) each entity was logged at."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    rows: dict[str, int] = defaultdict(int)
    times: dict[str, set[int]] = defaultdict(set)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a file without its footer (not closed) warns as truncated
        reader = RrdReader(path)
    assert [s.application_id for s in reader.recordings()] == ["handover"]
    for chunk in reader.stream():
        rows[chunk.entity_path] += chunk.num_rows
        if "capture" in chunk.timeline_names:
            times[chunk.entity_path].update(chunk.to_record_batch().column("capture").cast(pa.int64()).to_pylist())
    return rows, times


def test_viz_save_writes_an_rrd_the_sdk_reads_back(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from handover.cli import main
    from perception.viz import LiveView

    logged: list[float] = []
    real_log_frame = LiveView.log_frame

    def counting(self: LiveView, frame, obs=None) -> None:  # the real method, counted
        logged.append(frame.t_s)
        real_log_frame(self, frame, obs)

    monkeypatch.setattr(LiveView, "log_frame", counting)
    rrd = tmp_path / "view.rrd"
    rc = main(["run", "--set", "cameras.type=scripted", "--set", "perception.type=scripted", "--set", "run.trials=1",
               "--viz-save", str(rrd), "--out", str(tmp_path / "run")])
    assert rc == 0
    assert rrd.stat().st_size > 10_000 and len(logged) >= 20
    rows, times = _read_rrd(rrd)
    for entity in ("/world/left", "/world/left/image", "/world/right/image", "/world/tcp", "/world/grasp"):
        assert entity in rows, f"{entity} missing from {sorted(rows)}"
    expected_ns = {round(t * 1e9) for t in logged}
    for entity in ("/world/left/image", "/world/right/image", "/world/tcp"):
        assert len(times[entity]) == len(expected_ns)  # one capture time per frame the run processed
        assert max(abs(a - b) for a, b in zip(sorted(times[entity]), sorted(expected_ns))) <= 1
    # Each camera image entity holds the pinhole and the image of every frame (two rows a frame).
    assert rows["/world/left/image"] >= 2 * len(logged)


def test_missing_rerun_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now raises ImportError
    from perception.viz import LiveView

    with pytest.raises(NotAvailableError, match=r"--viz needs the rerun viewer, which is not installed: pip install -e"):
        LiveView(save="never.rrd")


def test_an_unsupported_rerun_version_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    old = types.ModuleType("rerun")
    old.__version__ = "0.22.1"  # type: ignore[attr-defined]  # still has set_time_seconds, not TransformAxes3D
    monkeypatch.setitem(sys.modules, "rerun", old)
    from perception.viz import LiveView

    with pytest.raises(NotAvailableError, match=r"needs rerun-sdk 0.46, found 0.22.1"):
        LiveView(save="never.rrd")


def test_run_viz_without_rerun_is_exit_2_with_the_install_line(tmp_path: Path) -> None:
    code = ("import sys; sys.modules['rerun'] = None; from handover.cli import main; "
            f"sys.exit(main(['run', '--viz', '--set', 'cameras.type=scripted', '--set', 'perception.type=scripted', "
            f"'--out', {str(tmp_path / 'run')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "--viz needs the rerun viewer" in r.stderr and 'pip install -e ".[viz]"' in r.stderr
    assert "Traceback" not in r.stderr
