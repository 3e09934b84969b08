"""The local backend's process pool: workers that die with their parent and leave Ctrl-C to it
(the parent's side of the signals: ``signals``), and the workers' job, which hands an episode's
arrays over in a file."""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from shoal_agents.dataset.episodes import Recipe, episode
from shoal_agents.dataset.signals import HELD


class WorkerDiedError(RuntimeError):
    """An episode worker died (killed, out of memory, crashed): nothing was written."""


# ---- workers -------------------------------------------------------------------------------


def _exit_with_parent(parent_pid: int) -> None:
    parent = multiprocessing.parent_process()
    if parent is not None and parent.sentinel is not None:
        # Ready (EOF) as soon as the parent exits, however it exits.
        multiprocessing.connection.wait([parent.sentinel])
    else:  # not a spawned child: poll for being re-parented
        while os.getppid() == parent_pid:
            time.sleep(0.2)
    os._exit(1)


def worker_init(parent_pid: int) -> None:
    """Pool initializer: Ctrl-C is the parent's business; exit when the parent is gone. The
    worker was started with SIGINT and SIGTERM blocked (``signals.defer_signals``), so a Ctrl-C that
    reached it while it was still importing is pending: ignoring SIGINT discards it, then both
    are unblocked."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, HELD)
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True,
                     name="shoal-exit-with-parent").start()  # fmt: skip


def kill_workers(pool: ProcessPoolExecutor) -> None:
    # Python ≥ 3.14 has this; before, the executor's own process table.
    kill = getattr(pool, "kill_workers", None)
    if kill is not None:
        kill()
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        with contextlib.suppress(Exception):
            p.kill()
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(timeout=5)


def handoff(path: Path) -> Path:
    """Where a pool worker leaves the arrays of the episode file ``path`` for the parent."""
    return path.with_name(f".{path.stem}.raw.npz")


def episode_file(
    scenario: str, controller: str, seed: int, path: str, recipe: Recipe | None = None
) -> None:
    """A pool worker's job: fly ``episode(scenario, controller, seed, recipe)`` and hand its
    arrays to
    the parent through ``handoff(path)``, an uncompressed ``.npz`` in the partial folder (fast
    to write and read; the parent compresses them into ``path`` while the workers fly the next
    episodes). The arrays never cross the result pipe: a worker killed while sending a large
    result leaves half a message in that pipe, on which the pool's manager thread then blocks
    for ever (its write end is held open by the parent), hanging the parent's shutdown. The
    result here, ``None``, is one atomic write. An ``OSError`` names ``path``."""
    ep = episode(scenario, controller, seed, recipe)
    try:
        with open(handoff(Path(path)), "wb") as f:
            np.savez(f, **ep)
    except OSError as err:
        err.filename = path
        raise
