"""Expert datasets from the analytic controllers.

``generate(controller, episodes, seed, out)`` writes, atomically (into a temporary folder
beside ``out``, renamed at the end; nothing is left behind if it fails or is interrupted, and
the next run removes what a SIGKILL leaves):

- ``out/multiagent/``: Shoal's own multi-agent format, loadable with numpy alone —
  ``metadata.json`` and ``episode_XXXX.npz`` with ``observations`` (T+1, L, D) float32,
  ``actions`` (T, L, A) float32 in the environment's normalised action space, ``commands``
  (T, L, A) the analytic command in physical units (N, N·m) as applied, ``rewards`` (T, L),
  ``terminations`` and ``truncations`` (T,), ``seed`` () and ``world_seed`` (); L = the
  followers, in vehicle order;
- ``out/minari/`` (``adaptive_smc`` only): a Minari dataset of the single-follower Gymnasium
  view (``shoal/Formation-v1``, whose agent is follower_0): episode i *is* multi-agent episode
  i's follower_0 — its observations, actions, rewards and episode ends, with the same seed —
  loadable offline with ``MINARI_DATASETS_PATH=out/minari`` and ``minari.load_dataset(id,
  download=False)``, or with ``load_minari(out)``.
Episodes are generated in parallel processes. Episode i has environment seed ``seed + i``: it
is the episode that ``shoal.formation_v1.parallel_env().reset(seed=seed + i)`` (every
follower) and ``gymnasium.make("shoal/Formation-v1").reset(seed=seed + i)`` (follower_0) fly,
on the world seed those environments derive from it (``episode_seed``).

Robustness (what a killed or failing run leaves behind):

- *Completion marker.* ``out/multiagent/manifest.json`` (every file of the multi-agent format
  with its size) is written last, through a temporary file and ``os.replace``, and the folder
  is then renamed into place. ``load`` refuses a folder without it, a folder whose files do not
  match it, and any ``.<name>.partial-<pid>-*`` folder, with a ``ValueError`` naming the path.
- *Signals.* While ``generate`` runs in the main thread, SIGINT and SIGTERM (if at their default
  dispositions) raise ``Interrupted`` (a ``KeyboardInterrupt`` carrying the signal number): the
  workers are killed, the partial folder is removed and the exception propagates; the CLI exits
  with 128 + the signal number (130, 143) and one line on stderr. While the pool starts its
  worker processes the signal is held back until they are all started (and so killed): a
  worker started but not yet handed its start-up data would otherwise outlive the run and print
  a traceback.
- *Workers die with their parent.* Each (spawned) worker starts with SIGINT and SIGTERM blocked
  (as CPython's resource tracker is started), then ignores SIGINT — the parent alone handles
  Ctrl-C, even one sent while the worker is still importing — and runs a daemon thread blocked
  on ``multiprocessing.parent_process()``'s sentinel, a pipe that the kernel closes whenever the
  parent exits, SIGKILL included; the thread then ``os._exit``s the worker. Portable, no polling
  and, unlike Linux's ``PR_SET_PDEATHSIG``, not tied to the thread that started the worker.
- *Small results.* Each worker hands its episode's arrays over in an uncompressed file in the
  partial folder and sends back nothing else; the parent compresses and writes the episode's
  file. A worker killed while sending a large result would leave half a message in the pool's
  result pipe, on which the pool's manager thread blocks for ever, and the parent's shutdown
  with it (seen once in 28 SIGTERMs when the arrays went through the pipe).
- *Leftovers.* A SIGKILLed run leaves its partial folder (it never loads). The next run for the
  same target removes every ``.<name>.partial-<pid>-*`` folder whose process ``<pid>`` is no
  longer running on this machine, and reports the others (``"stale"`` in the result).
- *I/O errors.* Any ``OSError`` (read-only or missing permissions, a parent that is a file, a
  full disk, …) is raised as ``DatasetWriteError``, an ``OSError`` whose message is one line
  naming the target and the OS reason; nothing is left behind.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import platform
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from importlib import metadata
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import shoal
from shoal.formation import FormationTask
from tqdm import tqdm

from shoal_agents.policies import ANALYTIC

FORMAT = "shoal.multiagent/1"
MANIFEST = "manifest.json"
PARTIAL = ".partial-"


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM during ``generate``: a ``KeyboardInterrupt`` carrying the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class DatasetWriteError(OSError):
    """An OS error while writing a dataset; ``str()`` is one line: target and OS reason."""

    def __init__(self, out: Path, err: OSError, where: str | None = None) -> None:
        super().__init__(err.errno, err.strerror or str(err), str(out))
        self.where = where

    def __str__(self) -> str:
        at = f" ({self.where})" if self.where else ""
        return f"cannot write dataset {self.filename}: {self.strerror}{at}"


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


def _worker_init(parent_pid: int) -> None:
    """Pool initializer: Ctrl-C is the parent's business; exit when the parent is gone. The
    worker was started with SIGINT and SIGTERM blocked (``_defer_signals``), so a Ctrl-C that
    reached it while it was still importing is pending: ignoring SIGINT discards it, then both
    are unblocked."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD)
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True,
                     name="shoal-exit-with-parent").start()  # fmt: skip


def _kill_workers(pool: ProcessPoolExecutor) -> None:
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


# ---- signals -------------------------------------------------------------------------------


# While not None, ``_signals_interrupt``'s handler records the signal here instead of raising.
_deferred: list[int] | None = None
_HELD = {signal.SIGINT, signal.SIGTERM}


@contextlib.contextmanager
def _defer_signals() -> Iterator[None]:
    """Hold an ``Interrupted`` back until the block is done, then raise it. Around the pool's
    process starts: a signal handled between a worker's fork-exec and the write of its start-up
    data would leave that worker unregistered (never killed) and reading an empty pipe. SIGINT
    and SIGTERM are also blocked in this thread meanwhile, so the workers it starts inherit them
    blocked: a Ctrl-C to the process group while a worker is still importing (before its
    initializer ignores SIGINT) stays pending instead of printing a ``KeyboardInterrupt``
    traceback. The parent's own pending signal is delivered when the block ends."""
    global _deferred
    _deferred = []
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        pending, _deferred = _deferred, None
    if pending:
        raise Interrupted(pending[0])


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """SIGINT and SIGTERM raise ``Interrupted`` once (inside ``_defer_signals``: when it ends);
    later ones are ignored so the cleanup that follows is not itself interrupted. Handlers
    someone else installed are left alone."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = False

    def handler(signum: int, frame: object) -> None:
        nonlocal fired
        if not fired:
            fired = True
            if _deferred is not None:
                _deferred.append(signum)
                return
            raise Interrupted(signum)

    previous = {}
    for sig, default in ((signal.SIGINT, signal.default_int_handler),
                         (signal.SIGTERM, signal.SIG_DFL)):  # fmt: skip
        if signal.getsignal(sig) is default:
            previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


# ---- partial folders -----------------------------------------------------------------------


def _is_partial(path: Path) -> bool:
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


def _clean_partials(out: Path) -> tuple[list[str], list[str]]:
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


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_file(path: Path, write: Any, sums: dict[str, str] | None = None) -> int:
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
            sums[path.name] = _sha256(tmp)
        os.replace(tmp, path)
    except OSError as err:
        if err.filename is None or err.filename == str(tmp):
            err.filename = str(path)  # name the file being written in the error
        raise
    return size


def _task(scenario: str, controller: str, learned: str | list[str]) -> FormationTask:
    task = FormationTask(scenario=scenario, num_envs=1, learned=learned)
    for name in task.learned:
        task.world.set_controller(name, controller)
    return task


def episode_seed(seed: int) -> int:
    """The world seed of the episode an environment reset with ``seed`` flies: the first draw
    of ``numpy.random.default_rng(seed)`` in [0, 2⁶³ − 1), as ``FormationEnv.reset``,
    ``formation_v1`` and ``FormationVecEnv`` draw it (tested against them)."""
    return int(np.random.default_rng(seed).integers(0, 2**63 - 1))


def episode(scenario: str, controller: str, seed: int) -> dict[str, np.ndarray]:
    """One expert episode of every follower, environment seed ``seed`` (module level so
    processes can run it)."""
    task = _task(scenario, controller, "all")
    world_seed = episode_seed(seed)
    task.reset([world_seed])
    obs, acts, cmds, rews, terms, truncs = [task.observations()[0]], [], [], [], [], []
    zeros = np.zeros((1, task.num_learned, task.action_dim))
    for _ in range(task.max_episode_steps):
        task.step(zeros)
        command = task.world.control_info()["command"][0, task.learned_idx]
        action = np.clip(command / task.limit, -1.0, 1.0)
        out = task.outcome()
        obs.append(task.observations()[0])
        acts.append(action)
        cmds.append(command)
        rews.append(out["reward"][0])
        terms.append(bool(out["terminated"][0]))
        truncs.append(bool(out["truncated"][0]))
        if terms[-1] or truncs[-1]:
            break
    return {
        "observations": np.array(obs, np.float32),
        "actions": np.array(acts, np.float32),
        "commands": np.array(cmds),
        "rewards": np.array(rews),
        "terminations": np.array(terms),
        "truncations": np.array(truncs),
        "seed": np.array(seed),
        "world_seed": np.array(world_seed),
    }


def _handoff(path: Path) -> Path:
    """Where a pool worker leaves the arrays of the episode file ``path`` for the parent."""
    return path.with_name(f".{path.stem}.raw.npz")


def _episode_file(scenario: str, controller: str, seed: int, path: str) -> None:
    """A pool worker's job: fly ``episode(scenario, controller, seed)`` and hand its arrays to
    the parent through ``_handoff(path)``, an uncompressed ``.npz`` in the partial folder (fast
    to write and read; the parent compresses them into ``path`` while the workers fly the next
    episodes). The arrays never cross the result pipe: a worker killed while sending a large
    result leaves half a message in that pipe, on which the pool's manager thread then blocks
    for ever (its write end is held open by the parent), hanging the parent's shutdown. The
    result here, ``None``, is one atomic write. An ``OSError`` names ``path``."""
    ep = episode(scenario, controller, seed)
    try:
        with open(_handoff(Path(path)), "wb") as f:
            np.savez(f, **ep)
    except OSError as err:
        err.filename = path
        raise


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("shoal", "shoal-agents", "numpy", "gymnasium", "minari"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[pkg] = metadata.version(pkg)
    return out


@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    """Minari reads its datasets' root from ``MINARI_DATASETS_PATH``: set it for the block."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _minari(tmp: Path, scenario: str, views: list[dict[str, Any]], dataset_id: str) -> None:
    """The single-follower view: each multi-agent episode's follower_0 (``views``), written
    as the episodes of ``shoal/Formation-v1`` (follower_0 learned, the other followers flown by
    the adaptive SMC in the core, as in the multi-agent episode) with their seeds."""
    import gymnasium
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=i,
            seed=int(v["seed"]),
            observations=v["observations"],
            actions=v["actions"],
            rewards=v["rewards"].tolist(),
            terminations=v["terminations"].tolist(),
            truncations=v["truncations"].tolist(),
        )
        for i, v in enumerate(views)
    ]
    with _minari_root(tmp / "minari"):
        env = gymnasium.make("shoal/Formation-v1", scenario=scenario)
        try:
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=env.spec,
                eval_env=env.spec,
                algorithm_name="adaptive_smc",
                author="Shoal",
                author_email="n/a (generated locally by shoal-agents)",
                code_permalink=f"shoal-agents {_versions().get('shoal-agents', '?')}: "
                "shoal_agents/dataset.py",
                description=f"adaptive_smc flying follower_0 of scenario {scenario!r} "
                "(shoal/Formation-v1); episode i is multi-agent episode i's follower_0",
            )
        finally:
            env.close()


def _follower_0(ep: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Follower_0's part of a multi-agent episode: the single-follower view."""
    view = {k: ep[k][:, 0] for k in ("observations", "actions", "rewards")}
    return {**view, **{k: ep[k] for k in ("terminations", "truncations", "seed")}}


def load_minari(path: Path) -> tuple[dict[str, Any], list[dict[str, np.ndarray]]]:
    """The Minari view of a dataset as ``load`` returns the multi-agent format: (metadata,
    episodes with ``observations`` (T+1, 1, D), ``actions`` (T, 1, A), ``rewards`` (T, 1),
    ``terminations``, ``truncations`` (T,) and ``seed``).

    ``path`` is a dataset folder written by ``generate``, its ``minari/`` folder, or a Minari
    dataset's own folder (the one holding ``data/``). Raises ``ValueError`` naming the path."""
    path = Path(path)
    candidates = [path, path / "data", *sorted(path.glob("minari/*/*/data")),
                  *sorted(path.glob("*/*/data"))]  # fmt: skip
    data = next((c for c in candidates if (c / "metadata.json").is_file()
                 and (c / "main_data.hdf5").is_file()), None)  # fmt: skip
    if data is None:
        raise ValueError(f"{path} holds no Minari dataset (written by shoal-agents dataset "
                         "--controller adaptive_smc)")  # fmt: skip
    for p in (path, data):
        if _is_partial(p.resolve()) or any(_is_partial(q) for q in p.resolve().parents):
            raise ValueError(f"{p} is inside the partial folder of an interrupted or running "
                             "dataset write, not a dataset")  # fmt: skip
    try:
        import minari

        ds = minari.MinariDataset(data)
        spec = ds.env_spec
        seeds = [m.get("seed") for m in ds.storage.get_episode_metadata(ds.episode_indices)]
        episodes = []
        for ep, seed in zip(ds.iterate_episodes(), seeds, strict=True):
            episodes.append({
                "observations": np.asarray(ep.observations, np.float32)[:, None],
                "actions": np.asarray(ep.actions, np.float32)[:, None],
                "rewards": np.asarray(ep.rewards)[:, None],
                "terminations": np.asarray(ep.terminations),
                "truncations": np.asarray(ep.truncations),
                "seed": np.array(-1 if seed is None else seed),
            })  # fmt: skip
    except ImportError as err:
        raise ValueError(f"reading {data} needs minari ({err})") from None
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"{data} is not a readable Minari dataset: {err}") from None
    meta = {
        "format": "minari",
        "controller": ds.storage.metadata.get("algorithm_name"),
        "scenario": (spec.kwargs if spec is not None else {}).get("scenario", "paper"),
        "dataset_id": ds.id,
        "seeds": [int(e["seed"]) for e in episodes],
        "agents": ["follower_0"],
        "path": str(data),
    }
    return meta, episodes


def generate(
    controller: str, episodes: int, seed: int, out: Path, *, scenario: str = "paper",
    workers: int = 2, minari_dataset: bool = True,
) -> dict[str, Any]:  # fmt: skip
    """Write the dataset to ``out`` (see the module docstring); raises ``ValueError`` for bad
    arguments, ``DatasetWriteError`` for I/O errors and ``Interrupted`` on SIGINT/SIGTERM."""
    if controller not in ANALYTIC:
        raise ValueError(f"controller must be one of {ANALYTIC}, got {controller!r}")
    if episodes < 1:
        raise ValueError(f"episodes must be ≥ 1, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}")
    out = Path(out).resolve()
    if out.exists():
        raise ValueError(f"{out} exists: datasets are never overwritten")
    with _signals_interrupt():
        tmp: Path | None = None
        where: str | None = None
        try:
            for parent in (out.parent, *out.parent.parents):
                if parent.exists():
                    if not parent.is_dir():
                        raise NotADirectoryError(errno.ENOTDIR, f"{parent} is not a directory")
                    break
            out.parent.mkdir(parents=True, exist_ok=True)
            removed, stale = _clean_partials(out)
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}{PARTIAL}{os.getpid()}-",
                                        dir=out.parent))  # fmt: skip
            result = _generate(controller, episodes, seed, out, tmp, scenario, workers,
                               minari_dataset)  # fmt: skip
            where = "renaming the finished folder into place"
            # mkdtemp's folder is private (0700); the finished dataset gets the usual mode.
            umask = os.umask(0)
            os.umask(umask)
            tmp.chmod(0o777 & ~umask)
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
    workers: int, minari_dataset: bool,
) -> dict[str, Any]:  # fmt: skip
    seeds = [seed + i for i in range(episodes)]
    multi = tmp / "multiagent"
    multi.mkdir()
    files: dict[str, int] = {}
    sums: dict[str, str] = {}
    views: list[dict[str, Any]] = []  # follower_0 of each episode, for the Minari view
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))  # fmt: skip
    try:
        # Futures rather than pool.map: map's generator cancels its futures from this thread when
        # interrupted, which races the executor's own clean-up of killed workers (Python 3.11).
        names = [f"episode_{i:04d}.npz" for i in range(episodes)]
        with _defer_signals():  # submit() starts the worker processes
            jobs: list[Future[None] | None] = [
                pool.submit(_episode_file, scenario, controller, s, str(multi / name))
                for s, name in zip(seeds, names, strict=True)
            ]
        for i in tqdm(range(episodes), desc=f"{controller} episodes",
                      disable=not sys.stderr.isatty()):  # fmt: skip
            job, jobs[i] = jobs[i], None
            assert job is not None
            job.result()
            raw_path = _handoff(multi / names[i])
            with np.load(raw_path) as raw:
                ep = dict(raw)
            raw_path.unlink()
            if minari_dataset and controller == "adaptive_smc":
                views.append(_follower_0(ep))
            files[names[i]] = _write_file(multi / names[i],
                                          lambda f, ep=ep: np.savez_compressed(f, **ep),
                                          sums)  # fmt: skip
    except BrokenProcessPool as err:
        msg = f"an episode worker died unexpectedly; nothing written to {out}"
        raise WorkerDiedError(msg) from err
    except BaseException:
        _kill_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return _finish(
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
    )


def _finish(
    multi: Path, root: Path, controller: str, scenario: str, seeds: list[int],
    files: dict[str, int], sums: dict[str, str], views: list[dict[str, Any]],
    minari_dataset: bool, run: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """metadata.json, the Minari view (``root/minari``) and, last, the manifest."""
    world = shoal.World(scenario)
    meta = {
        "format": FORMAT,
        "controller": controller,
        "scenario": scenario,
        "scenario_toml": world.scenario_toml,
        "seeds": seeds,
        "world_seeds": [episode_seed(s) for s in seeds],
        "agents": world.vehicle_names[1:],
        "action_limit": world.action_limit.tolist(),
        "control_dt": world.control_dt,
        "versions": _versions(),
    }
    text = (json.dumps(meta, indent=2) + "\n").encode()
    files["metadata.json"] = _write_file(multi / "metadata.json", lambda f: f.write(text), sums)
    dataset_id = _minari_id(controller, minari_dataset)
    if dataset_id is not None:
        _minari(root, scenario, views, dataset_id)
    # The completion marker, last: load() refuses a folder without it.
    manifest = {"format": FORMAT, "complete": True, "episodes": len(seeds), "files": files,
                "sha256": sums, "seeds": seeds, "versions": meta["versions"],
                "run": run}  # fmt: skip
    blob = (json.dumps(manifest, indent=2) + "\n").encode()
    _write_file(multi / MANIFEST, lambda f: f.write(blob))
    return {"episodes": len(seeds), "minari_id": dataset_id}


def load(path: Path, *, verify: bool = True) -> tuple[dict[str, Any], list[dict[str, np.ndarray]]]:
    """Shoal's multi-agent format: (metadata, episodes). numpy only.

    ``path`` is the dataset folder or its ``multiagent/`` folder. Raises ``ValueError`` (naming
    the path) unless the folder is complete: a partial folder of an interrupted or running
    write, a missing ``manifest.json`` or a file that does not match it (its size, and with
    ``verify`` its SHA-256)."""
    path = Path(path)
    root = path / "multiagent" if (path / "multiagent").is_dir() else path
    for p in {path, root, root.parent if root.name == "multiagent" else root}:
        if _is_partial(p.resolve()):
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
        if verify and name in sums and _sha256(f) != sums[name]:
            raise ValueError(f"{root} is damaged: {name} does not match its SHA-256 in "
                             f"{MANIFEST}")  # fmt: skip
    meta = json.loads((root / "metadata.json").read_text())
    names = sorted(n for n in files if n.startswith("episode_"))
    if len(names) != manifest.get("episodes"):
        raise ValueError(f"{root / MANIFEST}: lists {len(names)} episodes, expected "
                         f"{manifest.get('episodes')}")  # fmt: skip
    eps = [dict(np.load(root / n)) for n in names]
    return meta, eps


# ---- the Ray backend ---------------------------------------------------------------------

PROGRESS = ".progress.jsonl"
PROGRESS_FORMAT = "shoal.dataset-progress/1"


def scenario_ref(scenario: str | os.PathLike[str]) -> tuple[str, str]:
    """How a task on another node gets the scenario: a preset by name, a file by its merged
    TOML (``World.scenario_toml``, which reproduces the world; the nodes need not share a
    filesystem)."""
    if isinstance(scenario, str) and scenario in shoal.scenario_presets():
        return ("preset", scenario)
    return ("toml", shoal.World(scenario).scenario_toml)


_scenario_files: dict[str, str] = {}


def scenario_on_node(ref: tuple[str, str]) -> str:
    """The scenario argument for this node: the preset's name, or a private file holding the
    TOML (written once per process)."""
    kind, value = ref
    if kind == "preset":
        return value
    key = hashlib.sha256(value.encode()).hexdigest()
    path = _scenario_files.get(key)
    if path is None or not os.path.exists(path):
        fd, path = tempfile.mkstemp(prefix="shoal-scenario-", suffix=".toml")
        with os.fdopen(fd, "w") as f:
            f.write(value)
        import atexit

        atexit.register(_remove_quietly, path)
        _scenario_files[key] = path
    return path


def _remove_quietly(path: str) -> None:
    with contextlib.suppress(OSError):
        os.remove(path)


def _shard(ref: tuple[str, str], controller: str, seeds: list[int]) -> dict[str, Any]:
    """A Ray task: the episodes of ``seeds``, each as the bytes of its ``.npz``."""
    from shoal_agents.cluster import node_id

    scenario = scenario_on_node(ref)
    blobs = []
    for s in seeds:
        buf = io.BytesIO()
        np.savez_compressed(buf, **episode(scenario, controller, s))
        blobs.append(buf.getvalue())
    return {"episodes": blobs, "node": node_id(), "pid": os.getpid()}


def _journal_line(f: Any, entry: dict[str, Any]) -> None:
    f.write(json.dumps(entry) + "\n")
    f.flush()
    os.fsync(f.fileno())


def _verified(multi: Path, ep: dict[str, Any]) -> bool:
    f = multi / ep["name"]
    return f.is_file() and f.stat().st_size == ep["size"] and _sha256(f) == ep["sha256"]


def generate_ray(
    controller: str, episodes: int, seed: int, out: Path, *, scenario: str = "paper",
    address: str | None = None, workers: int | None = None,
    episodes_per_shard: int | None = None, minari_dataset: bool = True,
    progress: bool | None = None,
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
    errors, ``Interrupted`` on SIGINT/SIGTERM (the finished shards stay)."""
    from shoal_agents.cluster import connect, require_ray

    if controller not in ANALYTIC:
        raise ValueError(f"controller must be one of {ANALYTIC}, got {controller!r}")
    for name, value in (("episodes", episodes), ("workers", workers or 1),
                        ("episodes_per_shard", episodes_per_shard or 1)):  # fmt: skip
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{name} must be an int ≥ 1, got {value!r}")
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"seed must be an int ≥ 0, got {seed!r}")
    ray = require_ray()
    out = Path(out).resolve()
    multi = out / "multiagent"
    header = {"format": PROGRESS_FORMAT, "controller": controller, "scenario": str(scenario),
              "seed": seed, "episodes": episodes, "minari": bool(minari_dataset)}  # fmt: skip
    ref = scenario_ref(scenario)  # ScenarioError before anything is written
    seeds = [seed + i for i in range(episodes)]
    done: dict[int, dict[str, Any]] = {}
    with _signals_interrupt():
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
                            _minari_id(controller, minari_dataset), "nodes": []}  # fmt: skip
                with contextlib.suppress(FileNotFoundError):
                    (multi / MANIFEST).unlink()  # stale: the dataset is being completed
            else:
                for parent in (out.parent, *out.parent.parents):
                    if parent.exists():
                        if not parent.is_dir():
                            raise NotADirectoryError(errno.ENOTDIR, f"{parent} is not a "
                                                     "directory")  # fmt: skip
                        break
            with connect(address) as cluster:  # before anything is created: a bad address
                if not out.exists():  # leaves no folder behind
                    multi.mkdir(parents=True)
                    with open(journal_path, "w") as f:
                        _journal_line(f, header)
                with open(journal_path, "a") as journal:
                    nodes = _run_shards(ray, cluster, ref, controller, seeds, done, multi,
                                        journal, workers, episodes_per_shard,
                                        progress)  # fmt: skip
                files = {done[i]["name"]: done[i]["size"] for i in range(episodes)}
                sums = {done[i]["name"]: done[i]["sha256"] for i in range(episodes)}
                views = []
                if minari_dataset and controller == "adaptive_smc":
                    shutil.rmtree(out / "minari", ignore_errors=True)  # an interrupted attempt's
                    views = [_follower_0(dict(np.load(multi / done[i]["name"])))
                             for i in range(episodes)]  # fmt: skip
                kept = episodes - nodes["generated"]
                result = _finish(multi, out, controller, scenario, seeds, files, sums, views,
                                 minari_dataset, {"backend": "ray", "cluster": {
                                     "nodes": cluster.nodes, "cpus": cluster.cpus},
                                     "shard_nodes": nodes["nodes"]})  # fmt: skip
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


def _minari_id(controller: str, minari_dataset: bool) -> str | None:
    """The Minari view's id, None when there is none: the view is the adaptive SMC's (the
    expert of DAgger and of every env's info); other controllers get the multi-agent format
    only."""
    if minari_dataset and controller == "adaptive_smc":
        return f"shoal/formation-{controller.replace('_', '-')}-v1"
    return None


def _run_shards(
    ray: Any, cluster: Any, ref: tuple[str, str], controller: str, seeds: list[int],
    done: dict[int, dict[str, Any]], multi: Path, journal: Any, workers: int | None,
    episodes_per_shard: int | None, progress: bool | None,
) -> dict[str, Any]:  # fmt: skip
    """Run the shards of the episodes not in ``done``; record each as it lands."""
    todo = [i for i in range(len(seeds)) if i not in done]
    width = workers or max(cluster.cpus, 1)
    size = episodes_per_shard or max(1, min(8, math.ceil(len(todo) / (2 * width))))
    shards = [todo[k : k + size] for k in range(0, len(todo), size)]
    task = ray.remote(num_cpus=1, max_retries=2, scheduling_strategy="SPREAD")(_shard)
    pending: dict[Any, list[int]] = {}
    queue = list(shards)
    nodes: list[str] = []
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(seeds), initial=len(done), unit="episode", disable=not show,
               desc=f"{controller} on {cluster.describe()}")  # fmt: skip
    finished = 0
    bar.set_postfix_str(f"shards 0/{len(shards)}")
    try:
        while queue or pending:
            while queue and len(pending) < width:
                idx = queue.pop(0)
                pending[task.remote(ref, controller, [seeds[i] for i in idx])] = idx
            ready, _ = ray.wait(list(pending), num_returns=1)
            for obj in ready:
                idx = pending.pop(obj)
                r = ray.get(obj)
                entries = []
                for i, blob in zip(idx, r["episodes"], strict=True):
                    name = f"episode_{i:04d}.npz"
                    sums: dict[str, str] = {}
                    size_i = _write_file(multi / name, lambda f, b=blob: f.write(b), sums)
                    entries.append({"index": i, "name": name, "seed": seeds[i],
                                    "size": size_i, "sha256": sums[name]})  # fmt: skip
                # The shard counts as done once its line is in the journal, after its files.
                _journal_line(journal, {"shard": idx[0], "episodes": entries, "node": r["node"]})
                for e in entries:
                    done[e["index"]] = e
                nodes.append(r["node"])
                finished += 1
                bar.update(len(idx))
                bar.set_postfix_str(f"shards {finished}/{len(shards)}")
    except BaseException:
        for obj in pending:
            with contextlib.suppress(Exception):
                ray.cancel(obj, force=True)
        raise
    finally:
        bar.close()
    return {"generated": len(todo), "nodes": nodes}
