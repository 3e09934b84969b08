"""The files of a dataset: the partial folder of a run and its leftovers, atomic fsynced writes
with their SHA-256, the completion marker (``manifest.json``) and ``load``, which refuses any
folder that is not complete."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "shoal.multiagent/1"
MANIFEST = "manifest.json"
PARTIAL = ".partial-"


class DatasetWriteError(OSError):
    """An OS error while writing a dataset; ``str()`` is one line: target and OS reason."""

    def __init__(self, out: Path, err: OSError, where: str | None = None) -> None:
        super().__init__(err.errno, err.strerror or str(err), str(out))
        self.where = where

    def __str__(self) -> str:
        at = f" ({self.where})" if self.where else ""
        return f"cannot write dataset {self.filename}: {self.strerror}{at}"


# ---- partial folders -----------------------------------------------------------------------


def is_partial(path: Path) -> bool:
    return path.name.startswith(".") and PARTIAL in path.name


def _pid_running(pid: int) -> bool:
    if pid == os.getpid():  # a recycled pid: the folder is not ours, we have not made it yet
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: running, as another user
        return True
    return True


def clean_partials(out: Path) -> tuple[list[str], list[str]]:
    """Remove the partial folders of ``out`` left by runs no longer running: (the removed
    folders, "folder: why it was kept" for the others)."""
    removed, kept = [], []
    prefix = f".{out.name}{PARTIAL}"
    for entry in out.parent.iterdir():
        if not entry.name.startswith(prefix) or not entry.is_dir():
            continue
        pid = entry.name[len(prefix) :].split("-", 1)[0]
        if pid.isdigit() and _pid_running(int(pid)):
            kept.append(f"{entry}: its run (pid {pid}) is still going")
            continue
        try:
            shutil.rmtree(entry)
        except OSError as err:
            kept.append(f"{entry}: cannot remove it ({err.strerror or err})")
        else:
            removed.append(str(entry))
    return removed, kept


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_file(path: Path, write: Any, sums: dict[str, str] | None = None) -> int:
    """``write(f)`` into ``path`` through ``path.tmp`` and ``os.replace``, fsynced; the size.
    ``sums``, if given, gets the file's SHA-256 under its name."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
            size = f.tell()
        if sums is not None:
            sums[path.name] = sha256(tmp)
        os.replace(tmp, path)
    except OSError as err:
        if err.filename is None or err.filename == str(tmp):
            err.filename = str(path)  # name the file being written in the error
        raise
    return size


def load(path: Path, *, verify: bool = True) -> tuple[dict[str, Any], list[dict[str, np.ndarray]]]:
    """Shoal's multi-agent format: (metadata, episodes). numpy only.

    ``path`` is the dataset folder or its ``multiagent/`` folder. Raises ``ValueError`` (naming
    the path) unless the folder is complete: a partial folder of an interrupted or running
    write, a missing ``manifest.json`` or a file that does not match it (its size, and with
    ``verify`` its SHA-256)."""
    path = Path(path)
    root = path / "multiagent" if (path / "multiagent").is_dir() else path
    for p in {path, root, root.parent if root.name == "multiagent" else root}:
        if is_partial(p.resolve()):
            raise ValueError(f"{p} is the partial folder of an interrupted or running dataset "
                             "write, not a dataset")  # fmt: skip
    if not root.is_dir():
        raise ValueError(f"{path} is not a dataset folder")
    try:
        manifest = json.loads((root / MANIFEST).read_text())
    except FileNotFoundError:
        msg = (f"{root} is not a complete dataset: no {MANIFEST} (its write was interrupted, "
               "or it was not written by shoal-agents)")  # fmt: skip
        raise ValueError(msg) from None
    except (OSError, ValueError) as err:
        raise ValueError(f"{root / MANIFEST} is unreadable: {err}") from err
    if manifest.get("format") != FORMAT or manifest.get("complete") is not True:
        raise ValueError(f"{root / MANIFEST}: not a complete {FORMAT} dataset")
    files = manifest.get("files", {})
    sums = manifest.get("sha256", {})
    for name, size in files.items():
        f = root / name
        if not f.is_file() or f.stat().st_size != size:
            raise ValueError(f"{root} is not a complete dataset: {name} is missing or "
                             f"truncated (expected {size} bytes)")  # fmt: skip
        if verify and name in sums and sha256(f) != sums[name]:
            raise ValueError(f"{root} is damaged: {name} does not match its SHA-256 in "
                             f"{MANIFEST}")  # fmt: skip
    meta = json.loads((root / "metadata.json").read_text())
    names = sorted(n for n in files if n.startswith("episode_"))
    if len(names) != manifest.get("episodes"):
        raise ValueError(f"{root / MANIFEST}: lists {len(names)} episodes, expected "
                         f"{manifest.get('episodes')}")  # fmt: skip
    eps = [dict(np.load(root / n)) for n in names]
    return meta, eps
