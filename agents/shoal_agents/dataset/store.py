"""The files of a dataset: the partial folder of a run and its leftovers, atomic fsynced writes
with their SHA-256, the completion marker (``manifest.json``) and ``load``, which refuses any
folder that is not complete."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import stat
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from shoal_agents.files import atomic_write

FORMAT = "shoal.multiagent/1"
MANIFEST = "manifest.json"
PARTIAL = ".partial-"
# The most episodes one dataset holds (both backends refuse more, before anything is written):
# metadata.json and the manifest list every seed, and one folder holds every episode's file.
MAX_EPISODES = 1_000_000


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
    """``write(f)`` into ``path`` atomically (``shoal_agents.files.atomic_write``: a temporary
    beside it, fsynced, ``os.replace``); the size. ``sums``, if given, gets the file's SHA-256
    under its name."""
    size = [0]

    def fill(f: Any) -> None:
        write(f)
        f.flush()
        size[0] = f.tell()

    atomic_write(path, fill)
    if sums is not None:
        sums[path.name] = sha256(path)
    return size[0]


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
    if not isinstance(manifest, dict):
        raise ValueError(f"{root / MANIFEST}: not a {FORMAT} manifest (a JSON "
                         f"{type(manifest).__name__}, not an object)")  # fmt: skip
    if manifest.get("format") != FORMAT or manifest.get("complete") is not True:
        raise ValueError(f"{root / MANIFEST}: not a complete {FORMAT} dataset")
    files, sums = manifest.get("files"), manifest.get("sha256")
    if not (isinstance(files, dict) and isinstance(sums, dict)):
        raise ValueError(f"{root / MANIFEST}: its files and sha256 must be JSON objects")
    if "metadata.json" not in files:
        raise ValueError(f"{root / MANIFEST}: does not list metadata.json")
    inside = root.resolve()
    for name, size in files.items():
        _check_name(root, name)
        f = root / name
        try:
            st = os.lstat(f)
        except OSError:
            st = None
        if st is not None and stat.S_ISLNK(st.st_mode):
            raise ValueError(f"{root} is not a dataset: {name} is a symbolic link")
        if st is None or not stat.S_ISREG(st.st_mode) or st.st_size != size:
            raise ValueError(f"{root} is not a complete dataset: {name} is missing or "
                             f"truncated (expected {size} bytes)")  # fmt: skip
        if f.resolve().parent != inside:
            raise ValueError(f"{root} is not a dataset: {name} is outside its folder")
        if not isinstance(sums.get(name), str):
            raise ValueError(f"{root} is damaged: {name} has no SHA-256 in {MANIFEST}")
        if verify and sha256(f) != sums[name]:
            raise ValueError(f"{root} is damaged: {name} does not match its SHA-256 in "
                             f"{MANIFEST}")  # fmt: skip
    try:
        meta = json.loads((root / "metadata.json").read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{root / 'metadata.json'} is unreadable: {err}") from None
    names = sorted((n for n in files if n != "metadata.json"), key=lambda n: int(n[8:-4]))
    if len(names) != manifest.get("episodes"):
        raise ValueError(f"{root / MANIFEST}: lists {len(names)} episodes, expected "
                         f"{manifest.get('episodes')}")  # fmt: skip
    eps = []
    for n in names:
        try:
            with open(root / n, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                eps.append(dict(z))
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
            why = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise ValueError(f"{root / n} is corrupt: {why}") from None
    return meta, eps


# What the writers name a dataset's files (``local._generate``, ``ray_backend``).
_NAME = re.compile(r"episode_[0-9]{4,}\.npz")


def _check_name(root: Path, name: object) -> None:
    """A manifest's file name must be one the writers give: no path, no other file."""
    if not (isinstance(name, str) and (name == "metadata.json" or _NAME.fullmatch(name))):
        raise ValueError(f"{root / MANIFEST}: lists {name!r}, not a file of a {FORMAT} "
                         "dataset")  # fmt: skip
