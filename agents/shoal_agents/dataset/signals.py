"""SIGINT and SIGTERM during a dataset run, as ``Interrupted`` at safe points.

A Python signal handler runs between any two bytecodes of the main thread. One that raises
lands inside whatever library code is running: raised inside ``zipfile`` while
``np.savez_compressed`` writes an episode, it leaves the archive's write handle open, and its
``close`` then raises ``ValueError("Can't close the ZIP file …")`` in place of the interrupt
(about 1 in 600 random signal times; a CI run's SIGTERM hit it). So the handler only records the
signal; ``Interrupted`` is raised where the parent waits (``interruptible``: blocked on a worker's
result, where nothing is half done) or at an explicit ``checkpoint``. A write in progress
finishes first (milliseconds), and the partial folder is then removed whole.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

HELD = {signal.SIGINT, signal.SIGTERM}


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM during ``generate``: a ``KeyboardInterrupt`` carrying the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _State:
    """The signals seen inside ``signals_interrupt`` (None outside it), whether one has been
    raised, and whether the main thread is at a point where raising is safe."""

    seen: list[int] | None = None
    raised = False
    interruptible = False


def _handler(signum: int, frame: object) -> None:
    seen = _State.seen
    if seen is None:  # a signal after the block ended, before the handler was restored
        return
    seen.append(signum)
    if _State.interruptible and not _State.raised:
        _State.raised = True
        raise Interrupted(signum)


@contextlib.contextmanager
def signals_interrupt() -> Iterator[None]:
    """Inside the block SIGINT and SIGTERM are recorded, and raised once as ``Interrupted`` at
    the next ``interruptible`` wait or ``checkpoint``; later signals are only recorded (the
    cleanup that follows is not itself interrupted). Handlers someone else installed are left
    alone, and outside the main thread nothing changes (both points then never raise)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for sig, default in ((signal.SIGINT, signal.default_int_handler),
                         (signal.SIGTERM, signal.SIG_DFL)):  # fmt: skip
        if signal.getsignal(sig) is default:
            previous[sig] = signal.signal(sig, _handler)
    _State.seen, _State.raised, _State.interruptible = [], False, False
    try:
        yield
    finally:
        _State.seen, _State.interruptible = None, False
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def own_signals() -> Iterator[None]:
    """Put ``signals_interrupt``'s handler back for the block (main thread only), whatever was
    installed meanwhile: a library initialised inside the run (Ray's driver) may install its
    own. The previous handlers are restored afterwards."""
    if threading.current_thread() is not threading.main_thread() or _State.seen is None:
        yield
        return
    previous = {sig: signal.signal(sig, _handler) for sig in HELD}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def signals_seen() -> list[int]:
    """The signals received so far inside ``signals_interrupt`` (for loops that poll)."""
    return list(_State.seen or [])


def checkpoint() -> None:
    """Raise ``Interrupted`` if a signal came and has not been raised yet."""
    seen = _State.seen
    if seen and not _State.raised:
        _State.raised = True
        raise Interrupted(seen[0])


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """A wait (on a future, a lock) where a signal raises at once: nothing is half written."""
    checkpoint()
    _State.interruptible = True
    try:
        yield
    finally:
        _State.interruptible = False


@contextlib.contextmanager
def defer_signals() -> Iterator[None]:
    """Around the pool's process starts: SIGINT and SIGTERM blocked in this thread, so the
    workers it starts inherit them blocked (a Ctrl-C to the process group while a worker is
    still importing, before its initializer ignores SIGINT, stays pending instead of printing a
    ``KeyboardInterrupt`` traceback). The parent's own pending signal is delivered (recorded)
    when the block ends, and raised then: a signal handled between a worker's fork-exec and the
    write of its start-up data would leave that worker unregistered (never killed)."""
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    checkpoint()
