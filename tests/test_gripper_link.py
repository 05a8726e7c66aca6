"""A whole handover in the scripted cell against the Robotiq URCap stand-in, and losing its link.

The cell is the real one ``build_cell`` makes (scripted cameras, person and perception, the
kinematic arm behind the real control thread) with ``gripper.type: robotiq_urcap`` pointed at the
loopback fake, which answers byte for byte as the URCap does (``ack``, ``VAR value``, no line end).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path

import pytest

from control.gripper.stroke import pos_from_width
from handover.app import Runtime
from handover.cell import build_cell
from handover.config import HandoverConfig, load_config
from core.errors import ExitCode, HardwareError
from handover.records import RunRecords
from tests.control.fake_urcap import FakeGripperBehaviour, FakeURCap


def scripted_urcap_config(port: int, *extra: str) -> HandoverConfig:
    return load_config(None, ["cameras.type=scripted", "perception.type=scripted", "robot.type=sim",
                              "gripper.type=robotiq_urcap", "gripper.host=127.0.0.1", f"gripper.port={port}",
                              "gripper.connect_timeout_s=0.5", "gripper.activate_timeout_s=2",
                              "scripted.delay_s=0.1", "task.no_object_timeout_s=3", *extra])


def start_fake(line_end: bytes) -> tuple[FakeURCap, list]:
    """The fake, and a holder for the cell's scripted person (whose probe says what the fingers meet)."""
    holder: list = []

    def object_pos() -> int | None:
        cfg, person = holder
        width = person.probe()
        return None if width is None else pos_from_width(width, cfg.gripper)

    return FakeURCap(FakeGripperBehaviour(line_end=line_end, object_pos_probe=object_pos)), holder


@pytest.mark.parametrize("line_end", [b"", b"\n"], ids=["urcap-bytes", "line-ended"])
def test_a_whole_scripted_handover_against_the_urcap(tmp_path: Path, line_end: bytes) -> None:
    srv, holder = start_fake(line_end)
    with srv:
        cfg = scripted_urcap_config(srv.port)
        cell = build_cell(cfg, clock=time.monotonic)
        holder[:] = [cfg, cell.scene]
        records = RunRecords(tmp_path, cfg, command="test")
        code = asyncio.run(Runtime(cfg, cell, records).run())
        records.close()
    trial = json.loads((tmp_path / "summary.json").read_text())["trials"][0]
    assert code == ExitCode.OK, trial
    assert trial["outcome"] == "delivered" and trial["scores"]["D"] == 1.0
    sets = [line for line in srv.lines if line.startswith("SET")]
    assert sets[:2] == ["SET ACT 0 ATR 0", "SET ACT 1"]
    assert any(line.startswith("SET POS 230") for line in sets) and any(line.startswith("SET POS 0") for line in sets)
    gripper_events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()
                      if '"gripper_result"' in x]
    grasps = [e for e in gripper_events if e["command"] == "grasp"]
    assert grasps and grasps[-1]["object"] is True  # the URCap reported the object (OBJ 2)


@pytest.mark.parametrize("state", ["approaching", "grasping"])
def test_losing_the_gripper_link_mid_trial_is_a_hardware_fault(tmp_path: Path, state: str) -> None:
    """The URCap dies while the arm approaches or the fingers close: the arm is stopped first, the run raises the
    gripper's HardwareError (exit 3), the trial is recorded as failed with that reason, and the
    state machine stops at once rather than going on without perception."""
    srv, holder = start_fake(b"")
    cfg = scripted_urcap_config(srv.port)
    cell = build_cell(cfg, clock=time.monotonic)
    holder[:] = [cfg, cell.scene]
    records = RunRecords(tmp_path, cfg, command="test")
    rt = Runtime(cfg, cell, records)
    order: list[str] = []
    arm_close = cell.arm.close
    cell.arm.close = lambda: (order.append("arm"), arm_close())  # type: ignore[method-assign]
    killed: list[float] = []

    def kill_when_approaching() -> None:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            task = rt._task
            if task is not None and task.state == state:
                srv.kill()
                killed.append(records._clock() - records._t0)
                return
            time.sleep(0.01)

    threading.Thread(target=kill_when_approaching, daemon=True).start()
    with pytest.raises(HardwareError, match="Robotiq"):
        asyncio.run(rt.run())
    records.close()
    srv.close()
    assert killed, f"the trial never reached {state}"
    assert order and order[0] == "arm"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["trials"]) == 1
    trial = summary["trials"][0]
    assert trial["outcome"] == "failed" and "Robotiq" in trial["failure"]
    assert "Robotiq" in summary["stopped_by"]
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    stop = next(e for e in events if e["kind"] == "stop_requested")
    assert "Robotiq" in stop["reason"]
    # At once: no state-machine transition after the fault was seen, and the arm stopped soon after.
    assert not [e for e in events if e["kind"] == "transition" and e["t_s"] > stop["t_s"]]
    arm_stopped = next(e for e in events if e["kind"] == "arm_stopped")
    assert arm_stopped["t_s"] - killed[0] < 1.0
