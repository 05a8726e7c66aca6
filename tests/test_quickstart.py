"""The README's two set-up commands, on a clean clone of the committed tree."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.clean_clone import DemoRun, can_run

ROOT = Path(__file__).resolve().parent.parent


def test_readme_quickstart_has_exactly_the_two_commands() -> None:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block is not None
    commands = [line.split("#", 1)[0].strip() for line in block.group(1).splitlines() if line.strip()]
    assert commands == ["make demo", "make test"]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci


@pytest.mark.slow
def test_make_demo_on_a_clean_clone(clean_clone_demo: DemoRun) -> None:
    if not can_run():
        pytest.skip("not a git checkout")
    # `make test` itself is what runs this test, so the clone runs `make demo` (which builds the same
    # environment) and the test target's recipe is checked to exist. The clone and the install were
    # started when collection finished (tests/clean_clone.py); this waits for them, then runs the demo.
    rc, stdout, stderr = clean_clone_demo.finish()
    assert rc == 0, "the clean clone's install failed: " + stderr[-3000:]
    r = clean_clone_demo.demo()
    rc, stdout, stderr = r.returncode, r.stdout, r.stderr
    # The install and the run must work; whether this one simulated handover is delivered is the
    # benchmark's question (a failed trial exits 1, which make reports as 2), so either is accepted
    # here as long as the outcome, the scores and the run folder were printed.
    assert "trial 0: " in stdout and "G=" in stdout and "run folder:" in stdout, stdout[-3000:] + stderr[-3000:]
    delivered = "trial 0: delivered" in stdout
    assert rc == (0 if delivered else 2), stderr[-3000:]
    dry = subprocess.run(["make", "-n", "test"], cwd=clean_clone_demo.clone, capture_output=True, text=True, timeout=60)
    assert dry.returncode == 0 and "pytest" in dry.stdout
