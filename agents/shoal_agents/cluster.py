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
trained model — are shipped by value (:func:`pack_file`): the nodes need not share a
filesystem.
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
    """A file or folder's bytes (a tar for a folder), shipped to whichever node runs a task."""

    name: str
    data: bytes
    is_dir: bool

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.data).hexdigest()


def pack_file(path: str | os.PathLike[str]) -> PackedFile:
    """The bytes of ``path`` (a folder as an uncompressed tar; an exported ``.onnx`` as a tar
    of it and its contract ``.json``, which unpack side by side)."""
    p = Path(path)
    if p.is_dir() or (p.suffix == ".onnx" and p.with_suffix(".json").is_file()):
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w") as tar:
            tar.add(p, arcname=p.name)
            if not p.is_dir():
                tar.add(p.with_suffix(".json"), arcname=p.with_suffix(".json").name)
        return PackedFile(p.name, buf.getvalue(), True)
    return PackedFile(p.name, p.read_bytes(), False)


_unpacked: dict[str, Path] = {}


def unpack_file(packed: PackedFile) -> Path:
    """Where ``packed`` is on this node: unpacked once per process into a private temporary
    folder (removed when the process exits) and reused by later tasks."""
    key = packed.digest
    hit = _unpacked.get(key)
    if hit is not None and hit.exists():
        return hit
    root = Path(tempfile.mkdtemp(prefix="shoal-agents-"))
    import atexit

    atexit.register(shutil.rmtree, root, True)
    if packed.is_dir:
        with tarfile.open(fileobj=io.BytesIO(packed.data), mode="r") as tar:
            tar.extractall(root, filter="data")
    else:
        (root / packed.name).write_bytes(packed.data)
    _unpacked[key] = root / packed.name
    return root / packed.name


def node_id() -> str:
    """The Ray node this code runs on (inside a task or actor)."""
    ray = require_ray()
    return str(ray.get_runtime_context().get_node_id())


def gather(jobs: dict[Any, Any], on_result: Callable[[Any, Any], None], bar: Any) -> None:
    """Wait for every Ray task of ``jobs`` (object ref → key), calling ``on_result(key,
    result)`` as each lands and ticking ``bar``; if anything interrupts, the tasks still
    pending are cancelled, and the bar is closed either way."""
    ray = require_ray()
    pending = list(jobs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for obj in ready:
                on_result(jobs[obj], ray.get(obj))
                bar.update(1)
    except BaseException:
        for obj in pending:
            ray.cancel(obj, force=True)
        raise
    finally:
        bar.close()
