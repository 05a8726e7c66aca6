"""SIGINT and SIGTERM interrupt a run (exit 1, records kept) from the process's first instant.

Stdlib only, so the entry point installs the handlers before the heavy imports. Until the command
has a run folder to record the interruption in, a signal is held (``deliver`` raises it then): a
signal that came while the modules loaded or the config was read still ends the run with a valid
``summary.json``, instead of killing the process with no records (exit 143).
"""

from __future__ import annotations

import functools
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

_lock = threading.Lock()
_held = True
_pending: str | None = None
# The last signal raised as ``Interrupted`` and not yet taken (``take_raised``). CPython prints and
# drops an exception raised inside a finalizer (``__del__``, a weakref callback): a signal that
# lands in one ends nothing, and a run went on to its 10 s abort. What starts a run checks here.
_raised: str | None = None


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM before (or after) the runtime's own handlers: the run is interrupted."""


def _on_signal(signum: int, _frame: object) -> None:
    global _pending, _raised
    reason = f"signal {signal.Signals(signum).name}"
    with _lock:
        if _held:
            _pending = _pending or reason
            return
        _raised = reason
    raise Interrupted(reason)


def _quiet_about_interrupts(unraisable: sys.UnraisableHookArgs, *,
                            then: Callable[[sys.UnraisableHookArgs], object]) -> None:
    """A signal raised inside a finalizer is recorded in ``_raised`` and stops the run there; the
    traceback CPython would print for it says nothing to the user. Anything else goes to ``then``."""
    if isinstance(unraisable.exc_value, Interrupted):
        return
    then(unraisable)


def install() -> None:
    """Catch SIGINT and SIGTERM, holding them until ``deliver``. Never raises (off the main thread,
    an embedding program's handlers are kept)."""
    hook = sys.unraisablehook
    if getattr(hook, "func", None) is not _quiet_about_interrupts:  # installing twice wraps once
        sys.unraisablehook = functools.partial(_quiet_about_interrupts, then=hook)
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, _on_signal)
        except ValueError:  # not the main thread
            return


def deliver() -> None:
    """From now on a signal raises ``Interrupted`` at once; one held so far is raised here."""
    global _held, _pending
    with _lock:
        _held = False
        reason, _pending = _pending, None
    if reason is not None:
        raise Interrupted(reason)


@contextmanager
def deferred() -> Iterator[None]:
    """Hold signals for the block, then raise one that came meanwhile (if signals were being raised
    before it). For code that would swallow the exception: pydantic turns one raised inside a
    discriminator into a serializer warning, and the run went on as if no signal had come."""
    global _held
    with _lock:
        was_held, _held = _held, True
    try:
        yield
    finally:
        if not was_held:
            deliver()


def take_raised() -> str | None:
    """The reason of a signal raised as ``Interrupted`` since the last call, then forget it; None if
    none. Code still running after one was raised knows it was swallowed (see ``_raised``)."""
    global _raised
    with _lock:
        reason, _raised = _raised, None
    return reason
