"""Run records: every run writes a folder with its resolved config, events and summary.

``events.jsonl`` is appended and flushed line by line, so a crash or a kill loses nothing already
written; ``summary.json`` is written when the run starts, rewritten atomically after every trial and
once more at the end. Each trial's summary entry is also an event (``trial_record``) and the end of
the run carries the rest of the summary (``run_finished``), so ``handover report RUN_DIR`` can
rebuild ``summary.json`` from ``events.jsonl`` after a kill (``handover.rebuild``).

A run folder holds one run: ``RunRecords`` refuses a folder that already holds one.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from handover.config import HandoverConfig, dump_config
from core.errors import InputError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
# Files that mark a folder as holding a run already.
RUN_FILES = ("events.jsonl", "summary.json")


def default_run_dir(root: str | Path) -> Path:
    """``<root>/<UTC time>/``, made unique if two runs start in the same second."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = Path(root) / stamp
    out, n = base, 1
    while out.exists():
        out = base.with_name(f"{stamp}-{n}")
        n += 1
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return round(v, 6) if np.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "value") and hasattr(value, "name"):  # enums
        return value.value
    return value


@dataclass
class TrialRecord:
    """One trial of the summary (names as in the README's summary.json schema)."""

    trial: int
    object: str = ""
    filled: bool = False
    location: int | None = None
    style: str = ""
    seed: int = 0
    outcome: str = "failed"  # delivered | dropped | aborted | failed
    failure: str = ""
    t_s: float | None = None  # robot starts moving towards the object -> object released at delivery
    d_mm: float | None = None
    scores: dict[str, float | None] = field(default_factory=dict)
    hand_contacts: int | None = None
    min_hand_clearance_m: float | None = None
    phases_s: dict[str, float] = field(default_factory=dict)
    grasp_attempts: int = 0
    reconstruction_object_cd_cm2_p50: float | None = None  # sim: vs the true object surface (sim.recon_truth)

    def as_dict(self) -> dict[str, Any]:
        return _jsonable(self.__dict__)


class RunRecords:
    """The run folder. Thread-safe: the event loop, the worker and the control side may all log."""

    def __init__(self, out_dir: Path, cfg: HandoverConfig, *, command: str, clock_s: Any = time.monotonic) -> None:
        self.out_dir = out_dir
        self._clock = clock_s
        self._t0 = clock_s()
        self._lock = threading.Lock()
        self.command = command
        self.trials: list[TrialRecord] = []
        self.extra: dict[str, Any] = {}
        held = [name for name in RUN_FILES if (out_dir / name).exists()]
        if held:
            raise InputError(f"{out_dir} already holds a run ({', '.join(held)}); choose a new run folder, so that "
                             "two runs never mix")
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "config.yaml").write_text(dump_config(cfg), encoding="utf-8")
            self._events = open(out_dir / "events.jsonl", "x", encoding="utf-8", buffering=1)  # noqa: SIM115
        except FileExistsError:
            raise InputError(f"{out_dir} already holds a run (events.jsonl); choose a new run folder") from None
        except OSError as exc:
            raise OSError(f"cannot write the run folder {out_dir}: {exc.strerror or exc}") from None
        self._started_utc = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self.event("run_started", command=command, started_utc=self._started_utc)
        self.write_summary()  # a valid summary.json from the start, whatever ends the run

    def event(self, kind: str, **data: Any) -> None:
        """Append one event line: ``{"t_s": seconds since the run started, "kind": ..., ...}``."""
        if "t_s" in data or "kind" in data:
            raise ValueError(f"event {kind!r}: 't_s' and 'kind' are the record's own fields")
        line = {"t_s": round(self._clock() - self._t0, 4), "kind": kind}
        line.update(_jsonable(data))
        text = json.dumps(line, separators=(",", ":"))
        with self._lock:
            if not self._events.closed:
                self._events.write(text + "\n")

    def add_trial(self, trial: TrialRecord) -> None:
        with self._lock:
            self.trials.append(trial)
        self.event("trial_record", record=trial.as_dict())
        self.write_summary()

    def fail(self, reason: str) -> None:
        """The run ends on an error: its sentence goes into run.log, events.jsonl and stopped_by."""
        log.error("%s", reason)
        self.event("run_failed", reason=reason)
        with self._lock:
            if not self.extra.get("stopped_by"):
                self.extra["stopped_by"] = reason

    def aggregate(self) -> dict[str, Any]:
        return aggregate(self.trials)

    def write_summary(self) -> None:
        """Rewrite summary.json atomically (write a temporary file, then rename)."""
        with self._lock:
            body = summary_body(self.command, self._started_utc, self.trials, self.extra)
            write_summary_file(self.out_dir, body)

    def close(self) -> None:
        """Write the final summary and close the event log. Idempotent; never raises."""
        try:
            with self._lock:
                extra = _jsonable(self.extra)
            self.event("run_finished", extra=extra)
            self.write_summary()
        except OSError as exc:
            log.error("could not write the run summary in %s: %s", self.out_dir, exc)
        finally:
            with self._lock:
                if not self._events.closed:
                    self._events.close()


def summary_body(command: str, started_utc: str, trials: list[TrialRecord], extra: dict[str, Any]) -> dict[str, Any]:
    """summary.json's content (the README's schema)."""
    body: dict[str, Any] = {"schema": SCHEMA_VERSION, "command": command, "started_utc": started_utc,
                            "trials": [t.as_dict() for t in trials], "aggregate": _jsonable(aggregate(trials)),
                            "stopped_by": ""}
    body.update(_jsonable(extra))
    return body


def write_summary_file(out_dir: Path, body: dict[str, Any]) -> None:
    """Write summary.json atomically (a temporary file, then a rename)."""
    tmp = out_dir / "summary.json.tmp"
    tmp.write_text(json.dumps(body, indent=2), encoding="utf-8")
    os.replace(tmp, out_dir / "summary.json")


def aggregate(trials: list[TrialRecord]) -> dict[str, Any]:
    """The summary's aggregate over ``trials``."""
    n = len(trials)

    def mean(key: str) -> float | None:
        vals = [t.scores.get(key) for t in trials if t.scores.get(key) is not None]
        return float(np.mean(vals)) if vals else None

    times = [t.t_s for t in trials if t.outcome == "delivered" and t.t_s is not None]
    contacts = [t.hand_contacts for t in trials if t.hand_contacts is not None]
    return {
        "G": mean("G"),
        "D": mean("D"),
        "delta": mean("delta"),
        "gamma": mean("gamma"),
        "gamma_5s": mean("gamma_5s"),
        "mu": mean("mu"),
        "median_t_s": float(np.median(times)) if times else None,
        "hand_contacts": int(sum(contacts)) if contacts else None,
        "trials": n,
    }
