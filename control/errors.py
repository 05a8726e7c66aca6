"""Errors that reach the operator as one sentence."""

from __future__ import annotations


class HardwareError(RuntimeError):
    """A device is unreachable, faulted or stopped. The message is one sentence with the fix.

    The CLI turns it into exit code 3 without a traceback.
    """
