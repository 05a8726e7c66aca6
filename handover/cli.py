"""The command line: ``handover run|sim|bench|record|eval-perception|doctor|fsm`` (also ``python -m handover``).

Thin on purpose: parse arguments, load the config, make one call into the library, and turn the
expected failures into one sentence and an exit code (0 done, 1 task failed, 2 bad input,
3 hardware) without a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from handover import interrupts
from core.errors import ConfigError, exit_code_for, ExitCode, InputError
from handover.config import HandoverConfig, default_config_path, load_config
from handover.logs import add_file_log, setup_logging
from handover.records import RunRecords

log = logging.getLogger("handover")


def _config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help=f"config file (default: the simulated cell, {default_config_path()})")
    p.add_argument("--set", metavar="KEY.PATH=VALUE", action="append", default=[], dest="overrides",
                   help="override one config key, e.g. --set robot.host=192.168.1.10 (repeatable)")
    p.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], help="override run.log_level")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="handover", description="Human-to-robot handover from stereo RGB cameras.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("run", help="run handovers on the configured cell (default: the embedded simulated cell)")
    _config_args(p)
    p.add_argument("--dry-run", action="store_true", help="replay a recording; the robot is the kinematic simulator")
    p.add_argument("--recording", metavar="PATH", help="recording folder or RealSense file for --dry-run")
    p.add_argument("--strict", action="store_true", help="a recording frame that cannot be decoded ends the run "
                                                          "(exit 2) instead of being skipped with a warning")
    p.add_argument("--trials", type=int, metavar="N", help="number of handovers (default: run.trials)")
    p.add_argument("--out", metavar="DIR", help="run folder (default: runs/<UTC time>/, never a folder already used)")
    p.add_argument("--viz", action="store_true", help="stream images, masks, clouds, grasps and the arm to the rerun "
                                                       "viewer (the optional extra: pip install -e '.[viz]')")
    p.add_argument("--viz-save", metavar="FILE.rrd", help="write the live view to an .rrd file to open later")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("sim", help="closed-loop handovers in the MuJoCo cell")
    _config_args(p)
    p.add_argument("--object", metavar="NAME", help="small_white_cup, red_cup, beer_cup, wine_glass, tea_box, "
                                                    "cracker_box, screwdriver or bottle (default: sim.object)")
    p.add_argument("--location", type=int, choices=[1, 2, 3], help="handover location (default: from the seed)")
    p.add_argument("--style", choices=["hold", "sway", "never", "withdraw"], help="how the person behaves")
    p.add_argument("--filled", action="store_true", help="the container is filled (rice)")
    p.add_argument("--trials", type=int, metavar="N")
    p.add_argument("--seed", type=int, metavar="S")
    p.add_argument("--out", metavar="DIR")
    p.add_argument("--video", action="store_true", help="write an MP4 of both views with masks, reconstruction, grasp")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("bench", help="the benchmark protocol in simulation, with the paper's scores")
    _config_args(p)
    p.add_argument("--trials-per-config", type=int, metavar="K", default=1, help="trials of each configuration")
    p.add_argument("--seed", type=int, metavar="S")
    p.add_argument("--out", metavar="DIR")
    p.add_argument("--objects", metavar="A,B", help="only these objects (default: all 8)")
    p.add_argument("--locations", metavar="1,2,3", help="only these handover locations")
    p.add_argument("--styles", metavar="hold,sway", help="only these ways of holding (default: hold,sway)")
    p.add_argument("--fillings", metavar="empty,filled", help="only these fillings of the containers")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("record", help="record both cameras and their calibration into a recording folder")
    _config_args(p)
    p.add_argument("--out", metavar="DIR", required=True)
    p.add_argument("--seconds", type=float, metavar="S")
    p.add_argument("--background", action="store_true",
                   help="record the empty cell's background plate per camera (DIR/background/<camera>.png)")
    p.add_argument("--frames", type=int, metavar="N", default=30, help="--background: frames per plate (median)")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("eval-perception", help="the RGB perception chain on a recording: per-frame figures, CSV, plots")
    _config_args(p)
    p.add_argument("--recording", metavar="DIR", required=True, help="recording folder (recording.yaml)")
    p.add_argument("--reference", metavar="FILE", help='JSON list of {"frame", "centroid_base"} (m, base frame)')
    p.add_argument("--masks", metavar="DIR", help="ground-truth object masks: DIR/<camera>/<frame>.png")
    p.add_argument("--out", metavar="DIR", help="output folder (default: <recording>/perception_eval)")
    p.set_defaults(func=cmd_eval_perception)

    p = sub.add_parser("doctor", help="check every configured device without moving anything")
    _config_args(p)
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("report", help="write report.md (and summary.json, rebuilt from events.jsonl when the run "
                                      "was killed before it finished its records) for a run folder")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("fsm", help="the handover state machine")
    p.add_argument("--diagram", action="store_true", help="print it as a Mermaid state diagram")
    p.set_defaults(func=cmd_fsm)
    return parser


def _load(args: argparse.Namespace) -> HandoverConfig:
    cfg = load_config(args.config, args.overrides)
    level = args.log_level or cfg.run.log_level
    logging.getLogger().setLevel(level)
    return cfg


def cmd_run(args: argparse.Namespace) -> ExitCode:
    from handover.app import run_handover

    cfg = _load(args)
    if args.dry_run != bool(args.recording):
        raise InputError("--dry-run and --recording PATH go together")
    if args.dry_run:
        from handover.dryrun import dry_run_config

        cfg = dry_run_config(cfg, args.recording)
    if args.strict:
        cfg = cfg.model_copy(update={"cameras": cfg.cameras.model_copy(update={"strict_recording": True})})
    if args.trials is not None:
        if args.trials < 1:
            raise ConfigError(f"--trials {args.trials}: must be at least 1")
        cfg = cfg.model_copy(update={"run": cfg.run.model_copy(update={"trials": args.trials})})
    out_dir = _run_folder(args, cfg)
    handler = add_file_log(out_dir / "run.log")
    try:
        interrupts.deliver()  # a signal since the start ends the run here, with its folder's records
        code, records = run_handover(cfg, out_dir, command=" ".join(sys.argv[1:]) or "run", dry_run=args.dry_run,
                                     viz=args.viz or bool(args.viz_save), viz_save=args.viz_save)
    except KeyboardInterrupt as exc:
        _keep_interrupted_folder(out_dir, cfg, exc)
        raise
    finally:
        logging.getLogger().removeHandler(handler)
        handler.close()
    _print_summary(records.out_dir)
    return code


def _keep_interrupted_folder(out_dir: Path, cfg: HandoverConfig, exc: KeyboardInterrupt) -> None:
    """A signal came before the run's records were opened (or while they were): the folder still
    gets valid ones."""
    from handover.rebuild import finish_interrupted

    reason = str(exc) or "signal SIGINT"
    if (out_dir / "events.jsonl").exists():
        try:
            finish_interrupted(out_dir, reason)
            return
        except InputError:  # cut before its first line: nothing in it to keep, start the records afresh
            for name in ("events.jsonl", "summary.json"):
                (out_dir / name).unlink(missing_ok=True)
    records = RunRecords(out_dir, cfg, command=" ".join(sys.argv[1:]))
    records.event("stop_requested", reason=reason)
    records.extra["stopped_by"] = reason
    records.close()


def _run_folder(args: argparse.Namespace, cfg: HandoverConfig) -> Path:
    from handover.records import default_run_dir

    out_dir = Path(args.out) if args.out else default_run_dir(cfg.run.out_dir)
    if args.out and out_dir.is_dir() and any(out_dir.iterdir()):
        # Two runs in one folder would mix their events and observations under one summary.
        held = ", ".join(sorted(p.name for p in out_dir.iterdir())[:4])
        raise InputError(f"--out {out_dir} is not empty (it holds {held}{', ...' if len(list(out_dir.iterdir())) > 4 else ''}): "
                         "refusing to mix two runs in one folder; give a new or empty folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out_dir}: cannot create the run folder ({exc.strerror})") from None
    return out_dir


def cmd_sim(args: argparse.Namespace) -> ExitCode:
    from handover.cell import TrialSpec
    from handover.simrun import run_trials, validate_object

    cfg = _load(args)
    validate_object(args.object)
    trials = cfg.run.trials if args.trials is None else args.trials
    if trials < 1:
        raise ConfigError(f"--trials {trials}: must be at least 1")
    seed = cfg.run.seed if args.seed is None else args.seed
    sc = cfg.sim
    spec = TrialSpec(object=args.object or sc.object, filled=args.filled or sc.filled,
                     location=args.location if args.location is not None else (
                         None if sc.location is None else sc.location + 1),
                     style=args.style or sc.style)
    out_dir = _run_folder(args, cfg)
    return _simulated_run(cfg, out_dir, "sim", "Simulated handovers",
                          lambda records: run_trials(cfg, records, iter([(spec, seed)]), trials_each=trials,
                                                     video_dir=out_dir if args.video else None))


def _simulated_run(cfg: HandoverConfig, out_dir: Path, command: str, title: str,
                   body: Callable[[RunRecords], ExitCode]) -> ExitCode:
    """Run ``body`` with the run folder's log and records, then write the plots and the report."""
    from handover.report import write_plots, write_report

    handler = add_file_log(out_dir / "run.log")
    try:
        records = RunRecords(out_dir, cfg, command=" ".join(sys.argv[1:]) or command)
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):
            _keep_interrupted_folder(out_dir, cfg, exc)
        logging.getLogger().removeHandler(handler)
        handler.close()
        raise
    try:
        interrupts.deliver()  # a signal since the start ends the run here, with its folder's records
        code = body(records)
    except KeyboardInterrupt as exc:
        records.event("stop_requested", reason=str(exc) or "signal SIGINT")
        records.extra["stopped_by"] = records.extra.get("stopped_by") or str(exc) or "signal SIGINT"
        raise
    except Exception as exc:
        records.fail(str(exc) if exit_code_for(exc) is not None else f"internal error: {exc.__class__.__name__}: {exc}")
        raise
    finally:
        records.close()
        logging.getLogger().removeHandler(handler)
        handler.close()
    write_plots(out_dir)
    report = write_report(out_dir, title=title)
    _print_summary(out_dir)
    print(f"report: {report}")
    return code


def _choices(text: str | None, allowed: tuple[str, ...], flag: str) -> tuple[str, ...]:
    if not text:
        return allowed
    items = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in items if t not in allowed]
    if bad or not items:
        raise InputError(f"{flag} {text!r}: each must be one of {', '.join(allowed)}")
    return items


def cmd_bench(args: argparse.Namespace) -> ExitCode:
    from handover.simrun import BENCH_STYLES, CONTAINERS, HOUSEHOLD, protocol, run_trials

    cfg = _load(args)
    if args.trials_per_config < 1:
        raise ConfigError(f"--trials-per-config {args.trials_per_config}: must be at least 1")
    objects = _choices(args.objects, CONTAINERS + HOUSEHOLD, "--objects")
    locations = tuple(int(x) for x in _choices(args.locations, ("1", "2", "3"), "--locations"))
    styles = _choices(args.styles, BENCH_STYLES + ("never", "withdraw"), "--styles") if args.styles else BENCH_STYLES
    fillings = _choices(args.fillings, ("empty", "filled"), "--fillings")
    specs = [s for s in protocol(objects, styles, locations) if ("filled" if s.filled else "empty") in fillings]
    seed = cfg.run.seed if args.seed is None else args.seed
    out_dir = _run_folder(args, cfg)
    log.info("benchmark: %d configurations x %d trials", len(specs), args.trials_per_config)
    return _simulated_run(cfg, out_dir, "bench", "Simulated benchmark",
                          lambda records: run_trials(cfg, records,
                                                     iter([(s, seed + 1000 * i) for i, s in enumerate(specs)]),
                                                     trials_each=args.trials_per_config, continue_on_fault=True))


def _print_summary(out_dir: Path) -> None:
    summary = json.loads((out_dir / "summary.json").read_text())
    for t in summary["trials"]:
        sc = t.get("scores") or {}
        time_s = f"{t['t_s']:.2f} s" if t.get("t_s") is not None else "-"
        d = f"{t['d_mm']:.0f} mm" if t.get("d_mm") is not None else "-"
        scores = " ".join(f"{k}={v:.2f}" for k, v in sc.items() if v is not None)
        why = f" ({t['failure']})" if t.get("failure") else ""
        print(f"trial {t['trial']}: {t['outcome']}{why}; time {time_s}; delivery error {d}; {scores}")
    print(f"run folder: {out_dir}")
    stopped_by = summary.get("stopped_by") or ""
    if stopped_by.startswith("signal "):  # the runtime's own handler took it: the run returned, not raised
        _say_interrupted(stopped_by)


def _say_interrupted(reason: str) -> None:
    print(f"handover: interrupted ({reason})", file=sys.stderr)


def cmd_record(args: argparse.Namespace) -> ExitCode:
    """Record the configured cameras - a real cell's or a simulated one's, built by the same
    factories as for a run. In a simulated cell the person of trial 0 brings the object."""
    from handover.cell import opened_world
    from perception.cameras.background import record_background
    from perception.cameras.factory import make_cameras
    from perception.cameras.recorder import record

    cfg = _load(args)
    if args.seconds is not None and args.seconds <= 0:
        raise InputError(f"--seconds {args.seconds}: must be positive")
    with opened_world(cfg) as world:
        cameras = make_cameras(cfg.cameras, world=world)
        if args.background:  # the empty cell: no trial, nobody walks in
            plates = record_background(cfg, Path(args.out), frames=args.frames, cameras=cameras)
            names = [v.name for v in cfg.cameras.views]
            for name, path in plates.items():
                key = f"cameras.views[{names.index(name)}].background" if name in names else "cameras.views[].background"
                print(f"background plate of {name}: {path} (set {key}: {path})")
            return ExitCode.OK
        if world is not None:
            world.scene.begin_trial(0)
        summary = record(cfg, Path(args.out), seconds=args.seconds, cameras=cameras)
    print(f"recorded {summary.frames} stereo frames in {summary.seconds:.1f} s to {summary.out_dir} "
          f"({summary.unmatched} unmatched frames; stopped by {summary.stopped_by})")
    return ExitCode.OK


def cmd_eval_perception(args: argparse.Namespace) -> ExitCode:
    from perception.evaluation import evaluate, format_summary

    res = evaluate(_load(args), args.recording, args.reference, args.masks, args.out)
    print(format_summary(res.summary))
    print(f"per-frame figures, summary and plots: {res.out_dir}")
    return ExitCode.OK


def cmd_doctor(args: argparse.Namespace) -> ExitCode:
    from handover.doctor import exit_code, run_doctor

    cfg = _load(args)
    rows = run_doctor(cfg)
    width = max(len(r.name) for r in rows)
    for r in rows:
        status = "FAIL" if not r.ok else ("warn" if getattr(r, "warn", False) else "ok  ")
        print(f"{status}  {r.name:<{width}}  {r.detail}")
    return exit_code(rows)


def cmd_report(args: argparse.Namespace) -> ExitCode:
    from handover.rebuild import ensure_summary
    from handover.report import write_plots, write_report

    run_dir = Path(args.run_dir)
    print(ensure_summary(run_dir))
    write_plots(run_dir)
    report = write_report(run_dir, title="Handover report")
    _print_summary(run_dir)
    print(f"report: {report}")
    return ExitCode.OK


def cmd_fsm(args: argparse.Namespace) -> ExitCode:
    from handover.fsm import STATES, TRANSITIONS, mermaid_diagram

    if args.diagram:
        print(mermaid_diagram())
    else:
        print("states: " + ", ".join(STATES))
        for t in TRANSITIONS:
            print(f"  {t['trigger']}: {t['source']} -> {t['dest']}")
    return ExitCode.OK


def main(argv: Sequence[str] | None = None) -> int:
    # SIGINT and SIGTERM interrupt (exit 1, records flushed) rather than kill; the entry point
    # installed the handlers before the imports (installing again is harmless). The commands with a
    # run folder take a signal held so far once the folder exists; the others at once. The runtime
    # replaces these handlers while it runs and puts them back after.
    interrupts.install()
    setup_logging()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.func not in (cmd_run, cmd_sim, cmd_bench):
            interrupts.deliver()
        return int(args.func(args))
    except KeyboardInterrupt as exc:
        _say_interrupted(str(exc) or "signal SIGINT")
        return int(ExitCode.TASK_FAILED)
    except Exception as exc:
        code = exit_code_for(exc)
        if code is None:
            raise
        print(f"handover: {exc}", file=sys.stderr)
        return int(code)
