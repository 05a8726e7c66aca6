"""Suite-wide hygiene: every test leaves the root logger as it found it; the clean-clone check's
install runs in the background (``tests/clean_clone.py``).

The CLI's entry points install a console handler on ``sys.stderr``, which under pytest is the
test's capture file; pytest closes it when the test ends, and every later log record (from the
next test, or from a control thread still winding down) then printed a "Logging error" traceback
into CI's output instead of its message.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest

from tests import clean_clone

_DEMO_KEY = pytest.StashKey[clean_clone.DemoRun]()


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    # The clean clone's install runs in the background from the start (tests/clean_clone.py);
    # its test goes last, so it waits as little as possible.
    items.sort(key=lambda item: item.nodeid == clean_clone.NODE_ID)


def pytest_collection_finish(session: pytest.Session) -> None:
    if any(item.nodeid == clean_clone.NODE_ID for item in session.items) and clean_clone.can_run() \
            and not session.config.option.collectonly:
        session.config.stash[_DEMO_KEY] = clean_clone.start()


def pytest_unconfigure(config: pytest.Config) -> None:
    demo = config.stash.get(_DEMO_KEY, None)
    if demo is not None:
        demo.cleanup()


@pytest.fixture
def clean_clone_demo(request: pytest.FixtureRequest) -> clean_clone.DemoRun:
    """The clean clone with its install running in the background (started now if the session did not)."""
    demo = request.config.stash.get(_DEMO_KEY, None)
    if demo is None:
        demo = request.config.stash[_DEMO_KEY] = clean_clone.start()
    return demo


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
