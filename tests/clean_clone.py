"""The clean-clone ``make demo`` check, its install started in the background when the session starts.

Installing a fresh ``.venv`` takes about two minutes of mostly one core (unpacking torch and
mediapipe); run in line it was the suite's longest test by far. ``tests/conftest.py`` starts the
clone and ``make .venv/.installed`` (``make demo``'s prerequisite) as soon as collection has
finished and moves the test to the end of the run, which waits for the install and then runs
``make demo`` itself in the clone: the same clone, the same Makefile, the same assertions, with
the rest of the suite running beside the install.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NODE_ID = "tests/test_quickstart.py::test_make_demo_on_a_clean_clone"
# git clone, then the install (make .venv/.installed), on a busy machine.
TIMEOUT_S = 600.0


@dataclass
class DemoRun:
    """A ``git clone`` + ``make .venv/.installed`` running in ``workdir``; ``finish`` blocks until
    it is done, ``demo`` then runs ``make demo`` in the clone."""

    workdir: Path
    proc: subprocess.Popen[bytes]

    @property
    def clone(self) -> Path:
        return self.workdir / "clone"

    def finish(self, timeout_s: float = TIMEOUT_S) -> tuple[int, str, str]:
        """(exit code, stdout, stderr) of the shell that cloned and installed.
        Raises ``subprocess.TimeoutExpired`` (after killing it) when it takes longer than ``timeout_s``."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise
        out = (self.workdir / "install.out").read_text(errors="replace")
        err = (self.workdir / "install.err").read_text(errors="replace")
        return self.proc.returncode, out, err

    def demo(self, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
        """``make demo`` in the clone once the install is done (blocks; the install is not redone)."""
        return subprocess.run(["make", "demo"], cwd=self.clone, capture_output=True, text=True, timeout=timeout_s)

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.workdir, ignore_errors=True)


def start() -> DemoRun:
    """Clone the committed tree into a fresh temporary folder and install there; returns at once."""
    workdir = Path(tempfile.mkdtemp(prefix="handover-clean-clone-"))
    # Only the install (`make demo`'s prerequisite, the same recipe) runs in the background, at
    # the lowest CPU priority, so the real-time tests beside it keep their cores; the demo's own
    # simulated handover runs in line at the end (``demo``), where it competes with no real-time
    # test (a MuJoCo trial beside the suite's MuJoCo tests made both abort on stale perception).
    script = f'git clone -q "{ROOT}" clone && cd clone && exec nice -n 19 make .venv/.installed'
    # Its output goes to files, not pipes: nobody reads a pipe until the end, and a full one
    # (64 KiB of pip's warnings) would stall the install.
    with open(workdir / "install.out", "wb") as out, open(workdir / "install.err", "wb") as err:
        proc = subprocess.Popen(["bash", "-c", script], cwd=workdir, stdout=out, stderr=err)
    return DemoRun(workdir, proc)


def can_run() -> bool:
    return shutil.which("git") is not None and (ROOT / ".git").exists()
