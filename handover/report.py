"""Reports of a run folder: ``report.md`` (tables like the paper's Table I) and PNG plots.

Reads only what the run wrote (``summary.json``, ``events.jsonl``), so a report can be made again
from any run folder. Plots use matplotlib's non-interactive Agg backend.
"""

from __future__ import annotations

import json
import logging
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from handover.fsm_table import SET_DOWN_STATES

log = logging.getLogger(__name__)

SCORE_KEYS = ("G", "D", "delta", "gamma", "gamma_5s", "mu")
# The phases of a handover, robot start to release: they add up to the trial's t_s.
HANDOVER_PHASES = ("approaching", "standoff", "grasping", "retracting", "delivering")
# The time budget's "delivering" is the whole set-down: the carry and the set-down's own states
# (lowering, unloading, releasing), each kept apart in a trial's phases_s.
BUDGET_PARTS: dict[str, tuple[str, ...]] = {"delivering": tuple(s.value for s in SET_DOWN_STATES)}
STATE_ORDER = ["idle", "waiting_for_object", "approaching", "standoff", "grasping", "retracting", "delivering",
               "lowering", "unloading", "releasing", "homing", "aborted", "stopped", "done"]


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def group_rows(trials: list[dict[str, Any]], key: Any) -> list[tuple[Any, dict[str, Any]]]:
    """Aggregate trials grouped by ``key(trial)``: mean scores, median time, contacts, failures."""
    groups: dict[Any, list[dict[str, Any]]] = defaultdict(list)
    for t in trials:
        groups[key(t)].append(t)
    rows = []
    for k in sorted(groups, key=lambda x: str(x)):
        ts = groups[k]
        times = [t["t_s"] for t in ts if t.get("outcome") == "delivered" and t.get("t_s") is not None]
        contacts = [t["hand_contacts"] for t in ts if t.get("hand_contacts") is not None]
        failures: dict[str, int] = defaultdict(int)
        for t in ts:
            if t.get("outcome") != "delivered":
                failures[(t.get("failure") or t.get("outcome") or "?").split(":")[0][:60]] += 1
        clear = [t["min_hand_clearance_m"] for t in ts if t.get("min_hand_clearance_m") is not None]
        row = {key_: _mean([(t.get("scores") or {}).get(key_) for t in ts]) for key_ in SCORE_KEYS}
        row.update(trials=len(ts), median_t_s=float(np.median(times)) if times else None,
                   hand_contacts=int(sum(contacts)) if contacts else None,
                   min_clearance_m=float(min(clear)) if clear else None,
                   failures=", ".join(f"{n}x {f}" for f, n in sorted(failures.items(), key=lambda x: -x[1])))
        rows.append((k, row))
    return rows


def _phase_s(phases_s: dict[str, float], phase: str) -> float:
    """The time (s) a trial spent in a phase of the budget (the sum of its states)."""
    return float(sum(float(phases_s.get(part, 0.0)) for part in BUDGET_PARTS.get(phase, (phase,))))


def phase_budget(trials: list[dict[str, Any]]) -> list[tuple[str, dict[str, tuple[float, float]]]]:
    """Per object (and "all"), the median and p90 (s) of each handover phase and of the whole
    handover, over the delivered trials that recorded their phases."""
    done = [t for t in trials if t.get("outcome") == "delivered" and t.get("phases_s") and t.get("t_s") is not None]
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for t in done:
        groups[t.get("object") or "-"].append(t)
    out = []
    for name, ts in [*sorted(groups.items()), ("all", done)]:
        if not ts:
            continue
        row = {}
        for ph in (*HANDOVER_PHASES, "t_s"):
            vals = [float(t["t_s"]) if ph == "t_s" else _phase_s(t["phases_s"], ph) for t in ts]
            row[ph] = (float(np.median(vals)), float(np.percentile(vals, 90)))
        out.append((name, row))
    return out


def _budget_lines(trials: list[dict[str, Any]]) -> list[str]:
    budget = phase_budget(trials)
    if not budget:
        return []
    head = "| object | " + " | ".join(HANDOVER_PHASES) + " | handover t |"
    lines = ["## Time budget (delivered trials; median / p90, s)", "",
             "Robot start to release, phase by phase; the slowest phase of each row is in bold.", "",
             head, "|" + "---|" * (head.count("|") - 1)]
    for name, row in budget:
        slowest = max(HANDOVER_PHASES, key=lambda ph: row[ph][0])
        cells = [f"**{row[ph][0]:.2f}** / {row[ph][1]:.2f}" if ph == slowest else f"{row[ph][0]:.2f} / {row[ph][1]:.2f}"
                 for ph in HANDOVER_PHASES]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {row['t_s'][0]:.2f} / {row['t_s'][1]:.2f} |")
    return lines + [""]


def _table(rows: list[tuple[Any, dict[str, Any]]], first: str) -> list[str]:
    head = f"| {first} | trials | G | D | delta | gamma | gamma_5s | mu | median t (s) | hand contacts | min clearance (mm) | failures |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for k, r in rows:
        clear = None if r["min_clearance_m"] is None else r["min_clearance_m"] * 1000.0
        lines.append(
            f"| {k} | {r['trials']} | {_fmt(r['G'])} | {_fmt(r['D'])} | {_fmt(r['delta'])} | {_fmt(r['gamma'])} | "
            f"{_fmt(r['gamma_5s'])} | {_fmt(r['mu'])} | {_fmt(r['median_t_s'])} | {_fmt(r['hand_contacts'])} | "
            f"{_fmt(clear, 0)} | {r['failures'] or '-'} |")
    return lines


def write_report(run_dir: Path, *, title: str = "Handover report") -> Path:
    """Write ``report.md`` into ``run_dir`` from its summary; returns its path."""
    summary = json.loads((run_dir / "summary.json").read_text())
    trials = summary.get("trials", [])
    agg = summary.get("aggregate", {})
    lines = [f"# {title}", "", f"Command: `{summary.get('command', '')}`, started {summary.get('started_utc', '')}, "
             f"{len(trials)} trials.", ""]
    lines += ["## Overall", "", "| G | D | delta | gamma | gamma_5s | mu | median t (s) | hand contacts |",
              "|---|---|---|---|---|---|---|---|",
              f"| {_fmt(agg.get('G'))} | {_fmt(agg.get('D'))} | {_fmt(agg.get('delta'))} | {_fmt(agg.get('gamma'))} | "
              f"{_fmt(agg.get('gamma_5s'))} | {_fmt(agg.get('mu'))} | {_fmt(agg.get('median_t_s'))} | "
              f"{_fmt(agg.get('hand_contacts'))} |", ""]
    lines += ["## Per object", ""]
    lines += _table(group_rows(trials, lambda t: t.get("object") or "-"), "object")
    lines += [""]
    objects = sorted({t.get("object") or "-" for t in trials})
    for obj in objects:
        sub = [t for t in trials if (t.get("object") or "-") == obj]
        lines += [f"### {obj}", ""]
        lines += _table(group_rows(sub, lambda t: f"{'filled' if t.get('filled') else 'empty'}, location "
                                                  f"{t.get('location') if t.get('location') is not None else '-'}, "
                                                  f"{t.get('style') or '-'}"), "configuration")
        lines += [""]
    lines += _budget_lines(trials)
    lines += _runtime_lines(summary.get("runtime"))
    plots = [p.name for p in sorted(run_dir.glob("*.png"))]
    if plots:
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _runtime_lines(rt: dict[str, Any] | None) -> list[str]:
    """The machine's side of the run (simulated runs): did the cell keep to real time."""
    if not rt:
        return []

    def spread(key: str, digits: int = 2) -> str:
        v = rt.get(key) or {}
        return f"{_fmt(v.get('median'), digits)} / {_fmt(v.get('worst'), digits)}" if v else "-"

    return ["## Runtime (median / worst configuration)", "",
            "| load avg (1 min) | sim real-time factor | physics speed-up | perception p95 (ms) | "
            "control period p99 (ms) | control overruns | stereo / camera frames |",
            "|---|---|---|---|---|---|---|",
            f"| {spread('load_avg_1min')} | {spread('sim_realtime_factor')} | {spread('sim_physics_speedup')} | "
            f"{spread('perception_latency_p95_ms', 0)} | {spread('control_period_p99_ms', 1)} | "
            f"{rt.get('control_overruns', '-')} of {rt.get('control_cycles', '-')} | "
            f"{rt.get('stereo_frames', '-')} / {rt.get('camera_frames', '-')} |", "",
            f"Configurations the machine degraded (the physics below real time, frames older than the "
            f"state machine acts on, control overruns): {rt.get('degraded_configurations', 0)} of "
            f"{rt.get('configurations', 0)}; each one's reasons are in `summary.json` (`configurations[].degraded`).",
            ""]


def _events(run_dir: Path) -> list[dict[str, Any]]:
    out = []
    with open(run_dir / "events.jsonl", encoding="utf-8") as fh:
        for line in fh:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by a kill: the rest is still good
                continue
    return out


def _plot_budget(run_dir: Path, trials: list[dict[str, Any]]) -> Path | None:
    """``phases.png``: each object's median phase times, stacked, robot start to release."""
    import matplotlib.pyplot as plt

    budget = phase_budget(trials)
    if not budget:
        return None
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(budget) + 3), 3.8))
    x = np.arange(len(budget))
    bottom = np.zeros(len(budget))
    for ph in HANDOVER_PHASES:
        vals = np.array([row[ph][0] for _, row in budget])
        ax.bar(x, vals, 0.7, bottom=bottom, label=ph)
        bottom += vals
    ax.set_xticks(x, [name for name, _ in budget], rotation=20, ha="right")
    ax.set_ylabel("median time (s)")
    ax.set_title("Time budget per object (delivered trials)")
    ax.legend(fontsize=7, ncol=len(HANDOVER_PHASES), loc="upper center", bbox_to_anchor=(0.5, -0.25))
    fig.tight_layout()
    p = run_dir / "phases.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p


def write_plots(run_dir: Path, *, timeline_trial: int = 0) -> list[Path]:
    """``scores.png`` (mean scores per object), ``phases.png`` (the time budget per object) and
    ``timeline.png`` (states and TCP speed of one trial)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = json.loads((run_dir / "summary.json").read_text())
    trials = summary.get("trials", [])
    written: list[Path] = []
    rows = group_rows(trials, lambda t: t.get("object") or "-")
    if rows:
        fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(rows) + 2), 3.5))
        keys = ["G", "D", "delta", "gamma"]
        width = 0.8 / len(keys)
        x = np.arange(len(rows))
        for i, k in enumerate(keys):
            ax.bar(x + i * width, [r[k] or 0.0 for _, r in rows], width, label=k)
        ax.set_xticks(x + width * (len(keys) - 1) / 2, [str(k) for k, _ in rows], rotation=20, ha="right")
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("score")
        ax.legend(ncol=len(keys), fontsize=8)
        ax.set_title("Scores per object")
        fig.tight_layout()
        p = run_dir / "scores.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    budget_png = _plot_budget(run_dir, trials)
    if budget_png is not None:
        written.append(budget_png)
    events = _events(run_dir)
    starts = [e["t_s"] for e in events if e["kind"] == "trial_started" and e.get("trial") == timeline_trial]
    if starts:
        t0 = starts[0]
        ends = [e["t_s"] for e in events if e["kind"] in ("trial_finished", "trial_interrupted") and e["t_s"] >= t0]
        t1 = ends[0] if ends else events[-1]["t_s"]
        arm = [e for e in events if e["kind"] == "arm" and t0 <= e["t_s"] <= t1]
        trans = [e for e in events if e["kind"] == "transition" and t0 <= e["t_s"] <= t1]
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
        spans = [(e["t_s"] - t0, e["dst"]) for e in trans]
        for (ta, st), (tb, _) in zip(spans, spans[1:] + [(t1 - t0, "")]):
            y = STATE_ORDER.index(st) if st in STATE_ORDER else -1
            ax1.plot([ta, tb], [y, y], lw=6, solid_capstyle="butt")
        ax1.set_yticks(range(len(STATE_ORDER)), STATE_ORDER, fontsize=7)
        ax1.set_title(f"Trial {timeline_trial}: states and TCP speed")
        if arm:
            ax2.plot([e["t_s"] - t0 for e in arm], [e.get("speed_mps", 0.0) for e in arm])
        ax2.set_xlabel("time since trial start (s)")
        ax2.set_ylabel("TCP speed (m/s)")
        fig.tight_layout()
        p = run_dir / "timeline.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    return written
