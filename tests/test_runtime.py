"""The runtime: the real threads and hand-offs with the scripted scene; shutdown stops the arm first."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from handover.app import Runtime
from handover.cell import Cell
from sim.config import ScriptedConfig
from handover.config import HandoverConfig, TaskConfig, load_config
from core.errors import ExitCode
from core.geometry import pose_from_vector
from handover.records import RunRecords
from perception.cameras.factory import make_cameras
from sim.scripted import ScriptedPerceiver, ScriptedPerson, ScriptedWorld
from tests.fakes import FakeArm, FakeGripper

ROOT = Path(__file__).resolve().parent.parent


class OrderedGripper(FakeGripper):
    def __init__(self, order: list[str], person: ScriptedPerson) -> None:
        super().__init__(holds=lambda: person.probe() is not None)
        self.order = order

    def close(self) -> None:
        self.order.append("gripper")


def make_runtime(tmp_path: Path, order: list[str], **scripted_kw) -> tuple[Runtime, FakeArm, RunRecords]:
    cfg = load_config(None, ["task.no_object_timeout_s=1.0", "scripted.delay_s=0.1", "cameras.type=scripted",
                             "perception.type=scripted"])
    cfg = cfg.model_copy(update={"scripted": cfg.scripted.model_copy(update=scripted_kw)})
    arm = FakeArm(pose_from_vector(cfg.task.home_pose), speed_mps=1.5)
    arm.close = lambda: order.append("arm")  # type: ignore[method-assign]
    world = ScriptedWorld(cfg)
    person = world.person
    gripper = OrderedGripper(order, person)
    cameras = make_cameras(cfg.cameras, world=world)
    for cam in cameras:
        orig = cam.close
        cam.close = lambda orig=orig, name=cam.name: (order.append(f"camera:{name}"), orig())  # type: ignore
    cell = Cell(arm=arm, gripper=gripper, cameras=cameras, perceiver=ScriptedPerceiver(person, cfg.task, gripper),
                scene=person, world=world)
    records = RunRecords(tmp_path, cfg, command="test")
    return Runtime(cfg, cell, records), arm, records


def test_scripted_cell_runs_end_to_end_through_the_threads(tmp_path: Path) -> None:
    order: list[str] = []
    rt, arm, records = make_runtime(tmp_path, order)
    code = asyncio.run(rt.run())
    records.close()
    assert code == ExitCode.OK
    summary = json.loads((tmp_path / "summary.json").read_text())
    trial = summary["trials"][0]
    assert trial["outcome"] == "delivered" and trial["scores"]["G"] == 1.0 and trial["scores"]["D"] == 1.0
    assert trial["d_mm"] is not None and trial["d_mm"] < 50
    assert summary["cameras"]["stereo_frames"] > 10
    assert summary["perception"]["frames"] > 10
    assert order[0] == "arm"  # the arm is stopped before anything else is closed


def test_a_release_that_leaves_the_object_lying_is_not_a_delivery(tmp_path: Path) -> None:
    """The arm let go at the delivery pose, but the scene sees the object fallen over: dropped, D = 0."""
    import dataclasses

    order: list[str] = []
    rt, _arm, records = make_runtime(tmp_path, order)
    person = rt.cell.scene
    measured = person.trial_metrics
    person.trial_metrics = lambda: dataclasses.replace(measured(), placed=False, d_mm=None)  # type: ignore[method-assign]
    code = asyncio.run(rt.run())
    records.close()
    trial = json.loads((tmp_path / "summary.json").read_text())["trials"][0]
    assert trial["outcome"] == "dropped" and "not resting on the table" in trial["failure"]
    assert code == ExitCode.TASK_FAILED  # the exit code agrees with the scored outcome
    assert trial["scores"]["G"] == 1.0 and trial["scores"]["D"] == 0.0 and trial["d_mm"] is None


def test_stop_request_mid_trial_stops_the_arm_first_and_keeps_records(tmp_path: Path) -> None:
    order: list[str] = []
    rt, arm, records = make_runtime(tmp_path, order, behaviour="never")

    async def main() -> ExitCode:
        run = asyncio.create_task(rt.run())
        await asyncio.sleep(0.5)
        rt.request_stop("signal SIGTERM")
        return await run

    code = asyncio.run(main())
    records.close()
    assert code == ExitCode.TASK_FAILED
    assert order[0] == "arm" and arm.holds >= 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["trials"][0]["failure"] == "interrupted: signal SIGTERM"
    kinds = [json.loads(line)["kind"] for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert kinds.index("stop_requested") < kinds.index("arm_stopped") < kinds.index("run_finished")


def test_sigterm_to_the_process_exits_1_with_records(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "handover", "run", "--out", str(out), "--set",
                             "scripted.behaviour=never", "--set", "cameras.type=scripted", "--set",
                             "perception.type=scripted"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (out / "events.jsonl").exists():
        time.sleep(0.1)
    time.sleep(1.5)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert "stop_requested" in kinds and "arm_stopped" in kinds and kinds[-1] == "run_finished"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials"][0]["outcome"] == "aborted"
    assert (out / "config.yaml").is_file()


def test_numpys_blas_runs_on_the_configured_threads_while_the_runtime_runs(tmp_path: Path) -> None:
    """run.blas_threads holds on the perception thread, where the matrix products are, and the
    library's own count comes back after the run."""
    from threadpoolctl import threadpool_info

    def blas_threads() -> list[int]:
        return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]

    before = blas_threads()
    assert before, "no BLAS library found under numpy"
    rt, _, records = make_runtime(tmp_path, [])
    rt.cfg = rt.cfg.model_copy(update={"run": rt.cfg.run.model_copy(update={"blas_threads": 1})})
    seen: list[list[int]] = []
    process = rt.cell.perceiver.process

    def spy(frame, T_base_tcp):  # type: ignore[no-untyped-def]
        seen.append(blas_threads())
        return process(frame, T_base_tcp)

    rt.cell.perceiver.process = spy  # type: ignore[method-assign]
    asyncio.run(rt.run())
    records.close()
    assert seen and all(s == [1] * len(before) for s in seen)
    assert blas_threads() == before
