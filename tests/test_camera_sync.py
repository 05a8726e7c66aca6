"""Cameras that never pair are reported as out of sync, in the log, the events and the summary,
not as a scene without a hand-object pair; the MuJoCo cell's views are one synchronised rig."""

from __future__ import annotations

import asyncio
import json
import logging
import re
import threading
from pathlib import Path

import numpy as np
import pytest

from handover.app import Runtime
from handover.cell import Cell
from handover.config import load_config
from core.errors import ExitCode
from core.geometry import pose_from_vector
from handover.records import RunRecords
from core.types import CameraFrame
from perception.cameras.factory import make_cameras
from perception.cameras.sync import StereoSync
from perception.cameras.sync_health import SyncMonitor
from sim.scripted import ScriptedPerceiver, ScriptedWorld
from tests.fakes import FakeArm, FakeGripper


def _frame(camera: str, i: int, t_s: float) -> CameraFrame:
    return CameraFrame(camera=camera, index=i, t_s=t_s, image=np.zeros((2, 2, 3), np.uint8))


def test_the_monitor_names_the_offset_once_pairing_fails_for_a_second() -> None:
    calls: list[str | None] = []
    mon = SyncMonitor(["left", "right"], 0.02, on_change=calls.append)
    for i in range(15):  # 10 fps, the right view 45 ms behind the left: never within 20 ms
        mon.frame(_frame("left", i, 0.1 * i))
        mon.frame(_frame("right", i, 0.1 * i + 0.045))
    assert mon.problem is not None and mon.problem.startswith("cameras out of sync by 45 ms")
    assert len(calls) == 1 and calls[0].startswith("cameras out of sync by 45 ms")
    assert mon.worst_problem.startswith("cameras out of sync by 45 ms")


def test_the_monitor_stays_quiet_for_views_that_pair() -> None:
    mon = SyncMonitor(["left", "right"], 0.02)
    for i in range(30):
        mon.frame(_frame("left", i, 0.1 * i))
        mon.frame(_frame("right", i, 0.1 * i + 0.004))
    # No pairs were reported to it, but the views do meet: not an out-of-sync rig.
    assert mon.problem is None


def _offset_runtime(tmp_path: Path, offset_s: float) -> tuple[Runtime, RunRecords]:
    """The scripted cell with its right camera's frames offset_s behind the left's."""
    cfg = load_config(None, ["task.no_object_timeout_s=2.0", "scripted.delay_s=0.1", "cameras.type=scripted",
                             "perception.type=scripted", "cameras.sync_tolerance_s=0.005"])
    arm = FakeArm(pose_from_vector(cfg.task.home_pose), speed_mps=1.5)
    world = ScriptedWorld(cfg)
    person = world.person
    gripper = FakeGripper(holds=lambda: person.probe() is not None)
    cameras = make_cameras(cfg.cameras, world=world)
    right = cameras[1]
    opened = right.open

    def open_late() -> None:
        opened()
        right._next_s += offset_s  # type: ignore[attr-defined]  (a free-running camera's phase)

    right.open = open_late  # type: ignore[method-assign]
    cell = Cell(arm=arm, gripper=gripper, cameras=cameras, perceiver=ScriptedPerceiver(person, cfg.task, gripper),
                scene=person, world=world)
    records = RunRecords(tmp_path, cfg, command="test")
    return Runtime(cfg, cell, records), records


def test_cameras_that_never_pair_are_reported_out_of_sync_in_log_events_and_summary(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    period_s = 1.0 / 30.0
    rt, records = _offset_runtime(tmp_path, period_s / 2)  # 17 ms apart, the tolerance is 5 ms
    with caplog.at_level(logging.WARNING):
        code = asyncio.run(rt.run())
    records.close()
    assert code == ExitCode.TASK_FAILED
    summary = json.loads((tmp_path / "summary.json").read_text())
    failure = summary["trials"][0]["failure"]
    m = re.match(r"cameras out of sync by (\d+) ms", failure)
    assert m, failure
    assert abs(int(m.group(1)) - 17) <= 4
    assert "no hand-object pair" not in failure
    assert summary["cameras"]["sync_problem"].startswith("cameras out of sync by")
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    sync_events = [e for e in events if e["kind"] == "camera_sync"]
    assert sync_events and sync_events[0]["problem"].startswith("cameras out of sync by")
    assert any("cameras out of sync by" in r.getMessage() for r in caplog.records)


def test_the_simulated_views_are_exposed_at_one_instant() -> None:
    """Both views of the MuJoCo cell, read on their own threads while the CPU is busy, carry the
    same capture instant (wall clock and sim time), so the stereo sync pairs every frame."""
    from handover.config import HandoverConfig
    from sim.build import SimWorld

    cfg = load_config(None, ["sim.render_rgb=false", "sim.camera_fps=15"])
    cfg = cfg.model_copy(update={"cameras": cfg.cameras.model_copy(update={"views": [
        v.model_copy(update={"width": 320, "height": 240}) for v in cfg.cameras.views]})})
    assert isinstance(cfg, HandoverConfig)
    cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"object": "red_cup", "location": 1, "style": "sway"}),
                                 "run": cfg.run.model_copy(update={"seed": 1})})
    world = SimWorld(cfg)
    cameras = make_cameras(cfg.cameras, world=world)  # as the cell gets them
    frames: dict[str, list[CameraFrame]] = {c.name: [] for c in cameras}
    stop = threading.Event()

    def burn() -> None:  # another process's worth of load on the interpreter
        x = 0
        while not stop.is_set():
            x = (x * 31 + 7) % 1000003

    def read(cam) -> None:
        for _ in range(12):
            frames[cam.name].append(cam.read(5.0))

    burner = threading.Thread(target=burn, daemon=True)
    burner.start()
    try:
        for cam in cameras:
            cam.open()
        readers = [threading.Thread(target=read, args=(c,)) for c in cameras]
        for th in readers:
            th.start()
        for th in readers:
            th.join(30.0)
    finally:
        stop.set()
        for cam in cameras:
            cam.close()
        world.close()
    left, right = frames["left"], frames["right"]
    assert len(left) == len(right) == 12
    sync = StereoSync([c.calibration for c in cameras], cfg.cameras.sync_tolerance_s)
    by_t = {f.t_s: f for f in right}
    for f in left:
        partner = by_t.get(f.t_s)
        assert partner is not None, "a left frame without a right frame of the same instant"
        assert partner.truth["t_sim_s"] == f.truth["t_sim_s"]
    for lf, rf in zip(left, right):
        sync.push(lf)
        sync.push(rf)
    assert sync.paired == 12 and sync.unmatched == 0
