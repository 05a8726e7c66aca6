"""Run folders on every path: interrupted runs exit 1 with a valid summary, a killed run's summary
is rebuilt from its events, two runs never share a folder, and a failed run says why in it."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.errors import ExitCode, InputError
from handover.records import RunRecords
from tests.test_runtime import make_runtime

ROOT = Path(__file__).resolve().parent.parent
SCRIPTED = ["--set", "cameras.type=scripted", "--set", "perception.type=scripted"]


def handover(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "handover", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT)})


def popen(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "handover", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


def events(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]


def test_a_stop_before_the_first_trial_is_exit_1_with_a_summary(tmp_path: Path) -> None:
    """Today a stop while the devices start ends the loop before any trial and returns 0."""
    order: list[str] = []
    rt, arm, records = make_runtime(tmp_path, order)
    arm.start = lambda: time.sleep(0.5)  # type: ignore[method-assign]  # a robot that takes a while to start

    async def main() -> ExitCode:
        run = asyncio.create_task(rt.run())
        await asyncio.sleep(0.1)
        rt.request_stop("signal SIGTERM")
        return await run

    code = asyncio.run(main())
    records.close()
    assert code == ExitCode.TASK_FAILED
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["trials"] == [] and summary["stopped_by"] == "signal SIGTERM"


@pytest.mark.parametrize("when", ["folder", "events", "started"])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_at_any_moment_exits_1_with_a_valid_summary(tmp_path: Path, when: str, sig: int) -> None:
    """As soon as the run folder exists, as soon as events.jsonl does, and once the trial started."""
    out = tmp_path / "run"
    proc = popen("run", "--out", str(out), "--set", "scripted.behaviour=never", *SCRIPTED)
    deadline = time.monotonic() + 60
    ready = {"folder": lambda: out.is_dir(), "events": lambda: (out / "events.jsonl").is_file(),
             "started": lambda: (out / "events.jsonl").is_file() and "trial_started" in (out / "events.jsonl").read_text()}
    while time.monotonic() < deadline and not ready[when]():
        time.sleep(0.005)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr[-2000:]
    assert "Traceback" not in stderr and "interrupted" in stdout + stderr
    if (out / "events.jsonl").is_file():  # the run folder got as far as its records: they are whole
        summary = json.loads((out / "summary.json").read_text())
        assert summary["schema"] == 1 and isinstance(summary["trials"], list)
        assert signal.Signals(sig).name in summary["stopped_by"]
        assert all(t["outcome"] == "aborted" for t in summary["trials"])


def _catches_sigterm(pid: int) -> bool:
    """Whether the process has a SIGTERM handler installed (its SigCgt mask, Linux)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    return False


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc/PID/status (Linux)")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_while_the_modules_load_still_leaves_a_valid_summary(tmp_path: Path, sig: int) -> None:
    """The first instant a handler exists (before the heavy imports and the config): exit 1 and a
    run folder with a valid summary naming the signal. Before, a signal then killed the process
    (exit 143, no folder) or, for SIGINT, printed a traceback."""
    out = tmp_path / "run"
    proc = popen("run", "--out", str(out), *SCRIPTED)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and proc.poll() is None and not _catches_sigterm(proc.pid):
        time.sleep(0.001)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr[-2000:]
    assert "Traceback" not in stderr and "interrupted" in stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials"] == [] and signal.Signals(sig).name in summary["stopped_by"]


def test_report_rebuilds_summary_and_report_after_a_sigkill(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = popen("run", "--out", str(out), "--trials", "3", *SCRIPTED, "--set", "scripted.delay_s=0.1")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        text = (out / "events.jsonl").read_text() if (out / "events.jsonl").is_file() else ""
        if '"trial_record"' in text and text.count('"trial_started"') >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    (out / "summary.json").unlink(missing_ok=True)  # whatever a kill left, the events are the truth
    r = handover("report", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "rebuilt from events.jsonl" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    first, second = summary["trials"][:2]
    assert first["trial"] == 0 and first["outcome"] == "delivered" and first["scores"]["D"] == 1.0
    assert second["trial"] == 1 and second["outcome"] == "aborted" and "killed" in second["failure"]
    assert "killed" in summary["stopped_by"] and summary["aggregate"]["trials"] == len(summary["trials"])
    assert "# Handover report" in (out / "report.md").read_text()


def test_report_on_a_folder_without_events_is_exit_2(tmp_path: Path) -> None:
    r = handover("report", str(tmp_path))
    assert r.returncode == 2 and "no events.jsonl" in r.stderr and "Traceback" not in r.stderr


def test_a_run_folder_is_never_reused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = handover("run", "--out", str(out), *SCRIPTED, "--set", "scripted.delay_s=0.1")
    assert first.returncode == 0, first.stderr[-2000:]
    before = (out / "events.jsonl").read_text()
    again = handover("run", "--out", str(out), *SCRIPTED)
    assert again.returncode == 2 and "is not empty" in again.stderr and "Traceback" not in again.stderr
    assert (out / "events.jsonl").read_text() == before  # nothing appended
    with pytest.raises(InputError, match="already holds a run"):
        RunRecords(out, __import__("handover.config").config.HandoverConfig(), command="again")


def test_a_hardware_error_says_why_in_run_log_events_and_summary(tmp_path: Path) -> None:
    """An unreachable gripper: the sentence printed goes into all three records."""
    out = tmp_path / "run"
    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = handover("run", "--out", str(out), *SCRIPTED, "--set", "gripper.type=robotiq_urcap", "--set",
                 f"gripper.port={port}", "--set", "gripper.connect_timeout_s=0.3")
    assert r.returncode == 3, r.stderr[-2000:]
    sentence = r.stderr.strip().splitlines()[-1].removeprefix("handover: ")
    assert "Cannot reach the Robotiq gripper" in sentence
    assert sentence in (out / "run.log").read_text()
    assert [e for e in events(out) if e["kind"] == "run_failed" and e["reason"] == sentence]
    assert json.loads((out / "summary.json").read_text())["stopped_by"] == sentence


def test_a_bad_recording_says_why_in_the_run_folder(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "recording.yaml").write_text("fps: 30\ncameras: [{name: left, source: nope.mp4}]\n")
    out = tmp_path / "run"
    r = handover("run", "--dry-run", "--recording", str(rec), "--out", str(out))
    assert r.returncode == 2, r.stderr[-2000:]
    sentence = r.stderr.strip().splitlines()[-1].removeprefix("handover: ")
    assert sentence in (out / "run.log").read_text()
    assert json.loads((out / "summary.json").read_text())["stopped_by"] == sentence


def test_a_calibration_error_says_why_in_the_run_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = handover("run", "--out", str(out), *SCRIPTED, "--set",
                 f"cameras.views=[{{name: left, calibration: {tmp_path / 'none.yaml'}}}, {{name: right}}]")
    assert r.returncode == 2, r.stderr[-2000:]
    sentence = r.stderr.strip().splitlines()[-1].removeprefix("handover: ")
    assert "calibration file" in sentence and "does not exist" in sentence
    assert sentence in (out / "run.log").read_text()
    assert [e for e in events(out) if e["kind"] == "run_failed" and e["reason"] == sentence]
    assert json.loads((out / "summary.json").read_text())["stopped_by"] == sentence


def test_a_signal_a_finalizer_swallowed_still_stops_the_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """CPython prints and drops an exception raised in a ``__del__``: a SIGINT that landed in one
    while the cell was built once let the run go on to its 10 s abort. The runtime stops at once."""
    from handover import interrupts

    monkeypatch.setattr(interrupts, "_held", True)  # the module's state comes back after the test
    monkeypatch.setattr(interrupts, "_raised", None)
    monkeypatch.setattr(sys, "unraisablehook", lambda u: swallowed.append(type(u.exc_value).__name__))
    swallowed: list[str] = []
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    class SwallowsASignal:
        def __del__(self) -> None:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(100_000):  # the Python-level handler runs here, inside the finalizer
                pass

    interrupts.install()
    interrupts.deliver()
    try:
        SwallowsASignal()
        # CPython's traceback for it is not printed (it told the user nothing); other errors in a
        # finalizer still reach the hook that was there before.
        assert swallowed == [] and interrupts._raised == "signal SIGINT"

        class Fails:
            def __del__(self) -> None:
                raise RuntimeError("a finalizer's own bug")

        Fails()
        assert swallowed == ["RuntimeError"]
        rt, _, records = make_runtime(tmp_path, [], behaviour="never")
        t0 = time.monotonic()
        code = asyncio.run(rt.run())
        records.close()
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert code == ExitCode.TASK_FAILED and time.monotonic() - t0 < 5.0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stopped_by"] == "signal SIGINT" and summary["trials"] == []


def test_a_signal_in_a_deferred_block_is_raised_after_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """The config dump defers signals: pydantic turned one raised in its discriminator into a
    warning, and the run went on with no word that it was interrupted."""
    from handover import interrupts
    from handover.config import HandoverConfig, dump_config

    monkeypatch.setattr(interrupts, "_held", False)
    monkeypatch.setattr(interrupts, "_pending", None)
    monkeypatch.setattr(interrupts, "_raised", None)
    monkeypatch.setattr(sys, "unraisablehook", sys.unraisablehook)  # install() wraps it: put it back after
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    reached_the_end = False
    try:
        interrupts.install()
        with pytest.raises(interrupts.Interrupted, match="SIGTERM"), interrupts.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(100_000):  # the handler runs here and holds the signal
                pass
            assert "robot:" in dump_config(HandoverConfig())  # nested: still held, nothing raised
            reached_the_end = True
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert reached_the_end and interrupts._held is False
