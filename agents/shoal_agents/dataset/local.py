"""The local backend: ``generate`` flies the episodes in a pool of processes on this machine;
``finish`` writes what closes a dataset (metadata.json, the Minari view, the manifest, last),
for both backends."""

from __future__ import annotations

import errno
import json
import os
import shutil
import sys
import tempfile
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import shoal
from shoal.formation import ANALYTIC
from tqdm import tqdm

from shoal_agents.dataset.episodes import Recipe, episode_seed
from shoal_agents.dataset.minari_view import follower_0, minari_id, write_minari
from shoal_agents.dataset.signals import (
    checkpoint,
    defer_signals,
    interruptible,
    signals_interrupt,
)
from shoal_agents.dataset.store import (
    FORMAT,
    MANIFEST,
    MAX_EPISODES,
    PARTIAL,
    DatasetWriteError,
    clean_partials,
    write_file,
)
from shoal_agents.dataset.workers import (
    WorkerDiedError,
    episode_file,
    handoff,
    kill_workers,
    worker_init,
)
from shoal_agents.version import versions


def generate(
    controller: str, episodes: int, seed: int, out: Path, *, scenario: str = "paper",
    workers: int = 2, minari_dataset: bool = True, recipe: Recipe | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Write the dataset to ``out`` (see the ``shoal_agents.dataset`` docstring), its episodes
    flown and recorded as ``recipe`` says (``Recipe``: exploration noise, the observation);
    raises ``ValueError`` for bad arguments, ``DatasetWriteError`` for I/O errors and
    ``Interrupted`` on SIGINT/SIGTERM."""
    if controller not in ANALYTIC:
        raise ValueError(f"controller must be one of {ANALYTIC}, got {controller!r}")
    recipe = recipe or Recipe()
    recipe.check(controller, str(scenario))
    if not (isinstance(episodes, int) and 1 <= episodes <= MAX_EPISODES):
        raise ValueError(f"episodes must be an int from 1 to {MAX_EPISODES}, got {episodes!r}")
    if workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}")
    out = Path(out).resolve()
    if out.exists():
        raise ValueError(f"{out} exists: datasets are never overwritten")
    shoal.Scenario(scenario)  # a bad scenario (ScenarioError) before anything is created
    with signals_interrupt():
        tmp: Path | None = None
        where: str | None = None
        try:
            for parent in (out.parent, *out.parent.parents):
                if parent.exists():
                    if not parent.is_dir():
                        raise NotADirectoryError(errno.ENOTDIR, f"{parent} is not a directory")
                    break
            out.parent.mkdir(parents=True, exist_ok=True)
            removed, stale = clean_partials(out)
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}{PARTIAL}{os.getpid()}-",
                                        dir=out.parent))  # fmt: skip
            result = _generate(controller, episodes, seed, out, tmp, scenario, workers,
                               minari_dataset, recipe)  # fmt: skip
            where = "renaming the finished folder into place"
            # mkdtemp's folder is private (0700); the finished dataset gets the usual mode.
            umask = os.umask(0)
            os.umask(umask)
            tmp.chmod(0o777 & ~umask)
            checkpoint()  # the last point where a signal still leaves nothing behind
            try:
                os.replace(tmp, out)
            except OSError as err:
                if out.exists():
                    raise ValueError(f"{out} appeared while writing: datasets are never "
                                     "overwritten") from err  # fmt: skip
                raise
        except OSError as err:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            if where is None and err.filename:
                at = Path(os.fsdecode(err.filename))
                if tmp is not None and at.is_relative_to(tmp):
                    where = f"writing {at.relative_to(tmp)}"
                elif at != out:
                    where = str(at)
            raise DatasetWriteError(out, err, where) from err
        except BaseException:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            raise
    return {**result, "out": str(out), "removed_partials": removed, "stale": stale}


def _generate(
    controller: str, episodes: int, seed: int, out: Path, tmp: Path, scenario: str,
    workers: int, minari_dataset: bool, recipe: Recipe,
) -> dict[str, Any]:  # fmt: skip
    seeds = [seed + i for i in range(episodes)]
    multi = tmp / "multiagent"
    multi.mkdir()
    files: dict[str, int] = {}
    sums: dict[str, str] = {}
    views: list[dict[str, Any]] = []  # follower_0 of each episode, for the Minari view
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                               initializer=worker_init, initargs=(os.getpid(),))  # fmt: skip
    try:
        # Futures rather than pool.map: map's generator cancels its futures from this thread when
        # interrupted, which races the executor's own clean-up of killed workers (Python 3.11).
        # Submitted lazily: at most `window` episodes queued or running at once.
        window = 2 * workers
        jobs: deque[Future[None]] = deque()

        def submit(i: int) -> None:
            name = f"episode_{i:04d}.npz"
            jobs.append(pool.submit(episode_file, scenario, controller, seeds[i],
                                    str(multi / name), recipe))  # fmt: skip

        with defer_signals():  # submit() starts the worker processes
            for i in range(min(window, episodes)):
                submit(i)
        for i in tqdm(range(episodes), desc=f"{controller} episodes",
                      disable=not sys.stderr.isatty()):  # fmt: skip
            with interruptible():  # waiting: nothing is half written
                jobs.popleft().result()
            if i + window < episodes:
                submit(i + window)
            name = f"episode_{i:04d}.npz"
            raw_path = handoff(multi / name)
            with np.load(raw_path) as raw:
                ep = dict(raw)
            raw_path.unlink()
            if minari_dataset and controller == "adaptive_smc":
                views.append(follower_0(ep))
            files[name] = write_file(multi / name,
                                     lambda f, ep=ep: np.savez_compressed(f, **ep),
                                     sums)  # fmt: skip
    except BrokenProcessPool as err:
        msg = f"an episode worker died unexpectedly; nothing written to {out}"
        raise WorkerDiedError(msg) from err
    except BaseException:
        kill_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return finish(
        multi,
        tmp,
        controller,
        scenario,
        seeds,
        files,
        sums,
        views,
        minari_dataset,
        {"backend": "local", "workers": workers},
        recipe,
    )


def finish(
    multi: Path, root: Path, controller: str, scenario: str, seeds: list[int],
    files: dict[str, int], sums: dict[str, str], views: list[dict[str, Any]],
    minari_dataset: bool, run: dict[str, Any], recipe: Recipe,
) -> dict[str, Any]:  # fmt: skip
    """metadata.json, the Minari view (``root/minari``) and, last, the manifest."""
    compiled = shoal.Scenario(scenario)
    meta = {
        "format": FORMAT,
        "controller": controller,
        "scenario": scenario,
        "recipe": recipe.to_dict(),
        "scenario_toml": compiled.to_toml(),
        "seeds": seeds,
        "world_seeds": [episode_seed(s) for s in seeds],
        "agents": compiled.vehicle_names[1:],
        "action_limit": compiled.action_limit,
        "control_dt": compiled.control_dt,
        "versions": versions(),
    }
    text = (json.dumps(meta, indent=2) + "\n").encode()
    files["metadata.json"] = write_file(multi / "metadata.json", lambda f: f.write(text), sums)
    checkpoint()
    dataset_id = minari_id(controller, minari_dataset, scenario, recipe)
    if dataset_id is not None:
        write_minari(root, scenario, views, dataset_id, recipe)
        checkpoint()
    # The completion marker, last: load() refuses a folder without it.
    manifest = {"format": FORMAT, "complete": True, "episodes": len(seeds), "files": files,
                "sha256": sums, "seeds": seeds, "versions": meta["versions"],
                "run": run}  # fmt: skip
    blob = (json.dumps(manifest, indent=2) + "\n").encode()
    write_file(multi / MANIFEST, lambda f: f.write(blob))
    return {"episodes": len(seeds), "minari_id": dataset_id}
