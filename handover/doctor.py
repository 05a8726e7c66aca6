"""``handover doctor``: check every configured device, file and perception backend; reads, never moves."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from handover.config import HandoverConfig
from core.errors import ExitCode, InputError

log = logging.getLogger(__name__)

DAY_S = 86400.0
# The simulated world runs this long (s) before its real-time factor is reported.
WORLD_CHECK_S = 1.0


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    warn: bool = False  # passes, but the operator should look (e.g. an old calibration)
    # A failed check of a file or a config value (a calibration, weights) rather than of a device:
    # doctor then exits 2 (input) unless a device failed too (3, hardware).
    input_problem: bool = False


def _camera_checks(cfg: HandoverConfig) -> list[Check]:
    rows: list[Check] = []
    if cfg.cameras.type == "realsense":
        try:
            import pyrealsense2 as rs
        except ImportError as exc:
            return [Check("cameras", False, f"pyrealsense2 cannot be imported ({exc}); install libusb-1.0-0 and "
                                            f"re-run make")]
        present = {d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()}
        for v in cfg.cameras.views:
            ok = v.serial in present
            rows.append(Check(f"camera {v.name}", ok, f"RealSense {v.serial} connected" if ok else
                              f"RealSense {v.serial or '(no serial set)'} not found (connected: "
                              f"{', '.join(sorted(present)) or 'none'}); check the USB 3 cable or "
                              f"cameras.views[].serial"))
    else:
        rows += _camera_read_checks(cfg)
    from perception.cameras.calibration_file import load_calibration

    for v in cfg.cameras.views:
        if not v.calibration:
            rows.append(Check(f"calibration {v.name}", cfg.cameras.type in ("scripted", "sim"),
                              "built-in simulated cell" if cfg.cameras.type in ("scripted", "sim") else
                              "no calibration file set in cameras.views[].calibration; run calibrate-handeye",
                              input_problem=True))
            continue
        try:
            load_calibration(v.calibration, v.name)
        except InputError as exc:
            rows.append(Check(f"calibration {v.name}", False, str(exc), input_problem=True))
            continue
        age_d = (time.time() - Path(v.calibration).stat().st_mtime) / DAY_S
        old = age_d > cfg.calibration.max_age_days
        hint = (f"; older than calibration.max_age_days ({cfg.calibration.max_age_days:.0f}): re-check with "
                f"calibrate-handeye check") if old else ""
        rows.append(Check(f"calibration {v.name}", True, f"{v.calibration}, {age_d:.0f} days old{hint}", warn=old))
    return rows


def _camera_read_checks(cfg: HandoverConfig) -> list[Check]:
    """A simulated or recorded cell's cameras, built by the factories a run uses (with the
    simulated world, for cameras.type sim or scripted): every view opens and delivers a frame."""
    from core.errors import HardwareError, NotAvailableError
    from handover.cell import opened_world
    from perception.cameras.factory import make_cameras

    rows: list[Check] = []
    cams = []
    try:
        with opened_world(cfg) as world:
            try:
                cams = make_cameras(cfg.cameras, world=world)
                for cam in cams:
                    cam.open()
                for cam in cams:
                    t0 = time.monotonic()
                    frame = cam.read(cfg.cameras.frame_timeout_s)
                    h, w = frame.image.shape[:2]
                    rows.append(Check(f"camera {cam.name}", True, f"{cfg.cameras.type} camera delivers {w}x{h} "
                                      f"frames (the first in {time.monotonic() - t0:.1f} s)"))
                if world is not None and cfg.cameras.type == "sim":
                    t_end = time.monotonic() + WORLD_CHECK_S  # past the start-up, for a steady real-time factor
                    while time.monotonic() < t_end:
                        for cam in cams:
                            cam.read(cfg.cameras.frame_timeout_s)
                    rows.append(_world_check(cfg, world.stats()))
            finally:
                for cam in cams:
                    cam.close()
    except (InputError, NotAvailableError, HardwareError, TimeoutError) as exc:
        rows.append(Check("cameras", False, f"cameras.type {cfg.cameras.type}: {exc}"))
    except Exception as exc:  # a world that cannot be built (a broken MuJoCo or GL install)
        rows.append(Check("cameras", False, f"cameras.type {cfg.cameras.type}: the cameras failed "
                                            f"({exc.__class__.__name__}: {exc})"))
    return rows


def _world_check(cfg: HandoverConfig, stats: dict[str, object]) -> Check:
    """The MuJoCo world keeps to the wall clock (the real-time cell needs it to)."""
    rtf = stats.get("realtime_factor")
    renders = stats.get("render_ms") or {}
    render = ", ".join(f"{k} {v:.0f} ms" for k, v in renders.items()) if isinstance(renders, dict) else ""
    detail = f"MuJoCo cell with {cfg.sim.object}: physics at {rtf:.2f} of real time, render {render}"
    slow = isinstance(rtf, float) and rtf < 0.9
    busy = "; the machine is busy: a run may fall behind" if slow else ""
    return Check("sim world", True, detail + busy, warn=slow)


def _perception_checks(cfg: HandoverConfig) -> list[Check]:
    """Each configured perception backend: package importable, weights present and loadable."""
    from perception.checks import backend_checks

    return [Check(r.name, r.ok, r.detail, input_problem=True) for r in backend_checks(cfg.perception)]


def exit_code(rows: list[Check]) -> ExitCode:
    """0 when every check passed; 3 when a device failed; 2 when only files or config values did."""
    failed = [r for r in rows if not r.ok]
    if not failed:
        return ExitCode.OK
    return ExitCode.BAD_INPUT if all(r.input_problem for r in failed) else ExitCode.HARDWARE


def run_doctor(cfg: HandoverConfig) -> list[Check]:
    """All checks, each a row. Network checks are bounded (5 s each); never raises for a device."""
    from control.doctor import check_devices

    from handover.cell import check_backends
    from core.errors import NotAvailableError

    rows = [Check(r.name, r.ok, r.detail) for r in check_devices(cfg.robot, cfg.gripper, timeout_s=5.0)]
    try:
        check_backends(cfg)
        rows += _camera_checks(cfg)
    except NotAvailableError as exc:  # the cell cannot be assembled: its cameras are not read
        rows.append(Check("cell", False, str(exc), input_problem=True))  # backends that do not fit together
    rows += _perception_checks(cfg)
    return rows
