"""Ray for shoal-agents: connecting to a cluster, describing it, shipping files to its nodes.

Every Ray backend (``train --backend rllib``, ``dataset --backend ray``, ``leaderboard
--backend ray``, ``sweep``) connects through :func:`connect`:

- ``address`` given (``--address``; ``auto`` or ``HOST:PORT``), else the
  ``RAY_ADDRESS`` environment variable: that running cluster (``ray start --head`` on one
  machine, ``ray start --address HEAD:6379`` on the others);
- neither: a local Ray instance of its own on this machine's CPUs (``ray.init(address=
  "local")``: never another process's cluster running on the same machine), shut down
  afterwards;
- Ray already initialised in this process (a test's ``ray.cluster_utils.Cluster``, a notebook):
  used as it is and left running.

Every node must have the same ``shoal`` and ``shoal-agents`` installed (the compiled core
cannot be shipped by Ray's runtime environments). Files a task needs — a scenario TOML, a
trained model with the files it is read with (an ``.onnx``'s contract) — are shipped by
value (:func:`pack_file`): the nodes need not share a filesystem. A node writes them into a
private temporary folder only while it loads them (:func:`unpacked`), and removes it.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import shutil
import tarfile
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

log = logging.getLogger(__name__)

EXTRA = "pip install 'shoal-agents[ray]'"


def require_ray() -> ModuleType:
    """``import ray``, or a ``ValueError`` saying how to install it."""
    try:
        import ray
    except ImportError as err:
        raise ValueError(f"the Ray backends need Ray ({err}): {EXTRA}") from None
    return ray


@dataclass(frozen=True)
class ClusterInfo:
    """What :func:`connect` connected to."""

    address: str | None  # None: a local instance started for this command
    nodes: int
    cpus: int
    started_here: bool

    def describe(self) -> str:
        where = "local Ray" if self.address is None else f"Ray at {self.address}"
        plural = "s" if self.nodes != 1 else ""
        return f"{where}: {self.nodes} node{plural}, {self.cpus} CPUs"


def _alive_nodes(ray: ModuleType) -> list[dict[str, Any]]:
    return [n for n in ray.nodes() if n.get("Alive")]


def cluster_info(address: str | None = None, started_here: bool = False) -> ClusterInfo:
    """Nodes and CPUs of the cluster this process is connected to."""
    ray = require_ray()
    nodes = _alive_nodes(ray)
    cpus = int(sum(n.get("Resources", {}).get("CPU", 0) for n in nodes))
    return ClusterInfo(address, len(nodes), cpus, started_here)


@contextlib.contextmanager
def connect(address: str | None = None, *, num_cpus: int | None = None) -> Iterator[ClusterInfo]:
    """Connect to Ray for the block (see the module docs); ``num_cpus`` caps a local instance.
    Raises ``ValueError`` naming the address when there is no cluster there."""
    ray = require_ray()
    if ray.is_initialized():
        yield cluster_info(address)
        return
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is not None:
        _probe(address)
    kwargs: dict[str, Any] = {
        "logging_level": logging.WARNING,
        "include_dashboard": False,
        # The workers' deprecation chatter (RLlib's own) is not the user's business.
        "runtime_env": {"env_vars": {"PYTHONWARNINGS": "ignore::DeprecationWarning"}},
    }
    if address is None:
        kwargs["num_cpus"] = num_cpus
    try:
        # "local": a new Ray instance of this command's own. ``address=None`` would attach to
        # any cluster already running on this machine (another command's, a test's).
        ray.init(address="local" if address is None else address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"cannot connect to a Ray cluster at {address!r}: {first}") from None
    try:
        for name in ("ray", "ray.tune", "ray.rllib"):
            logging.getLogger(name).setLevel(logging.ERROR)
        info = cluster_info(address, started_here=True)
        log.info("%s", info.describe())
        yield info
    finally:
        ray.shutdown()


def _probe(address: str, timeout: float = 5.0) -> None:
    """A ``ValueError`` at once if nothing accepts connections at ``HOST:PORT`` (Ray itself
    retries such an address for minutes). Other forms (``auto``) are left to Ray."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or not host or "/" in host:
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as err:
        why = err.strerror or type(err).__name__
        raise ValueError(
            f"cannot connect to a Ray cluster at {address!r}: {why} (is `ray start "
            "--head` running there?)"
        ) from None


# ---- files shipped by value ------------------------------------------------------------------


@dataclass(frozen=True)
class PackedFile:
    """A file or folder's bytes, shipped to whichever node runs a task: ``is_dir``, a tar (of
    a folder, or of a file and the files it needs beside it) to unpack into a folder."""

    name: str
    data: bytes
    is_dir: bool

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.data).hexdigest()


def companions(path: str | os.PathLike[str]) -> list[Path]:
    """The files ``path`` is read with, shipped beside it: an exported ``.onnx``'s contract
    (``.json``: required, the model does not load without it); an SB3 ``.zip``'s
    ``config.json``, where ``train`` wrote one (older models record their task there). An
    ``.onnx.data`` beside an ``.onnx`` is never one: Shoal loads self-contained models only
    (``deploy.load_onnx`` says to export it again)."""
    p = Path(path)
    if p.suffix == ".onnx":
        contract = p.with_suffix(".json")
        if not contract.is_file():
            raise ValueError(f"{contract}: the contract is missing; export writes it beside "
                             f"the model, and {p.name} travels with it")  # fmt: skip
        return [contract]
    if p.suffix == ".zip" and p.with_name("config.json").is_file():
        return [p.with_name("config.json")]
    return []


def _tar_member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mode = len(data), 0o600
    tar.addfile(info, io.BytesIO(data))


def pack_file(path: str | os.PathLike[str]) -> PackedFile:
    """The bytes of ``path``: a folder as an uncompressed tar; a file with its
    :func:`companions` as a tar of their bytes (what a link points to, each read once), which
    unpack side by side; any other file as it is."""
    p = Path(path)
    if p.is_dir():
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w") as tar:
            tar.add(p, arcname=p.name)
        return PackedFile(p.name, buf.getvalue(), True)
    beside = companions(p)
    if not beside:
        return PackedFile(p.name, p.read_bytes(), False)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for f in (p, *beside):
            _tar_member(tar, f.name, f.read_bytes())
    return PackedFile(p.name, buf.getvalue(), True)


#: A node's private folders: ``shoal-agents-<pid>-…`` in its temporary folder.
UNPACK_PREFIX = "shoal-agents-"
#: A folder left by a process that is gone (killed while it loaded) is removed by the next
#: unpack on the node once it is this old (s): never one another process is still filling.
STALE_AFTER_S = 60.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True


def sweep_stale(root: str | os.PathLike[str] | None = None, *, older_than: float = STALE_AFTER_S,
                now: float | None = None) -> list[Path]:  # fmt: skip
    """Remove the :func:`unpacked` folders of ``root`` (default: the temporary folder) whose
    process is gone and that are older than ``older_than`` seconds, this user's only; returns
    those removed."""
    import time

    base = Path(tempfile.gettempdir() if root is None else root)
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(base.iterdir())
    except OSError:
        return removed
    for d in entries:
        pid = d.name[len(UNPACK_PREFIX) :].partition("-")[0]
        if not (d.name.startswith(UNPACK_PREFIX) and pid.isdigit()):
            continue
        try:
            st = d.lstat()
        except OSError:
            continue
        if (not d.is_dir() or d.is_symlink() or st.st_uid != os.getuid()
                or now - st.st_mtime < older_than or _alive(int(pid))):  # fmt: skip
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


@contextlib.contextmanager
def unpacked(packed: PackedFile) -> Iterator[Path]:
    """``packed`` on this node for the block: written into a private temporary folder
    (``shoal-agents-<pid>-…``), the path of the file or folder yielded, the folder removed when
    the block ends, however it ends. What is loaded from it must be read in the block (every
    policy loader reads its files whole). Folders that killed processes left behind are swept
    first (:func:`sweep_stale`)."""
    sweep_stale()
    root = Path(tempfile.mkdtemp(prefix=f"{UNPACK_PREFIX}{os.getpid()}-"))
    try:
        if packed.is_dir:
            with tarfile.open(fileobj=io.BytesIO(packed.data), mode="r") as tar:
                tar.extractall(root, filter="data")
        else:
            (root / packed.name).write_bytes(packed.data)
        yield root / packed.name
    finally:
        shutil.rmtree(root, ignore_errors=True)


def node_id() -> str:
    """The Ray node this code runs on (inside a task or actor)."""
    ray = require_ray()
    return str(ray.get_runtime_context().get_node_id())


def gather(jobs: dict[Any, Any], on_result: Callable[[Any, Any], None], bar: Any) -> None:
    """Wait for every Ray task of ``jobs`` (object ref → key), calling ``on_result(key,
    result)`` as each lands and ticking ``bar``; if anything interrupts, the tasks still
    pending are cancelled, and the bar is closed either way. A task that failed with one of
    Shoal's one-line errors (a ``ValueError``: a policy that fails in flight, a model that
    does not load on the node) raises that error here, as the local backends would, not Ray's
    wrapper with the node's traceback."""
    ray = require_ray()
    from ray.exceptions import RayTaskError

    pending = list(jobs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for obj in ready:
                try:
                    result = ray.get(obj)
                except RayTaskError as err:
                    cause = getattr(err, "cause", None)
                    if isinstance(cause, ValueError):
                        raise cause from None
                    raise
                on_result(jobs[obj], result)
                bar.update(1)
    except BaseException:
        for obj in pending:
            ray.cancel(obj, force=True)
        raise
    finally:
        bar.close()
