"""Rebuild a run folder's ``summary.json`` from its ``events.jsonl`` (``handover report RUN_DIR``).

``events.jsonl`` is flushed line by line, so after a SIGKILL or a power cut it is whole up to the
last line (which may be cut short, and is skipped). Each finished trial left a ``trial_record``
event with its summary entry; a trial that started but left none was cut off by the kill and is
recorded as ``aborted`` with that reason; the end of a run that finished left its extra summary
fields in ``run_finished``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import fields
from pathlib import Path
from typing import Any

from core.errors import InputError
from handover.records import TrialRecord, summary_body, write_summary_file
from handover.scores import score_trial

log = logging.getLogger(__name__)

KILLED = "the run ended without finishing its records (killed, or the machine stopped)"


def read_events(run_dir: Path) -> list[dict[str, Any]]:
    """Every whole line of ``events.jsonl``. Raises ``InputError`` when there is none to read."""
    path = run_dir / "events.jsonl"
    if not run_dir.is_dir():
        raise InputError(f"{run_dir} is not a run folder (no such folder)")
    if not path.is_file():
        raise InputError(f"{run_dir} is not a run folder: it has no events.jsonl")
    events: list[dict[str, Any]] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for n, line in enumerate(fh, 1):
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                log.warning("%s line %d is cut short or corrupt; skipped", path, n)
                continue
            if isinstance(event, dict) and "kind" in event:
                events.append(event)
    if not events or events[0].get("kind") != "run_started":
        raise InputError(f"{path} does not start with a run_started event: not a run's event log")
    return events


def _record(data: dict[str, Any]) -> TrialRecord:
    names = {f.name for f in fields(TrialRecord)}
    return TrialRecord(**{k: v for k, v in data.items() if k in names})


def _cut_off_trial(started: dict[str, Any], events: list[dict[str, Any]]) -> TrialRecord:
    """A trial that started but has no record: aborted by the kill, scored by what the events show."""
    t0 = started["t_s"]
    grasped = any(e["kind"] == "gripper_result" and e.get("command") == "grasp" and e.get("object")
                  for e in events if e["t_s"] >= t0)
    filled = bool(started.get("filled", False))
    return TrialRecord(trial=int(started.get("trial", 0)), object=str(started.get("object", "")), filled=filled,
                       location=started.get("location"), style=str(started.get("style", "")),
                       seed=int(started.get("seed", 0) or 0), outcome="aborted", failure=KILLED,
                       scores=score_trial(grasped=grasped, delivered=False, t_s=None, d_mm=None,
                                          filled=filled).as_dict())


def rebuild_summary(run_dir: Path) -> dict[str, Any]:
    """Write ``summary.json`` from ``events.jsonl`` and return it. Raises ``InputError``."""
    events = read_events(run_dir)
    first = events[0]
    trials: dict[int, TrialRecord] = {}
    started: dict[int, dict[str, Any]] = {}
    extra: dict[str, Any] = {}
    stop_reason = ""
    finished = False
    for e in events:
        kind = e["kind"]
        if kind == "trial_started":
            started[int(e.get("trial", len(started)))] = e
        elif kind == "trial_record" and isinstance(e.get("record"), dict):
            rec = _record(e["record"])
            trials[rec.trial] = rec
        elif kind in ("stop_requested", "run_failed") and not stop_reason:
            stop_reason = str(e.get("reason", ""))
        elif kind == "run_finished":
            finished = True
            extra = dict(e.get("extra") or {})
    for index, e in started.items():
        if index not in trials:
            trials[index] = _cut_off_trial(e, events)
    if not finished:
        extra["stopped_by"] = f"{stop_reason}; then {KILLED}" if stop_reason else KILLED
    elif not extra.get("stopped_by"):
        extra["stopped_by"] = stop_reason
    extra["rebuilt_from"] = "events.jsonl"
    ordered = [trials[i] for i in sorted(trials)]
    body = summary_body(str(first.get("command", "")), str(first.get("started_utc", "")), ordered, extra)
    write_summary_file(run_dir, body)
    log.info("rebuilt %s from events.jsonl: %d trials", run_dir / "summary.json", len(ordered))
    return body


def ensure_summary(run_dir: Path) -> str:
    """Keep a whole ``summary.json`` (the run finished its records), else rebuild it from the
    events. Returns what was done, in a sentence. Raises ``InputError`` for a folder with no run."""
    events = read_events(run_dir)
    finished = any(e["kind"] == "run_finished" for e in events)
    try:
        json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
        readable = True
    except (OSError, ValueError):
        readable = False
    if finished and readable:
        return "summary.json is whole (the run finished its records); kept"
    rebuild_summary(run_dir)
    why = "it was missing or unreadable" if finished else "the run did not finish its records"
    return f"summary.json rebuilt from events.jsonl ({why})"


def finish_interrupted(run_dir: Path, reason: str) -> None:
    """Close the records of a run whose process was interrupted while it opened them (a signal
    inside ``RunRecords``' constructor): the stop and the end are appended to ``events.jsonl`` and
    ``summary.json`` is written from it. Does nothing when the run finished its records."""
    events = read_events(run_dir)
    if any(e["kind"] == "run_finished" for e in events):
        return
    t_s = max(float(e.get("t_s", 0.0)) for e in events)
    with open(run_dir / "events.jsonl", "a", encoding="utf-8") as fh:
        for kind, data in (("stop_requested", {"reason": reason}), ("run_finished", {"extra": {"stopped_by": reason}})):
            fh.write(json.dumps({"t_s": t_s, "kind": kind, **data}, separators=(",", ":")) + "\n")
    body = rebuild_summary(run_dir)
    body.pop("rebuilt_from", None)
    write_summary_file(run_dir, body)
