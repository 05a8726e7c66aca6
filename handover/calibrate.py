"""``calibrate-handeye``: hand-eye calibration of the cameras (capture, solve, check, crosscheck, board).

A front end on the application floor (it reads the whole config, ``handover.config``); the
calibration itself is the ``calibration`` package.

Exit codes: 0 done (check: within the limits), 1 check or crosscheck over its limits or interrupted,
2 bad input (arguments, config, sample folder, calibration file), 3 hardware (robot, camera).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from calibration.board import BoardSpec, board_from_dict, board_image, load_board, save_board
from calibration.camera import ColourCamera, RealSenseColourCamera
from calibration.config import CalibrationConfig, calibration_section
from calibration.robot import CaptureRobot, RtdeRobot
from calibration.solver import METHODS
from core.errors import ConfigError, ExitCode, HardwareError, InputError
from handover.config import HandoverConfig, load_config
from control.config import URRtdeConfig
from perception.config import CameraConfig, RealSenseViewConfig

logger = logging.getLogger(__name__)

RobotFactory = Callable[[HandoverConfig, bool], CaptureRobot]
CameraFactory = Callable[[CameraConfig, HandoverConfig], ColourCamera]
DEFAULT_OUT = "handeye.yaml"


def _rtde_robot(cfg: HandoverConfig, with_control: bool) -> CaptureRobot:
    robot = cfg.robot
    if not isinstance(robot, URRtdeConfig):
        raise InputError(f"calibrate-handeye capture drives a real arm: set robot.type ur_rtde (not {robot.type})")
    return RtdeRobot(robot.host, with_control=with_control, timeout_s=max(2.0, robot.connect_timeout_s))


def _realsense(view: CameraConfig, cfg: HandoverConfig) -> ColourCamera:
    if not isinstance(view, RealSenseViewConfig):
        raise InputError(f"calibrate-handeye capture reads a live camera: set cameras.type realsense "
                         f"(not {cfg.cameras.type}) with camera {view.name}'s serial")
    return RealSenseColourCamera(view.name, view.serial, view.width, view.height, view.fps, cfg.cameras.frame_timeout_s)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="calibrate-handeye",
                                     description="Hand-eye calibration of the cameras to the UR arm (Tsai by default).")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("capture", help="capture board images and TCP poses into a sample folder")
    p.add_argument("--config", metavar="FILE", required=True)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--camera", metavar="NAME", action="append", required=True,
                   help="a cameras.views[] name; repeat for several cameras (samples go to OUT/NAME)")
    p.add_argument("--out", metavar="DIR", required=True)
    p.add_argument("--auto", action="store_true", help="the arm moves itself through a generated pose set (moveL)")
    p.add_argument("--setup", choices=["eye-to-hand", "eye-in-hand"], default="eye-to-hand")
    p.add_argument("--board", metavar="BOARD.yaml", help="the board description (default: calibration.board of the config)")

    p = sub.add_parser("solve", help="solve the hand-eye transform from a sample folder")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--setup", choices=["eye-to-hand", "eye-in-hand"], default="eye-to-hand")
    p.add_argument("--method", choices=[*METHODS, "all"], default="tsai")
    p.add_argument("--out", metavar="FILE.yaml", help=f"the calibration file (default DIR/{DEFAULT_OUT})")
    p.add_argument("--camera", metavar="NAME", help="camera name in the file (default: camera.yaml's name or DIR's name)")
    p.add_argument("--config", metavar="FILE", help="read the calibration section's thresholds from this config")
    p.add_argument("--no-refine", dest="refine", action="store_false",
                   help="keep the closed-form answer (default: refine it by the reprojection error of every corner)")

    p = sub.add_parser("check", help="check a calibration against a sample folder (or live) with PNG overlays")
    p.add_argument("dir", metavar="DIR", nargs="?", help="sample folder (not with --live)")
    p.add_argument("--calibration", metavar="FILE.yaml", required=True)
    p.add_argument("--overlays", metavar="DIR", help="where the overlay PNGs go (default DIR/check, live: ./handeye-check)")
    p.add_argument("--config", metavar="FILE")
    p.add_argument("--live", action="store_true", help="grab from the camera and the robot instead of a folder")
    p.add_argument("--camera", metavar="NAME", help="with --live: the cameras.views[] name")
    p.add_argument("--board", metavar="BOARD.yaml", help="with --live: the board (default: calibration.board)")

    p = sub.add_parser("crosscheck", help="compare two static cameras' calibrations on samples captured together")
    p.add_argument("dirs", metavar="DIR", nargs=2)
    p.add_argument("--calibrations", metavar="FILE.yaml", nargs=2, required=True)
    p.add_argument("--config", metavar="FILE")

    p = sub.add_parser("board", help="write the printable board image and its board.yaml")
    p.add_argument("--out", metavar="FILE.png", required=True)
    p.add_argument("--config", metavar="FILE")
    p.add_argument("--dpi", type=int, default=300)
    return parser


def _config(path: str | None, overrides: Sequence[str] = ()) -> tuple[HandoverConfig | None, CalibrationConfig]:
    if path is None:
        return None, CalibrationConfig()
    cfg = load_config(path, overrides)
    return cfg, calibration_section(cfg)


def _system_config(path: str, overrides: Sequence[str] = ()) -> tuple[HandoverConfig, CalibrationConfig]:
    cfg = load_config(path, overrides)
    return cfg, calibration_section(cfg)


def _board(path: str | None, ccfg: CalibrationConfig) -> BoardSpec:
    if path:
        return load_board(Path(path))
    return board_from_dict(ccfg.board.model_dump(), "calibration.board")


def _view(cfg: HandoverConfig, name: str) -> CameraConfig:
    for v in cfg.cameras.views:
        if v.name == name:
            return v
    raise InputError(f"camera {name!r} is not in cameras.views (configured: {', '.join(v.name for v in cfg.cameras.views)})")


def _print(lines: Sequence[str]) -> None:
    for line in lines:
        print(line)


def cmd_capture(args: argparse.Namespace, robot_factory: RobotFactory, camera_factory: CameraFactory,
                prompt: Callable[[str], str], sleep: Callable[[float], None]) -> int:
    from calibration.capture import Capturer, open_capture_camera, run_auto, run_manual
    from calibration.poses import ReachChecker

    cfg, ccfg = _system_config(args.config, args.overrides)
    board = _board(args.board, ccfg)
    names = list(dict.fromkeys(args.camera))
    views = [_view(cfg, n) for n in names]
    out = Path(args.out)
    cameras: list = []
    robot = None
    try:
        for v in views:
            cam = camera_factory(v, cfg)
            cameras.append(cam)
        caps = [open_capture_camera(c, out / c.name if len(cameras) > 1 else out, board) for c in cameras]
        robot = robot_factory(cfg, args.auto)
        capturer = Capturer(robot, caps, ccfg, sleep=sleep)
        if args.auto:
            box = cfg.safety.workspace
            reach = ReachChecker(cfg.robot.model, cfg.robot.tcp_offset_m, ccfg.max_joint_step_rad)
            n = run_auto(capturer, args.setup, (box.min_m, box.max_m), reach, prompt, print)
        else:
            n = run_manual(capturer, prompt, print)
    finally:
        if robot is not None:
            robot.close()
        for c in cameras:
            c.close()
    folders = ", ".join(str(c.writer.root) for c in caps)
    print(f"{n} samples saved in {folders}; next: calibrate-handeye solve {caps[0].writer.root} --setup {args.setup}")
    return ExitCode.OK


def cmd_solve(args: argparse.Namespace) -> int:
    from calibration.dataset import load_folder
    from calibration.pipeline import detect_folder, raw_opencv_tsai, solve_detections
    from calibration.report import methods_table, solution_lines, uncertainty_lines
    from calibration.result import result_dict, save_result

    _cfg, ccfg = _config(args.config)
    folder = load_folder(args.dir)
    det = detect_folder(folder, ccfg)
    for stem, why in det.dropped:
        print(f"sample {stem} dropped: {why}")
    methods = list(METHODS) if args.method == "all" else [args.method]
    solutions = [solve_detections(det, folder, args.setup, m, ccfg, refine_result=args.refine) for m in methods]
    for sol in solutions:
        _print(solution_lines(sol, ccfg, len(folder.samples)))
        print()
    chosen = solutions[0]
    if len(solutions) > 1:
        # Judged on images left out of each solve (k-fold), not on the residuals of those it was fitted to:
        # Tsai (listed first) unless another method clearly predicts unseen images better.
        best = min(solutions, key=lambda s: s.held_out_px)
        if solutions[0].held_out_px > 1.01 * best.held_out_px + 1e-3:
            chosen = best
        _print(methods_table(solutions, chosen, raw_opencv_tsai(det, folder, args.setup, solutions[0].used)))
        kept = "refined" if chosen.refined else "closed form"
        print(f"written: {chosen.method} {kept} (" + ("the default" if chosen is solutions[0] else
                                                       "clearly the lowest held-out corner error") +
              f"; held-out {chosen.held_out_px:.3f} px)")
    for w in chosen.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if len(solutions) > 1:
        _print(uncertainty_lines(chosen))
    camera = args.camera or str(folder.intrinsics.extra.get("name") or Path(args.dir).resolve().name)
    out = Path(args.out) if args.out else Path(args.dir) / DEFAULT_OUT
    save_result(out, result_dict(chosen, folder.intrinsics, camera, str(Path(args.dir))))
    print(f"calibration of camera {camera} ({chosen.setup}, {chosen.method}) written to {out}")
    return ExitCode.OK


def cmd_check(args: argparse.Namespace, robot_factory: RobotFactory, camera_factory: CameraFactory,
              prompt: Callable[[str], str]) -> int:
    from calibration.check import check_folder, run_live_check
    from calibration.dataset import load_folder
    from calibration.report import residual_table
    from calibration.result import load_result

    cal = load_result(args.calibration)
    if args.live:
        if not args.config or not args.camera:
            raise InputError("check --live needs --config FILE and --camera NAME")
        cfg, ccfg = _system_config(args.config)
        board = _board(args.board, ccfg)
        camera = camera_factory(_view(cfg, args.camera), cfg)
        robot = None
        try:
            robot = robot_factory(cfg, False)
            n = run_live_check(robot, camera, cal, board, ccfg, Path(args.overlays or "handeye-check"), prompt, print)
        finally:
            if robot is not None:
                robot.close()
            camera.close()
        print(f"{n} live overlays written to {args.overlays or 'handeye-check'}")
        return ExitCode.OK
    if not args.dir:
        raise InputError("check needs a sample folder DIR (or --live)")
    _cfg, ccfg = _config(args.config)
    folder = load_folder(args.dir)
    overlays = Path(args.overlays) if args.overlays else Path(args.dir) / "check"
    rep = check_folder(folder, cal, ccfg, overlays)
    print(f"{cal.path} ({cal.setup}, {cal.method}) on {folder.root}: {len(rep.quality.samples)} samples with the board")
    _print(residual_table(rep.quality, ccfg, flag_with="over the outlier threshold"))
    for stem, why in rep.missing:
        print(f"sample {stem}: {why}")
    print(f"{len(rep.overlays)} overlays written to {overlays}")
    if not rep.passed:
        print(f"check FAILED: the mean residuals exceed calibration.check_position_mm {ccfg.check_position_mm}, "
              f"check_rotation_deg {ccfg.check_rotation_deg} or check_reprojection_px {ccfg.check_reprojection_px}; "
              f"calibrate again (a camera or the board has moved?)")
        return ExitCode.TASK_FAILED
    print("check passed")
    return ExitCode.OK


def cmd_crosscheck(args: argparse.Namespace) -> int:
    from calibration.check import crosscheck
    from calibration.dataset import load_folder
    from calibration.report import cross_lines
    from calibration.result import load_result

    _cfg, ccfg = _config(args.config)
    folders = [load_folder(d) for d in args.dirs]
    cals = [load_result(c) for c in args.calibrations]
    rows = crosscheck(folders, cals, ccfg)
    names = [c.camera or str(c.path) for c in cals]
    _print(cross_lines(rows, names, ccfg.crosscheck_mm))
    mean = sum(r.distance_mm for r in rows) / len(rows)
    if mean > ccfg.crosscheck_mm:
        print(f"crosscheck FAILED: the cameras disagree by {mean:.2f} mm (limit calibration.crosscheck_mm {ccfg.crosscheck_mm})")
        return ExitCode.TASK_FAILED
    print("crosscheck passed")
    return ExitCode.OK


def cmd_board(args: argparse.Namespace) -> int:
    import cv2

    _cfg, ccfg = _config(args.config)
    spec = _board(None, ccfg)
    if not 72 <= args.dpi <= 2400:
        raise InputError(f"--dpi must lie in 72..2400, got {args.dpi}")
    px = max(20, int(round(spec.square_m / 0.0254 * args.dpi)))
    out = Path(args.out)
    if not cv2.imwrite(str(out), board_image(spec, px, margin_px=px // 2)):
        raise InputError(f"cannot write {out}")
    save_board(out.with_suffix(".yaml"), spec)
    w, h = spec.size_m
    print(f"{out}: {spec.type} {spec.squares_x}x{spec.squares_y}, print at {args.dpi} dpi without scaling "
          f"({1000 * w:.0f} x {1000 * h:.0f} mm board); measure a square and correct square_m; "
          f"{out.with_suffix('.yaml')} describes it")
    return ExitCode.OK


def main(argv: Sequence[str] | None = None, *, robot_factory: RobotFactory | None = None,
         camera_factory: CameraFactory | None = None, prompt: Callable[[str], str] = input,
         sleep: Callable[[float], None] = time.sleep) -> int:
    """Run one subcommand; returns the exit code. ``robot_factory``/``camera_factory`` replace the
    ur-rtde robot and the RealSense cameras (tests); ``prompt`` replaces ``input``."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    robots = robot_factory or _rtde_robot
    cameras = camera_factory or _realsense
    try:
        if args.command == "capture":
            return int(cmd_capture(args, robots, cameras, prompt, sleep))
        if args.command == "solve":
            return int(cmd_solve(args))
        if args.command == "check":
            return int(cmd_check(args, robots, cameras, prompt))
        if args.command == "crosscheck":
            return int(cmd_crosscheck(args))
        return int(cmd_board(args))
    except (InputError, ConfigError) as exc:
        print(f"calibrate-handeye {args.command}: {exc}", file=sys.stderr)
        return int(ExitCode.BAD_INPUT)
    except HardwareError as exc:
        print(f"calibrate-handeye {args.command}: {exc}", file=sys.stderr)
        return int(ExitCode.HARDWARE)
    except KeyboardInterrupt:
        print(f"calibrate-handeye {args.command}: interrupted", file=sys.stderr)
        return int(ExitCode.TASK_FAILED)


if __name__ == "__main__":
    raise SystemExit(main())
