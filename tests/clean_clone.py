"""The clean-clone ``make demo`` check, started in the background when the session starts.

Installing a fresh ``.venv`` takes about two minutes of mostly one core (unpacking torch and
mediapipe); run in line it was the suite's longest test by far. ``tests/conftest.py`` starts it
as soon as collection has finished and moves its test to the end of the run, which then waits
for it and checks what it printed: the same clone, the same ``make demo``, the same assertions,
with the rest of the suite running beside the install.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NODE_ID = "tests/test_quickstart.py::test_make_demo_on_a_clean_clone"
# git clone, then make demo (the install and one simulated handover), on a busy machine.
TIMEOUT_S = 600.0


@dataclass
class DemoRun:
    """A ``git clone`` + ``make demo`` running in ``workdir``; ``finish`` blocks until it is done."""

    workdir: Path
    proc: subprocess.Popen[str]

    @property
    def clone(self) -> Path:
        return self.workdir / "clone"

    def finish(self, timeout_s: float = TIMEOUT_S) -> tuple[int, str, str]:
        """(exit code, stdout, stderr) of the shell that cloned and ran ``make demo``.
        Raises ``subprocess.TimeoutExpired`` (after killing it) when it takes longer than ``timeout_s``."""
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()
            raise
        return self.proc.returncode, out, err

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()
        shutil.rmtree(self.workdir, ignore_errors=True)


def start() -> DemoRun:
    """Clone the committed tree into a fresh temporary folder and run ``make demo`` there; returns at once."""
    workdir = Path(tempfile.mkdtemp(prefix="handover-clean-clone-"))
    # At the lowest CPU priority: the install takes only what the suite leaves idle, so the
    # real-time tests beside it keep their cores (its own demo trial may then abort; the test
    # accepts either outcome, as it always has).
    script = f'git clone -q "{ROOT}" clone && cd clone && exec nice -n 19 make demo'
    proc = subprocess.Popen(["bash", "-c", script], cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    return DemoRun(workdir, proc)


def can_run() -> bool:
    return shutil.which("git") is not None and (ROOT / ".git").exists()
