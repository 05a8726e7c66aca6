"""Capture: at each robot pose grab an image per camera, find the board, read the TCP pose, save.

Manual: the operator moves the arm in freedrive and presses Enter for each sample ('q' ends).
Auto: the arm moves itself (moveL, slowly) through the generated pose set; each pose is checked
for the workspace box, reachability and (once a rough estimate exists) board visibility first.

A sample is refused when the TCP moved between the pose reads before and after the images (the
operator still holds the arm, or the board swings) or when no camera sees the board.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration.board import BoardDetector, BoardSpec, BoardView
from calibration.camera import ColourCamera
from calibration.config import CalibrationConfig
from calibration.dataset import FolderWriter, Intrinsics
from calibration.poses import ReachChecker, generate_poses, in_workspace, predicted_visible
from calibration.quality import evaluate
from calibration.robot import CaptureRobot
from calibration.solver import Setup, SolveError, opencv_inputs, solve_handeye
from calibration.pipeline import check_diversity
from core.errors import InputError
from core.geometry import pose_distance
from core.types import Mat4

logger = logging.getLogger(__name__)

Prompt = Callable[[str], str]
Report = Callable[[str], None]
# A rough estimate for the visibility prediction needs this many samples and must reproject within this.
ESTIMATE_MIN_SAMPLES = 6
ESTIMATE_MAX_REPROJECTION_PX = 15.0


@dataclass
class CaptureCamera:
    """One camera of a capture with its sample folder; ``taken`` keeps what was saved (for the estimate)."""

    camera: ColourCamera
    writer: FolderWriter
    detector: BoardDetector
    intrinsics: Intrinsics
    taken: list[tuple[Mat4, BoardView]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.camera.name


def open_capture_camera(camera: ColourCamera, out_dir: Path, board: BoardSpec) -> CaptureCamera:
    """The camera with its sample folder (created, or appended to). Raises ``InputError``."""
    intr = camera.intrinsics()
    return CaptureCamera(camera, FolderWriter(out_dir, board, intr), BoardDetector(board), intr)


@dataclass(frozen=True)
class Taken:
    stem: str | None  # None: refused
    detail: str


class Capturer:
    """Takes samples from one robot and one or more cameras into their sample folders."""

    def __init__(self, robot: CaptureRobot, cameras: Sequence[CaptureCamera], cfg: CalibrationConfig, *,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.robot = robot
        self.cameras = list(cameras)
        self.cfg = cfg
        self.sleep = sleep

    def take(self) -> Taken:
        """One sample from every camera that sees the board (blocks for the frames).
        Raises ``HardwareError`` from the robot or a camera."""
        T1 = self.robot.tcp_pose()
        images = [c.camera.grab() for c in self.cameras]
        T2 = self.robot.tcp_pose()
        dp, dr = pose_distance(T1, T2)
        if 1000 * dp > self.cfg.still_position_mm or np.rad2deg(dr) > self.cfg.still_rotation_deg:
            return Taken(None, f"the arm moved {1000 * dp:.1f} mm / {np.rad2deg(dr):.2f} deg during the capture; "
                               f"let go of it (or wait for the board to stop swinging) and try again")
        seen = []
        for cam, img in zip(self.cameras, images):
            intr = cam.intrinsics
            view = cam.detector.detect(img, intr.K, intr.dist, self.cfg.min_corners)
            seen.append(view)
        if not any(v is not None for v in seen):
            return Taken(None, "the board is not seen (or fewer than "
                               f"{self.cfg.min_corners} corners) by {', '.join(c.name for c in self.cameras)}")
        index = max(c.writer.next_index for c in self.cameras)
        q = self.robot.joints()
        parts = []
        stem = ""
        for cam, img, view in zip(self.cameras, images, seen):
            if view is None:
                parts.append(f"{cam.name}: board not seen")
                continue
            extra = {"corners": view.corners, "t_unix": round(time.time(), 3)}
            if q is not None:
                extra["joints"] = [float(v) for v in q]
            stem = cam.writer.add(img, T2, index, **extra)
            cam.taken.append((T2, view))
            parts.append(f"{cam.name}: {view.corners} corners")
        return Taken(stem, ", ".join(parts))


def run_manual(capturer: Capturer, prompt: Prompt, report: Report) -> int:
    """Sample on every Enter until 'q' (or end of input). Returns the number of samples saved."""
    report("Move the arm in freedrive so the board faces the camera(s) from a new angle, let go, then press "
           "Enter; tilt about all three axes by 10-30 deg and move 5-10 cm between samples. 'q' finishes.")
    saved = 0
    while True:
        try:
            line = prompt(f"[{saved} saved] Enter: sample, q: finish > ").strip().lower()
        except EOFError:
            break
        if line in ("q", "quit", "exit"):
            break
        t = capturer.take()
        if t.stem is None:
            report(f"not saved: {t.detail}")
            continue
        saved += 1
        report(f"sample {t.stem} saved ({t.detail})")
    return saved


def _rough_estimate(cam: CaptureCamera, cfg: CalibrationConfig) -> tuple[Mat4, Mat4] | None:
    """(T_base_cam, T_tcp_board) from the samples so far, when they already determine it."""
    if len(cam.taken) < ESTIMATE_MIN_SAMPLES:
        return None
    poses = [t for t, _ in cam.taken]
    views = [v for _, v in cam.taken]
    try:
        check_diversity(poses, cfg)
        X = solve_handeye(poses, [v.T_cam_board for v in views], "eye-to-hand", "park")
    except (InputError, SolveError):
        return None
    intr = cam.intrinsics
    q = evaluate(X, opencv_inputs(poses, "eye-to-hand"), views, [str(i) for i in range(len(views))], intr.K,
                 intr.dist, cam.detector.spec.centre_m())
    if q.reprojection.mean > ESTIMATE_MAX_REPROJECTION_PX:
        return None
    return X, q.Z


@dataclass(frozen=True)
class AutoPlan:
    poses: tuple[Mat4, ...]
    skipped: tuple[tuple[int, str], ...]


def plan_auto(T_start: Mat4, q_start: np.ndarray | None, robot: CaptureRobot, cfg: CalibrationConfig,
              workspace: tuple[Sequence[float], Sequence[float]], reach: ReachChecker) -> AutoPlan:
    """The generated poses that pass the workspace box, IK and the controller's own check."""
    keep, skipped = [], []
    for i, T in enumerate(generate_poses(T_start, cfg)):
        if not in_workspace(T, *workspace):
            skipped.append((i, f"outside the workspace box {list(workspace[0])}..{list(workspace[1])}"))
            continue
        r = reach.check(T, q_start)
        if not r.ok:
            skipped.append((i, f"not reachable ({r.why})"))
            continue
        if robot.controller_accepts(T) is False:
            skipped.append((i, "refused by the controller (IK or safety limits)"))
            continue
        keep.append(T)
    return AutoPlan(tuple(keep), tuple(skipped))


def run_auto(capturer: Capturer, setup: Setup, workspace: tuple[Sequence[float], Sequence[float]],
             reach: ReachChecker, prompt: Prompt, report: Report) -> int:
    """Move through the planned poses, sampling at each; back to the start pose at the end.

    Blocks while the arm moves. Raises ``HardwareError`` from the robot or the cameras, and
    ``InputError`` when fewer than ``min_samples`` poses pass the checks.
    """
    robot, cfg = capturer.robot, capturer.cfg
    T_start = robot.tcp_pose()
    q_start = robot.joints()
    if not in_workspace(T_start, *workspace):
        raise InputError(f"the start pose {np.round(T_start[:3, 3], 3).tolist()} lies outside the workspace box; "
                         f"move the arm inside it first")
    plan = plan_auto(T_start, q_start, robot, cfg, workspace, reach)
    if not reach.available:
        report("reachability is not checked (control.kinematics has no IK); the controller still refuses unreachable targets")
    for i, why in plan.skipped:
        report(f"pose {i} skipped: {why}")
    if len(plan.poses) < cfg.min_samples:
        raise InputError(f"only {len(plan.poses)} of the generated poses pass the checks (at least {cfg.min_samples} "
                         f"needed); start from a pose nearer the middle of the workspace")
    answer = prompt(f"The arm will move by itself through {len(plan.poses)} poses at {cfg.move_speed_mps} m/s "
                    f"(rotations up to {cfg.rotation_deg} deg, shifts up to {cfg.translation_m} m). Keep the "
                    f"emergency stop at hand. Enter: start, q: abort > ").strip().lower()
    if answer in ("q", "quit", "exit", "n", "no"):
        report("aborted, the arm did not move")
        return 0
    saved = 0
    estimate: tuple[Mat4, Mat4] | None = None
    first = capturer.cameras[0]
    for k, T in enumerate(plan.poses):
        r = reach.check(T, robot.joints())
        if not r.ok:
            report(f"pose {k + 1}/{len(plan.poses)} skipped: not reachable from here ({r.why})")
            continue
        if estimate is not None and setup == "eye-to-hand" and not predicted_visible(
                T, estimate[0], estimate[1], first.intrinsics, first.detector.spec):
            report(f"pose {k + 1}/{len(plan.poses)} skipped: the board would be out of view of {first.name}")
            continue
        robot.move_linear(T, cfg.move_speed_mps, cfg.move_accel_mps2)
        capturer.sleep(cfg.settle_s)
        t = capturer.take()
        if t.stem is None:
            report(f"pose {k + 1}/{len(plan.poses)}: not saved: {t.detail}")
            continue
        saved += 1
        report(f"pose {k + 1}/{len(plan.poses)}: sample {t.stem} saved ({t.detail})")
        if setup == "eye-to-hand":
            estimate = _rough_estimate(first, cfg) or estimate
    report("returning to the start pose")
    robot.move_linear(T_start, cfg.move_speed_mps, cfg.move_accel_mps2)
    return saved
