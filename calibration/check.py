"""Validate a calibration: residuals on a sample folder, PNG overlays, two-camera cross-check.

The overlay of one image shows what a person needs to judge the result: the detected corners
(green circles), the same corners predicted through the whole chain robot pose -> calibration
(red crosses; they sit on the green circles when the calibration is right), the TCP axes
(eye-to-hand) or the base axes (eye-in-hand) and the board axes reprojected through the
calibration, and the sample's residuals.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardDetector, BoardSpec, BoardView, project
from calibration.camera import ColourCamera
from calibration.config import CalibrationConfig
from calibration.dataset import Intrinsics, SampleFolder
from calibration.pipeline import detect_folder
from calibration.quality import Quality, SampleResidual, evaluate
from calibration.result import CalibrationResult
from calibration.robot import CaptureRobot
from calibration.solver import opencv_inputs
from core.errors import InputError
from core.types import Mat4, invert

logger = logging.getLogger(__name__)

GREEN, RED, WHITE = (0, 200, 0), (0, 0, 255), (255, 255, 255)


def _draw_axes(img: NDArray[np.uint8], T_cam_x: Mat4, intr: Intrinsics, length_m: float) -> None:
    if T_cam_x[2, 3] <= 0.01:
        return
    rvec = cv2.Rodrigues(np.ascontiguousarray(T_cam_x[:3, :3]))[0]
    try:
        cv2.drawFrameAxes(img, intr.K, intr.dist, rvec, T_cam_x[:3, 3].astype(np.float64), length_m, 2)
    except cv2.error:
        logger.debug("axes out of view")


def draw_overlay(image: NDArray[np.uint8], view: BoardView | None, cal: CalibrationResult, T_base_tcp: Mat4,
                 intr: Intrinsics, board: BoardSpec, residual: SampleResidual | None) -> NDArray[np.uint8]:
    """A copy of ``image`` with detections, chain predictions, axes and residuals drawn in."""
    img = image.copy()
    X_inv = invert(cal.X)
    if cal.setup == "eye-to-hand":
        T_cam_frame = X_inv @ T_base_tcp  # the TCP
        T_cam_board = X_inv @ T_base_tcp @ cal.Z
    else:
        T_cam_frame = X_inv @ invert(T_base_tcp)  # the robot base
        T_cam_board = X_inv @ invert(T_base_tcp) @ cal.Z
    size = max(board.size_m)
    _draw_axes(img, T_cam_frame, intr, 0.5 * size)
    _draw_axes(img, T_cam_board, intr, 0.5 * size)
    if view is not None:
        for u, v in view.image_points:
            cv2.circle(img, (int(round(u)), int(round(v))), 4, GREEN, 1, cv2.LINE_AA)
        if T_cam_board[2, 3] > 0:
            for u, v in project(T_cam_board, view.object_points, intr.K, intr.dist):
                if abs(u) < 1e5 and abs(v) < 1e5:
                    cv2.drawMarker(img, (int(round(u)), int(round(v))), RED, cv2.MARKER_CROSS, 7, 1, cv2.LINE_AA)
    text = ("board not found" if residual is None else
            f"{residual.stem}: {residual.position_mm:.2f} mm  {residual.rotation_deg:.3f} deg  {residual.reprojection_px:.2f} px")
    cv2.putText(img, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, WHITE, 1, cv2.LINE_AA)
    return img


@dataclass(frozen=True)
class CheckReport:
    quality: Quality
    missing: tuple[tuple[str, str], ...]
    passed: bool
    overlays: tuple[Path, ...]


def check_folder(folder: SampleFolder, cal: CalibrationResult, cfg: CalibrationConfig, overlay_dir: Path | None) -> CheckReport:
    """Residuals of ``cal`` (its own X and board pose) on every sample; overlays when asked.

    Raises ``InputError`` for unreadable images or a folder where the board is never found.
    """
    intr = folder.intrinsics
    if not np.allclose(intr.K, cal.intrinsics.K, rtol=1e-3) or (intr.width, intr.height) != (
            cal.intrinsics.width, cal.intrinsics.height):
        logger.warning("%s holds other intrinsics than %s; the folder's are used", folder.root / "camera.yaml", cal.path)
    det = detect_folder(folder, cfg)
    G = opencv_inputs([d.sample.T_base_tcp for d in det.found], cal.setup)
    q = evaluate(cal.X, G, [d.view for d in det.found], [d.sample.stem for d in det.found], intr.K, intr.dist,
                 folder.board.centre_m(), Z=cal.Z)
    written: list[Path] = []
    if overlay_dir is not None:
        try:
            overlay_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create {overlay_dir} ({exc.strerror})") from None
        by_stem = {d.sample.stem: d for d in det.found}
        res = {r.stem: r for r in q.samples}
        for s in folder.samples:
            d = by_stem.get(s.stem)
            img = draw_overlay(folder.load_image(s), d.view if d else None, cal, s.T_base_tcp, intr, folder.board,
                               res.get(s.stem))
            out = overlay_dir / f"{s.stem}.png"
            if not cv2.imwrite(str(out), img):
                raise InputError(f"cannot write {out}")
            written.append(out)
    passed = (q.position.mean <= cfg.check_position_mm and q.rotation.mean <= cfg.check_rotation_deg
              and q.reprojection.mean <= cfg.check_reprojection_px)
    return CheckReport(q, det.dropped, passed, tuple(written))


@dataclass(frozen=True)
class CrossRow:
    stem: str
    distance_mm: float  # mean distance between the board corners placed in the base by each camera
    rotation_deg: float


def crosscheck(folders: Sequence[SampleFolder], cals: Sequence[CalibrationResult], cfg: CalibrationConfig) -> list[CrossRow]:
    """Where both cameras saw the board in the same sample (same stem: captured together), compare
    the board pose each puts in the base frame (``T_base_cam V``), independently of the robot.

    Raises ``InputError`` for an eye-in-hand calibration or when no sample shows the board in both.
    """
    if any(c.setup != "eye-to-hand" for c in cals):
        raise InputError("crosscheck compares two static (eye-to-hand) cameras; an eye-in-hand calibration was given")
    views: list[dict[str, BoardView]] = []
    for folder in folders:
        det = BoardDetector(folder.board)
        found = {}
        for s in folder.samples:
            v = det.detect(folder.load_image(s), folder.intrinsics.K, folder.intrinsics.dist, cfg.min_corners)
            if v is not None:
                found[s.stem] = v
        views.append(found)
    common = sorted(set(views[0]) & set(views[1]))
    if not common:
        raise InputError(f"no sample shows the board in both {folders[0].root} and {folders[1].root} (the samples "
                         f"are paired by number: capture both cameras in one run, --camera A --camera B)")
    b = folders[0].board
    grid = np.array([[i * b.square_m, j * b.square_m, 0.0] for j in range(b.squares_y + 1) for i in range(b.squares_x + 1)])
    rows = []
    for stem in common:
        Ta = cals[0].X @ views[0][stem].T_cam_board
        Tb = cals[1].X @ views[1][stem].T_cam_board
        pa = grid @ Ta[:3, :3].T + Ta[:3, 3]
        pb = grid @ Tb[:3, :3].T + Tb[:3, 3]
        c = (np.trace(Ta[:3, :3].T @ Tb[:3, :3]) - 1.0) / 2.0
        rows.append(CrossRow(stem, 1000.0 * float(np.mean(np.linalg.norm(pa - pb, axis=1))),
                             float(np.rad2deg(np.arccos(np.clip(c, -1, 1))))))
    return rows


def run_live_check(robot: CaptureRobot, camera: ColourCamera, cal: CalibrationResult, board: BoardSpec,
                   cfg: CalibrationConfig, overlay_dir: Path, prompt: Callable[[str], str],
                   report: Callable[[str], None]) -> int:
    """On every Enter: grab, read the TCP pose, write the overlay and print the residuals ('q' ends).

    Returns the number of overlays written. Raises ``HardwareError`` from the robot or camera.
    """
    try:
        overlay_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {overlay_dir} ({exc.strerror})") from None
    intr = camera.intrinsics()
    detector = BoardDetector(board)
    n = 0
    while True:
        try:
            line = prompt(f"[{n} checked] Enter: check this pose, q: finish > ").strip().lower()
        except EOFError:
            break
        if line in ("q", "quit", "exit"):
            break
        image = camera.grab()
        T = robot.tcp_pose()
        view = detector.detect(image, intr.K, intr.dist, cfg.min_corners)
        res = None
        if view is not None:
            G = opencv_inputs([T], cal.setup)
            res = evaluate(cal.X, G, [view], [f"live{n:03d}"], intr.K, intr.dist, board.centre_m(), Z=cal.Z).samples[0]
        out = overlay_dir / f"live{n:03d}.png"
        if not cv2.imwrite(str(out), draw_overlay(image, view, cal, T, intr, board, res)):
            raise InputError(f"cannot write {out}")
        report(f"{out}: " + ("board not found" if res is None else
                             f"{res.position_mm:.2f} mm, {res.rotation_deg:.3f} deg, {res.reprojection_px:.2f} px"))
        n += 1
    return n
