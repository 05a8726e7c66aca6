"""Suite-wide hygiene: every test leaves the root logger as it found it.

The CLI's entry points install a console handler on ``sys.stderr``, which under pytest is the
test's capture file; pytest closes it when the test ends, and every later log record (from the
next test, or from a control thread still winding down) then printed a "Logging error" traceback
into CI's output instead of its message.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True)
def _restore_root_logger() -> Iterator[None]:
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    for h in list(root.handlers):
        if h not in handlers:
            root.removeHandler(h)
            h.close()
    for h in handlers:
        if h not in root.handlers:
            root.addHandler(h)
    root.setLevel(level)
