"""The Ray backend: ``generate_ray`` shards the episodes as Ray tasks over a cluster, records
each finished shard in a journal (``.progress.jsonl``) and resumes an interrupted run;
``scenario_ref`` and ``scenario_on_node`` carry a scenario to another node."""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import shoal
from shoal.formation import ANALYTIC
from tqdm import tqdm

from shoal_agents.dataset.episodes import Recipe, episode
from shoal_agents.dataset.local import finish
from shoal_agents.dataset.minari_view import follower_0, minari_id
from shoal_agents.dataset.signals import checkpoint, own_signals, signals_interrupt, signals_seen
from shoal_agents.dataset.store import (
    MANIFEST,
    MAX_EPISODES,
    DatasetWriteError,
    load,
    sha256,
    write_file,
)

PROGRESS = ".progress.jsonl"
PROGRESS_FORMAT = "shoal.dataset-progress/1"


def scenario_ref(scenario: str | os.PathLike[str]) -> tuple[str, str]:
    """How a task on another node gets the scenario: a preset by name, a file by its merged
    TOML (``Scenario.to_toml()``, which reproduces the world; the nodes need not share a
    filesystem)."""
    if isinstance(scenario, str) and scenario in shoal.scenario_presets():
        return ("preset", scenario)
    return ("toml", shoal.Scenario(scenario).to_toml())


@contextlib.contextmanager
def scenario_on_node(ref: tuple[str, str]) -> Iterator[str]:
    """The scenario argument on this node, for the block: the preset's name, or a private
    file holding the TOML, removed when the block ends however it ends (a Ray worker is
    stopped without running ``atexit``: nothing is left in the temporary folder)."""
    kind, value = ref
    if kind == "preset":
        yield value
        return
    fd, path = tempfile.mkstemp(prefix="shoal-scenario-", suffix=".toml")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(value)
        yield path
    finally:
        with contextlib.suppress(OSError):
            os.remove(path)


def _shard(
    ref: tuple[str, str], controller: str, seeds: list[int], recipe: Recipe | None = None
) -> dict[str, Any]:
    """A Ray task: the episodes of ``seeds``, each as the bytes of its ``.npz``."""
    from shoal_agents.cluster import node_id

    blobs = []
    with scenario_on_node(ref) as scenario:
        for s in seeds:
            buf = io.BytesIO()
            np.savez_compressed(buf, **episode(scenario, controller, s, recipe))
            blobs.append(buf.getvalue())
    return {"episodes": blobs, "node": node_id(), "pid": os.getpid()}


def _journal_line(f: Any, entry: dict[str, Any]) -> None:
    f.write(json.dumps(entry) + "\n")
    f.flush()
    os.fsync(f.fileno())


def _verified(multi: Path, ep: dict[str, Any]) -> bool:
    f = multi / ep["name"]
    return f.is_file() and f.stat().st_size == ep["size"] and sha256(f) == ep["sha256"]


def generate_ray(
    controller: str, episodes: int, seed: int, out: Path, *, scenario: str = "paper",
    address: str | None = None, workers: int | None = None,
    episodes_per_shard: int | None = None, minari_dataset: bool = True,
    progress: bool | None = None, recipe: Recipe | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Write the dataset of :func:`generate` with its episodes sharded as Ray tasks over the
    cluster :func:`shoal_agents.cluster.connect` reaches (``address``, ``RAY_ADDRESS`` or a
    local Ray), at most ``workers`` shards at once (default: the cluster's CPUs), spread over
    the nodes. Episode i has environment seed ``seed + i`` whichever node flies it: the arrays
    are those of the local backend, for any number of workers.

    Each finished shard's episode files are written atomically (temporary file, fsync,
    rename) and then recorded, with their sizes and SHA-256, in ``out/.progress.jsonl``. An
    interrupted run keeps its finished shards: re-running the same command verifies them
    (checksums), keeps them and generates the rest; a finished dataset is verified and left
    as it is. metadata.json, the Minari view and, last, ``multiagent/manifest.json`` (seeds,
    versions, checksums) are written when every shard is in. Raises ``ValueError`` for bad
    arguments or an ``out`` that is not this command's run, ``DatasetWriteError`` for I/O
    errors, ``Interrupted`` on SIGINT/SIGTERM (the finished shards stay). A signal while
    shards run stops the submissions and waits up to ``DRAIN_TIMEOUT_S`` for the shards in
    flight, which are kept too (a second signal: no wait); nothing is cancelled."""
    from shoal_agents.cluster import connect, require_ray

    if controller not in ANALYTIC:
        raise ValueError(f"controller must be one of {ANALYTIC}, got {controller!r}")
    recipe = recipe or Recipe()
    recipe.check(controller, str(scenario))
    for name, value in (("episodes", episodes), ("workers", workers or 1),
                        ("episodes_per_shard", episodes_per_shard or 1)):  # fmt: skip
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{name} must be an int ≥ 1, got {value!r}")
    if episodes > MAX_EPISODES:
        raise ValueError(f"episodes must be ≤ {MAX_EPISODES}, got {episodes}")
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"seed must be an int ≥ 0, got {seed!r}")
    ray = require_ray()
    out = Path(out).resolve()
    multi = out / "multiagent"
    header = {"format": PROGRESS_FORMAT, "controller": controller, "scenario": str(scenario),
              "seed": seed, "episodes": episodes, "minari": bool(minari_dataset),
              "recipe": recipe.to_dict()}  # fmt: skip
    ref = scenario_ref(scenario)  # ScenarioError before anything is written
    seeds = [seed + i for i in range(episodes)]
    done: dict[int, dict[str, Any]] = {}
    with signals_interrupt():
        try:
            journal_path = out / PROGRESS
            if out.exists():
                if not journal_path.is_file():
                    raise ValueError(f"{out} exists and is not an interrupted --backend ray run: "
                                     "datasets are never overwritten")  # fmt: skip
                lines = [json.loads(x) for x in journal_path.read_text().splitlines() if x]
                if not lines or lines[0] != header:
                    theirs = {k: v for k, v in (lines[0] if lines else {}).items()
                              if k != "format"}  # fmt: skip
                    raise ValueError(f"{out} holds a run with other arguments ({theirs}): "
                                     "re-run that command to resume it, or use another "
                                     "--out")  # fmt: skip
                for entry in lines[1:]:
                    for ep in entry.get("episodes", []):
                        if ep["index"] < episodes and _verified(multi, ep):
                            done[ep["index"]] = ep
                if (multi / MANIFEST).is_file() and len(done) == episodes:
                    load(out)  # every file against the manifest's checksums
                    return {"episodes": episodes, "out": str(out), "generated": 0,
                            "kept": episodes, "already_complete": True, "minari_id":
                            minari_id(controller, minari_dataset, str(scenario), recipe),
                            "nodes": []}  # fmt: skip
                with contextlib.suppress(FileNotFoundError):
                    (multi / MANIFEST).unlink()  # stale: the dataset is being completed
            else:
                for parent in (out.parent, *out.parent.parents):
                    if parent.exists():
                        if not parent.is_dir():
                            raise NotADirectoryError(errno.ENOTDIR, f"{parent} is not a "
                                                     "directory")  # fmt: skip
                        break
            checkpoint()  # a signal while the kept shards were verified
            with connect(address) as cluster:  # before anything is created: a bad address
                if not out.exists():  # leaves no folder behind
                    multi.mkdir(parents=True)
                    with open(journal_path, "w") as f:
                        _journal_line(f, header)
                with open(journal_path, "a") as journal:
                    nodes = _run_shards(ray, cluster, ref, controller, seeds, done, multi,
                                        journal, workers, episodes_per_shard,
                                        progress, recipe)  # fmt: skip
                files = {done[i]["name"]: done[i]["size"] for i in range(episodes)}
                sums = {done[i]["name"]: done[i]["sha256"] for i in range(episodes)}
                views = []
                if minari_dataset and controller == "adaptive_smc":
                    shutil.rmtree(out / "minari", ignore_errors=True)  # an interrupted attempt's
                    views = [follower_0(dict(np.load(multi / done[i]["name"])))
                             for i in range(episodes)]  # fmt: skip
                kept = episodes - nodes["generated"]
                result = finish(multi, out, controller, scenario, seeds, files, sums, views,
                                 minari_dataset, {"backend": "ray", "cluster": {
                                     "nodes": cluster.nodes, "cpus": cluster.cpus},
                                     "shard_nodes": nodes["nodes"]}, recipe)  # fmt: skip
        except OSError as err:
            where = str(err.filename) if err.filename else None
            raise DatasetWriteError(out, err, where) from err
    return {
        **result,
        "out": str(out),
        "generated": nodes["generated"],
        "kept": kept,
        "already_complete": False,
        "nodes": nodes["nodes"],
    }


# How long an interrupted run waits for its in-flight shards (a second signal: not at all).
DRAIN_TIMEOUT_S = 20.0


def _run_shards(
    ray: Any, cluster: Any, ref: tuple[str, str], controller: str, seeds: list[int],
    done: dict[int, dict[str, Any]], multi: Path, journal: Any, workers: int | None,
    episodes_per_shard: int | None, progress: bool | None, recipe: Recipe,
) -> dict[str, Any]:  # fmt: skip
    """Run the shards of the episodes not in ``done``; record each as it lands."""
    todo = [i for i in range(len(seeds)) if i not in done]
    width = workers or max(cluster.cpus, 1)
    size = episodes_per_shard or max(1, min(8, math.ceil(len(todo) / (2 * width))))
    n_shards = math.ceil(len(todo) / size)
    # Submitted lazily, at most `width` in flight: nothing is built per shard up front.
    queue = (todo[k : k + size] for k in range(0, len(todo), size))
    nxt = next(queue, None)
    task = ray.remote(num_cpus=1, max_retries=2, scheduling_strategy="SPREAD")(_shard)
    pending: dict[Any, list[int]] = {}
    nodes: list[str] = []
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(seeds), initial=len(done), unit="episode", disable=not show,
               desc=f"{controller} on {cluster.describe()}")  # fmt: skip
    finished = 0
    bar.set_postfix_str(f"shards 0/{n_shards}")
    drain_until: float | None = None
    # Signals are polled here, never raised: a ``KeyboardInterrupt`` raised inside
    # ``ray.wait``/``ray.get`` can leave Ray's core worker mid-reply (a fatal check there, exit 1).
    with own_signals():
        try:
            while pending or (nxt is not None and not signals_seen()):
                stop = signals_seen()
                if stop and drain_until is None:  # stop submitting; let the in-flight land
                    drain_until = time.monotonic() + DRAIN_TIMEOUT_S
                if drain_until is not None and (len(stop) > 1
                                                or time.monotonic() > drain_until):  # fmt: skip
                    break  # a second signal, or the drain's time is up: leave the rest
                while nxt is not None and not stop and len(pending) < width:
                    pending[task.remote(ref, controller, [seeds[i] for i in nxt], recipe)] = nxt
                    nxt = next(queue, None)
                # A short timeout, so that a signal (a flag) is seen within it.
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.1)
                for obj in ready:
                    idx = pending.pop(obj)
                    r = ray.get(obj)
                    entries: list[dict[str, Any]] = []
                    for i, blob in zip(idx, r["episodes"], strict=True):
                        name = f"episode_{i:04d}.npz"
                        sums: dict[str, str] = {}
                        size_i = write_file(multi / name, lambda f, b=blob: f.write(b), sums)
                        entries.append({"index": i, "name": name, "seed": seeds[i],
                                        "size": size_i, "sha256": sums[name]})  # fmt: skip
                    # The shard counts as done once its line is in the journal, after its files.
                    _journal_line(journal, {"shard": idx[0], "episodes": entries,
                                            "node": r["node"]})  # fmt: skip
                    for e in entries:
                        done[e["index"]] = e
                    nodes.append(r["node"])
                    finished += 1
                    bar.update(len(idx))
                    bar.set_postfix_str(f"shards {finished}/{n_shards}")
        finally:
            bar.close()
    if signals_seen():
        # Tasks still in flight are not cancelled: cancelling (or shutting Ray down) while
        # their replies are on the way can trip a fatal check in Ray's core worker. They are
        # dropped with the driver's connection; their shards are not in the journal.
        checkpoint()
    return {"generated": len(todo), "nodes": nodes}
