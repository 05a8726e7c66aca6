"""The command line as a user meets it: exit codes and one-sentence errors, never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "handover", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_help_for_every_subcommand() -> None:
    for sub in ("run", "sim", "bench", "record", "doctor", "fsm"):
        r = cli(sub, "--help")
        assert r.returncode == 0 and "usage: handover " + sub in r.stdout


def test_bad_config_is_exit_2_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("task:\n  standoff_m: 3.0\n")
    r = cli("run", "--config", str(bad), "--out", str(tmp_path / "run"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert f"{bad}: task.standoff_m = 3.0" in r.stderr


def test_bad_set_is_exit_2() -> None:
    r = cli("doctor", "--set", "robot.type=ur6")
    assert r.returncode == 2 and "robot.type = 'ur6'" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("args,match", [
    (["sim", "--object", "teapot"], "--object 'teapot': not one of"),
    (["bench", "--locations", "4"], "--locations '4'"),
    (["bench", "--trials-per-config", "0"], "must be at least 1"),
    (["run", "--dry-run"], "--dry-run and --recording PATH go together"),
    (["run", "--viz", "--set", "cameras.type=scripted", "--set", "perception.type=scripted", "--out",
      "{tmp}/viz"], "--viz needs the rerun viewer"),
    (["record", "--out", "/nonexistent/rec", "--seconds", "-1"], "--seconds -1.0: must be positive"),
])
def test_bad_arguments_are_exit_2(args: list[str], match: str, tmp_path: Path) -> None:
    r = cli(*(a.replace("{tmp}", str(tmp_path)) for a in args))  # a fresh run folder: a used one is refused
    assert r.returncode == 2 and match in r.stderr and "Traceback" not in r.stderr


def test_fsm_diagram() -> None:
    r = cli("fsm", "--diagram")
    assert r.returncode == 0 and r.stdout.startswith("stateDiagram-v2") and "grasping --> retracting" in r.stdout
    # The set-down's phases are states of the table, so the diagram shows them.
    for edge in ("delivering --> lowering", "lowering --> unloading", "unloading --> releasing", "releasing --> homing"):
        assert edge in r.stdout


def test_console_scripts_are_installed() -> None:
    bindir = Path(sys.executable).parent
    for script in ("handover", "calibrate-handeye"):
        r = subprocess.run([str(bindir / script), "--help"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "usage:" in r.stdout


def test_doctor_on_the_simulated_cell_passes() -> None:
    r = cli("doctor")
    assert r.returncode == 0 and "FAIL" not in r.stdout


def test_doctor_on_an_unreachable_lab_cell_fails_fast_with_fixes() -> None:
    import time

    t0 = time.monotonic()
    r = cli("doctor", "--config", str(ROOT / "config" / "lab.yaml"), "--set", "robot.host=127.0.0.1",
            "--set", "gripper.host=127.0.0.1")
    assert r.returncode == 3 and "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 20
    lines = [line for line in r.stdout.splitlines() if line.startswith("FAIL")]
    assert any("robot" in line and "robot.host" in line for line in lines)
    assert any("gripper" in line and "63352" in line for line in lines)
    assert any("calibration" in line and "does not exist" in line for line in lines)
