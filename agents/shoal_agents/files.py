"""Results files written so that a reader never sees half of one: ``atomic_write`` (a temporary
file in the same folder, flushed and fsynced, then ``os.replace``d over the target: the old
file stays whole until the new one is), ``replace_set`` (several files that belong together:
every temporary written first, then the renames back to back with SIGINT and SIGTERM held, the
file a reader trusts — the one that names the others — last) and ``check_out_folder`` (a
results folder that can be created and written, checked before any work is done).

Every writer of results in shoal_agents goes through ``atomic_write`` (bench, export,
leaderboard, train, sweep, the dataset's files).
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

#: What ``atomic_write`` takes: the bytes, the text (UTF-8), or a function writing into the open
#: binary file (``fig.savefig(f, format="png")``, ``torch.save(blob, f)``).
Content = bytes | str | Callable[[IO[bytes]], object]
HELD = (signal.SIGINT, signal.SIGTERM)


def _temporary(path: Path) -> tuple[int, Path]:
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    return fd, Path(name)


def _fill(fd: int, tmp: Path, content: Content) -> None:
    with os.fdopen(fd, "wb") as f:
        if isinstance(content, str):
            f.write(content.encode())
        elif isinstance(content, bytes | bytearray | memoryview):
            f.write(content)
        else:
            content(f)
        f.flush()
        os.fsync(f.fileno())
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp's 0600 → what open() would have made


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: The process's umask, read once at import (reading it sets it for an instant).
_UMASK = _umask()


def _named(err: OSError, path: Path, tmp: Path) -> OSError:
    """``err`` naming ``path`` (the file being written), not its temporary."""
    if err.filename is None or str(err.filename) == str(tmp):
        err.filename = str(path)
    return err


def _fsync_folder(folder: Path) -> None:
    """Make the renames in ``folder`` durable (where the platform allows opening a folder)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: Path | str, content: Content) -> Path:
    """Write ``content`` to ``path`` atomically: into a temporary file beside it (the same file
    system), flushed and fsynced, then ``os.replace``d over ``path``. A failed write (a full
    disk's ``ENOSPC``, an exception in ``content``, an interrupt) removes the temporary and
    leaves any old ``path`` as it was; the ``OSError`` names ``path``. Returns ``path``."""
    path = Path(path)
    fd, tmp = _temporary(path)
    try:
        _fill(fd, tmp, content)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise _named(err, path, tmp) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_folder(path.parent)
    return path


@contextlib.contextmanager
def held_signals() -> Iterator[None]:
    """SIGINT and SIGTERM recorded, not acted on, inside the block (main thread: a Python
    handler always runs there, whichever thread the signal reached); each is delivered again
    afterwards, to the handlers that were there before (a ``KeyboardInterrupt``, the default
    termination). Outside the main thread nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, _frame: seen.append(signum))
                for sig in HELD}  # fmt: skip
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        for sig in dict.fromkeys(seen):
            signal.raise_signal(sig)


def replace_set(files: list[tuple[Path, Content]]) -> None:
    """Write several files that belong together: every one into its temporary first (the slow
    part: an interrupt or a full disk there leaves every old file as it was), then the renames
    back to back in the order given, SIGINT and SIGTERM held meanwhile. Put last the file that
    ties the set together (the one recording the others' run id or digest): only a crash of the
    machine between two renames can leave a mixed set, and that record then says so."""
    made: list[tuple[Path, Path]] = []
    try:
        for path, content in files:
            path = Path(path)
            fd, tmp = _temporary(path)
            made.append((path, tmp))
            try:
                _fill(fd, tmp, content)
            except OSError as err:
                raise _named(err, path, tmp) from None
        with held_signals():
            for path, tmp in made:
                try:
                    os.replace(tmp, path)
                except OSError as err:
                    raise _named(err, path, tmp) from None
    finally:
        for _path, tmp in made:
            tmp.unlink(missing_ok=True)
    for folder in dict.fromkeys(p.parent for p, _ in made):
        _fsync_folder(folder)


def _existing_ancestor(path: Path, what: str) -> Path:
    """The nearest part of ``path`` that exists (``path`` itself if it does); a ``ValueError``
    if a part of it is a file, so nothing can be created under it."""
    probe = path
    while not probe.exists():
        if probe.is_symlink():
            raise ValueError(f"{what} {path}: {probe} is a broken symbolic link")
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if probe.exists() and not probe.is_dir():
        if probe == path:
            raise ValueError(f"{what} {path} exists and is not a folder")
        raise ValueError(f"{what} {path} cannot be created: {probe} is a file, not a folder")
    return probe


def check_out_folder(out: Path | str, what: str = "--out") -> Path:
    """``out`` as a results folder: it exists and is a folder, or it can be created (no part of
    it is a file); and a file can be created in it (or in the nearest folder of it that
    exists: a probe file is made and removed). A one-line ``ValueError`` naming ``what``
    otherwise. Nothing is left behind."""
    out = Path(out)
    base = _existing_ancestor(out, what)
    try:
        fd, probe = _temporary(base / "probe")
    except OSError as err:
        raise ValueError(f"{what} {out}: cannot write in {base} "
                         f"({err.strerror or err})") from None  # fmt: skip
    os.close(fd)
    probe.unlink(missing_ok=True)
    return out


def check_out_file(out: Path | str, what: str = "--out") -> Path:
    """``out`` as a file to (over)write: not a folder, its folder creatable and writable."""
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"{what} {out} is a folder, not a file")
    check_out_folder(out.parent, what=f"{what} {out}: its folder")
    return out
