"""The whole suite's rule for shared process state: a test module leaves SIGINT and SIGTERM
handled as it found them.

Tests run in one process, in file order. A handler one module leaves behind (``ray.init``
installs one for SIGTERM, and ``ray.shutdown`` does not remove it) changes what a signal does
in every module after it: the dataset's signal tests then ended pytest itself ("make:
Terminated"). So at each module's end, after its fixtures are torn down, the handlers are
compared with the session's start; a difference is restored and reported as that module's
error.
"""

from __future__ import annotations

import signal
from collections.abc import Generator

import pytest

WATCHED = (signal.SIGINT, signal.SIGTERM)
AT_START: dict[int, object] = {}


def pytest_sessionstart(session: pytest.Session) -> None:
    AT_START.update({sig: signal.getsignal(sig) for sig in WATCHED})


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> Generator:
    result = yield
    if nextitem is not None and nextitem.path == item.path:
        return result
    left = [signal.Signals(sig).name for sig, handler in AT_START.items()
            if signal.getsignal(sig) is not handler]  # fmt: skip
    for sig, handler in AT_START.items():
        signal.signal(sig, handler)
    if left:
        pytest.fail(f"{item.path.name} left handlers for {', '.join(left)} behind (restored)",
                    pytrace=False)  # fmt: skip
    return result
