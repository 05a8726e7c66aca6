"""Every error that reaches the operator, and its exit code. Each carries one sentence for the operator.

The error classes that more than one package raises or catches live here, on the ground floor, so
that raising ``InputError`` loads nothing but this module (errors private to one package, such as
``perception.cameras.base.EndOfStream`` or ``calibration.solver.SolveError``, stay with it).
"""

from __future__ import annotations

import enum
from pathlib import Path


class ExitCode(enum.IntEnum):
    OK = 0  # the handover(s) were done
    TASK_FAILED = 1  # a trial failed or was aborted, or the run was interrupted
    BAD_INPUT = 2  # bad config, arguments, files or recordings
    HARDWARE = 3  # a device is unreachable, faulted or stopped


class ConfigError(ValueError):
    """A config file or override is unusable. The message is one sentence for the operator (exit code 2)."""


class InputError(ValueError):
    """A file, recording or argument is unusable (exit code 2)."""


class NotAvailableError(InputError):
    """A capability that a later release brings; says so plainly (exit code 2)."""


class HardwareError(RuntimeError):
    """A device is unreachable, faulted or stopped. The message is one sentence with the fix.

    The CLI turns it into exit code 3 without a traceback.
    """


def missing_file_reason(path: str | Path) -> str | None:
    """Why ``path`` is not a readable file ("is a folder, not a file", "does not exist"), or None."""
    p = Path(path)
    if p.is_file():
        return None
    if p.is_dir():
        return "is a folder, not a file"
    return "does not exist"


def exit_code_for(exc: BaseException) -> ExitCode | None:
    """The exit code of an expected failure, or None for a bug (which keeps its traceback)."""
    if isinstance(exc, (ConfigError, InputError)):
        return ExitCode.BAD_INPUT
    if isinstance(exc, HardwareError):
        return ExitCode.HARDWARE
    return None


__all__ = ["ConfigError", "ExitCode", "HardwareError", "InputError", "NotAvailableError", "exit_code_for", "missing_file_reason"]
