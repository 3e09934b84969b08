"""Shoal-Bench: follower policies on the frozen tasks (``shoal.tasks``), one scoring protocol.

Protocol (docs/bench.md): every policy flies every follower of each task's first ``episodes``
test seeds — the environment seeds of ``Task.test_seeds``, on the world seeds the environments
derive from them (``shoal.tasks.world_seed``), in the task's test scenario (a held-out current
field for ``ocean-gridded-v1``). Each episode gives the metrics of ``shoal.tasks.METRICS`` (true
slot distances from the task's window start on; lower is better for all); each metric is
reported as the interquartile mean over the episodes with a 95 % stratified-bootstrap
confidence interval (rliable, ``reps`` resamples, seeded: the same numbers every run), and the
probability that each policy improves on the adaptive SMC (P(X < Y) on the episodes' slot RMSE,
rliable's Mann-Whitney estimate, with its bootstrap CI). An episode that ends early (a collision,
a vehicle out of the workspace) counts with an infinite error: the IQM ignores up to a quarter
of such episodes, a CI that reaches them is infinite.

A policy is an analytic controller, ``zero``/``random``, or a file (SB3 ``model.zip``, RLlib
checkpoint, BC ``.pt``, ``.onnx``); ``LABEL=SPEC`` names it, and ``{task}`` in SPEC is replaced
by each task's name (one learned policy per task: ``ppo=runs/ppo-{task}/model.zip``). Several
comma-separated specs (``ppo=runs/ppo-{task}-s0/model.zip,runs/ppo-{task}-s1/model.zip``: one
per training seed) are pooled into one row: every model flies the same test episodes, and the
IQM and its bootstrap run over all of them (runs = training seeds × episodes).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import numbers
import os
import sys
import textwrap
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from shoal.tasks import LOWER_IS_BETTER, METRICS, Task, get, world_seed
from tqdm import tqdm

from shoal_agents.evaluation import (
    EPISODE_BATCH,
    iqm,
    json_safe,
    make_task,
    run_episode,
    run_episodes,
)
from shoal_agents.files import check_out_folder, replace_set
from shoal_agents.loading import load_policy, policy_on_node, policy_ref
from shoal_agents.policies import Policy, PolicyError
from shoal_agents.version import versions

#: The reference policy of the probability-of-improvement matrix: the row that flies it (under
#: any label; ``reference_label``) is the reference.
REFERENCE = "adaptive_smc"
#: Bootstrap resamples of each CI (rliable's default is 50 000; 2 000 keep a 7-task suite fast
#: and move a CI bound by well under its width here).
REPS = 2000
CI_SEED = 0
#: Format 2 records the run id (``run_id``) bench.md and bench.png carry.
BENCH_FORMAT = "shoal-bench.results/2"
READABLE_BENCH_FORMATS = (BENCH_FORMAT, "shoal-bench.results/1")
#: The most bootstrap resamples ``bench`` takes (each CI's cost grows with them).
MAX_REPS = 1_000_000


@dataclass
class Entry:
    """One ``--policies`` item: its label and the spec (``{task}`` unexpanded), or a Python
    policy (``bench(…, policies=[("name", callable_or_Policy)])``)."""

    label: str
    spec: str
    policy: Policy | None = None

    def specs_for(self, task: str) -> list[str]:
        """The policies of this entry on ``task``: several (``A,B,C``, e.g. one per training
        seed) are pooled into one row, their episodes together."""
        if self.policy is not None:
            return [self.spec]
        return [s.replace("{task}", task) for s in self.spec.split(",")]

    def load(self, spec: str, inference_budget: float | None = None) -> Policy:
        if self.policy is not None:
            return self.policy
        return load_policy(spec, inference_budget=inference_budget)


PolicyItem = str | tuple[str, Any]


def as_policy(label: str, obj: Any) -> Policy:
    """A Python policy of ``bench``: a ``Policy``, or a callable (observations (n, obs_dim)
    float32 → normalised actions (n, A)) — with memory if it has a ``reset(seed)`` method,
    called before each batch of episodes — on the task's observation (a ``controller_state``
    attribute, if it has one, chooses that option)."""
    if isinstance(obj, Policy):
        return obj
    if not callable(obj):
        raise TypeError(f"policy {label!r}: a Python policy is a shoal_agents Policy or a "
                        f"callable, got {type(obj).__name__}")  # fmt: skip
    task = {k: getattr(obj, k) for k in ("controller_state",) if hasattr(obj, k)}
    reset = getattr(obj, "reset", None)
    return Policy(label, act=obj, task=task, reset=reset if callable(reset) else None)


def parse_entries(items: list[PolicyItem]) -> list[Entry]:
    """``LABEL=SPEC`` or ``SPEC`` items (the label of a bare SPEC is SPEC), or
    ``(LABEL, python policy)`` pairs."""
    out: list[Entry] = []
    for item in items:
        if isinstance(item, tuple):
            if len(item) != 2 or not isinstance(item[0], str) or not item[0]:
                raise ValueError(f"policy {item!r}: expected (LABEL, a Python policy)")
            out.append(Entry(item[0], "<python>", as_policy(item[0], item[1])))
            continue
        if not isinstance(item, str):
            raise TypeError(f"a policy is SPEC, LABEL=SPEC or (LABEL, a Python policy), got "
                            f"{type(item).__name__} {item!r:.60}")  # fmt: skip
        label, sep, spec = item.partition("=")
        if not sep:
            label, spec = item, item
        if not label or not spec:
            raise ValueError(f"policy {item!r}: expected SPEC or LABEL=SPEC")
        out.append(Entry(label, spec))
    labels = [e.label for e in out]
    if len(set(labels)) != len(labels):
        raise ValueError(f"policy labels repeat: {labels}")
    return out


def episode_row(seed: int, r: dict[str, Any]) -> dict[str, Any]:
    """The metrics of one test episode (environment seed ``seed``) from its run
    (``run_episode``'s result)."""
    err, m = r["errors"], r["metrics"]
    ended = bool(r["ended_early"])
    inf = math.inf
    followers = m["followers"].values()
    return {
        "seed": seed,
        "world_seed": world_seed(seed),
        "slot_rmse": inf if ended else err["position_rmse_ss"],
        "p95_distance": inf if ended else err["p95_error_after"],
        "max_distance": inf if ended else err["max_error_after"],
        "energy": err["energy"],
        "chattering": float(np.mean([f["chattering_index"] for f in followers])),
        "collisions": int(m["collision_steps"]),
        "packets": r["packets"],
        "ended_early": ended,
    }


def episode_metrics(policy: Policy, task: Task, seed: int) -> dict[str, Any]:
    """The metrics of one test episode (environment seed ``seed``) of ``task``, flown alone."""
    r = run_episode(policy, task.test_scenario, world_seed(seed), task_kwargs=task.kwargs)
    return episode_row(seed, r)


def batch_metrics(policy: Policy, task: Task, seeds: list[int]) -> list[dict[str, Any]]:
    """The metrics of test episodes ``seeds`` of ``task``, flown as one batch
    (``run_episodes``): what bench records."""
    runs = run_episodes(policy, task.test_scenario, [world_seed(s) for s in seeds],
                        task_kwargs=task.kwargs)  # fmt: skip
    return [episode_row(s, r) for s, r in zip(seeds, runs, strict=True)]


def chunks(seeds: list[int]) -> list[list[int]]:
    """The test seeds of one (task, model) in batches of ``EPISODE_BATCH``: the unit both
    backends fly (a learned policy acts on the same batches, so the numbers are the same)."""
    return [seeds[i : i + EPISODE_BATCH] for i in range(0, len(seeds), EPISODE_BATCH)]


@contextlib.contextmanager
def _rliable(seed: int) -> Iterator[None]:
    """Around a call of rliable's bootstrap: NumPy's global generator seeded with ``seed``, and
    restored afterwards. rliable 1.2 draws its resamples from ``np.random.choice`` (the global
    generator), whatever ``random_state`` it is given; seeded here, the same scores give the same
    CIs bit for bit. arch (under rliable) warns that the ``random_state`` rliable passes is
    deprecated: not Shoal's to fix, silenced; so are NumPy's ∞ − ∞ warnings of percentiles over
    resamples whose IQM is ∞ (those bounds are set to ∞ by ``iqm_ci``)."""
    saved = np.random.get_state()  # noqa: NPY002 (rliable's generator)
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings(), np.errstate(invalid="ignore"):
            warnings.simplefilter("ignore", FutureWarning)
            yield
    finally:
        np.random.set_state(saved)  # noqa: NPY002


def improvement_probability(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + ½ P(X = Y) over every pair of runs, averaged over the tasks (columns): rliable's
    ``metrics.probability_of_improvement`` (its Mann-Whitney U / (n m)) by broadcasting (tested
    equal)."""
    gt = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(gt + 0.5 * eq))


def iqm_ci(
    values: list[float], reps: int = REPS, seed: int = CI_SEED
) -> tuple[float, float, float]:
    """(IQM, CI low, CI high) of one policy's episodes on one task, by rliable's
    ``get_interval_estimates``: the interquartile mean with the 95 % stratified-bootstrap
    percentile interval (one task: the episodes are the stratum), ``reps`` resamples, seeded
    by ``seed``."""
    from rliable import library as rly

    scores = {"x": np.asarray(values, dtype=np.float64).reshape(-1, 1)}
    with _rliable(seed):
        point, ci = rly.get_interval_estimates(scores, lambda s: np.array([iqm(s)]), reps=reps)
    mid, lo, hi = float(point["x"][0]), float(ci["x"][0, 0]), float(ci["x"][1, 0])
    # Resamples whose IQM is ∞ (episodes that ended early) make the percentile NaN where it
    # interpolates between ∞s: that bound is ∞.
    if math.isnan(hi) and not math.isnan(mid):
        hi = math.inf
    if math.isnan(lo) and mid == math.inf:
        lo = math.inf
    return mid, lo, hi


def improvement(
    x: list[float], y: list[float], reps: int = REPS, seed: int = CI_SEED
) -> tuple[float, float, float]:
    """P(an episode of X has a lower value than one of Y), with its 95 % bootstrap CI
    (rliable's ``get_interval_estimates`` on the pair: independent resamples of each): the
    probability of improvement on the negated values (it scores higher as better)."""
    from rliable import library as rly

    a = -np.asarray(x, dtype=np.float64).reshape(-1, 1)
    b = -np.asarray(y, dtype=np.float64).reshape(-1, 1)
    a, b = np.nan_to_num(a, neginf=-1e300), np.nan_to_num(b, neginf=-1e300)
    with _rliable(seed):
        point, ci = rly.get_interval_estimates({"p": (a, b)}, improvement_probability, reps=reps)
    lo, hi = np.ravel(ci["p"])
    return float(np.ravel(point["p"])[0]), float(lo), float(hi)


def _missing(spec: str) -> bool:
    """Whether ``spec`` names a model file that does not exist (not a controller's name)."""
    from shoal_agents.policies import ANALYTIC, BASELINES

    if spec in ANALYTIC + BASELINES:
        return False
    return not Path(spec).exists()


def _groups(values: list[float], models: list[int]) -> list[np.ndarray]:
    """The episodes' values of each model (training seed) of a row, in model order."""
    x = np.asarray(values, dtype=np.float64)
    m = np.asarray(models)
    return [x[m == k] for k in sorted(set(models))]


def _percentile_ci(stats: np.ndarray, point: float) -> tuple[float, float]:
    """The 95 % percentile interval of bootstrap statistics; ∞ where resamples are ∞ (as
    ``iqm_ci`` reads rliable's NaNs)."""
    with np.errstate(invalid="ignore"):
        lo, hi = (float(v) for v in np.percentile(stats, [2.5, 97.5]))
    if math.isnan(hi) and not math.isnan(point):
        hi = math.inf
    if math.isnan(lo) and point == math.inf:
        lo = math.inf
    return lo, hi


def _resample(groups: list[np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """One two-level resample: the models (training seeds) with replacement, then each drawn
    model's episodes with replacement."""
    picks = rng.integers(0, len(groups), len(groups))
    return np.concatenate([groups[i][rng.integers(0, len(groups[i]), len(groups[i]))]
                           for i in picks])  # fmt: skip


def iqm_ci_seeds(
    groups: list[np.ndarray], reps: int = REPS, seed: int = CI_SEED
) -> tuple[float, float, float]:
    """(IQM, CI low, CI high) of a row pooling several models (one per training seed): the IQM
    of every episode, with the 95 % percentile interval of a bootstrap stratified over the
    training seeds, then the episodes (each resample draws the models with replacement, then
    each drawn model's episodes), seeded."""
    point = iqm(np.concatenate(groups))
    rng = np.random.default_rng([seed, 1])
    with np.errstate(invalid="ignore"):
        stats = np.array([iqm(_resample(groups, rng)) for _ in range(reps)])
    lo, hi = _percentile_ci(stats, point)
    return point, lo, hi


def improvement_seeds(
    groups: list[np.ndarray], reference: np.ndarray, reps: int = REPS, seed: int = CI_SEED
) -> tuple[float, float, float]:
    """P(an episode of the row has a lower value than one of the reference), the row
    resampled by training seed then episode, the reference's episodes independently."""
    clean = [np.nan_to_num(g, posinf=1e300) for g in groups]
    ref = np.nan_to_num(reference, posinf=1e300)
    point = improvement_probability(-np.concatenate(clean).reshape(-1, 1), -ref.reshape(-1, 1))
    rng = np.random.default_rng([seed, 2])
    stats = np.array([
        improvement_probability(-_resample(clean, rng).reshape(-1, 1),
                                -ref[rng.integers(0, len(ref), len(ref))].reshape(-1, 1))
        for _ in range(reps)
    ])  # fmt: skip
    lo, hi = (float(v) for v in np.percentile(stats, [2.5, 97.5]))
    return point, lo, hi


def _count(name: str, value: Any, low: int, high: int | None = None) -> int:
    """An int argument of ``bench`` within [low, high]: a ``TypeError`` for a bool or a
    non-integer, a ``ValueError`` naming ``name`` outside the range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        top = "" if high is None else f" and ≤ {high:_}"
        raise ValueError(f"{name} must be an int ≥ {low}{top}, got {value!r}")
    return value


def _names(name: str, value: Any) -> list[Any]:
    """A list argument of ``bench`` (``tasks``, ``policies``): a list or tuple, not a string."""
    if isinstance(value, str) or not isinstance(value, list | tuple):
        hint = f" (one: [{value!r}])" if isinstance(value, str) else ""
        raise TypeError(f"{name} must be a list, got {type(value).__name__}{hint}")
    return list(value)


def _row(e: Entry, spec: str) -> str:
    """A row of the run, as its errors name it: its label, and its spec if that differs."""
    return f"row {e.label!r}" + ("" if spec == e.label else f" ({spec})")


@dataclass
class _Flown:
    """What ``_fly`` flew: the tasks, the rows, every episode's metrics and the Ray nodes."""

    tasks: list[Task]
    entries: list[Entry]
    rows: dict[str, dict[str, list[dict[str, Any]]]]
    nodes: list[str]


def _fly(
    tasks: list[str], policies: list[PolicyItem], out: Path, *, episodes: int, reps: int,
    progress: bool | None, backend: str, address: str | None, skip_missing: bool,
    inference_budget: float | None,
) -> _Flown:  # fmt: skip
    """``bench``'s checks, then its episodes (nothing written)."""
    if not isinstance(backend, str) or backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    tasks = _names("tasks", tasks)
    policies = _names("policies", policies)
    if not tasks:
        raise ValueError("no tasks to run")
    if not policies:
        raise ValueError("no policies to compare")
    for t in tasks:
        if not isinstance(t, str):
            raise TypeError(f"a task is named by a str, got {type(t).__name__} {t!r}")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks repeat: {tasks}")
    chosen = [get(t) for t in tasks]
    episodes = _count("episodes", episodes, 1)
    for t in chosen:
        if episodes > len(t.test_seeds):
            raise ValueError(f"task {t.name} has {len(t.test_seeds)} test seeds, not {episodes}")
    reps = _count("reps", reps, 100, MAX_REPS)
    if progress is not None and not isinstance(progress, bool):
        raise TypeError(f"progress must be a bool or None, got {type(progress).__name__}")
    if not isinstance(skip_missing, bool):
        raise TypeError(f"skip_missing must be a bool, got {type(skip_missing).__name__}")
    if address is not None and not isinstance(address, str):
        raise TypeError(f"address must be a str or None, got {type(address).__name__}")
    if inference_budget is not None:
        from shoal_agents.deploy import inference_budget as budget_of

        inference_budget = budget_of(inference_budget)
    if not isinstance(out, str | os.PathLike):
        raise TypeError(f"out must be a folder's path, got {type(out).__name__}")
    check_out_folder(out)  # before anything flies: a result that cannot be written is lost
    entries = parse_entries(policies)
    plan: list[tuple[Task, Entry, int, Policy]] = []
    for t in chosen:
        t.check_frozen()
        for e in entries:
            specs = e.specs_for(t.name)
            if skip_missing and e.policy is None:
                missing = [_missing(x) for x in specs]
                if all(missing):
                    continue
                if any(missing):
                    gone = [x for x, m in zip(specs, missing, strict=True) if m]
                    raise ValueError(f"row {e.label!r} on {t.name}: {', '.join(gone)} missing "
                                     "(some of its models exist, not all)")  # fmt: skip
            for k, spec in enumerate(specs):
                policy = e.load(spec, inference_budget)
                try:  # a ValueError if it cannot act in the task
                    make_task(policy, t.test_scenario, t.kwargs)
                except ValueError as err:
                    raise ValueError(f"{_row(e, spec)} on {t.name}: {err}") from None
                plan.append((t, e, k, policy))
    show = sys.stderr.isatty() if progress is None else progress
    rows: dict[str, dict[str, list[dict[str, Any]]]] = {t.name: {} for t in chosen}
    nodes: list[str] = []
    if backend == "ray":
        nodes = _ray_rows(plan, episodes, rows, address, show, inference_budget)
    else:
        bar = tqdm(total=len(plan) * episodes, unit="episode", desc="bench", disable=not show)
        try:
            for t, e, k, policy in plan:
                bar.set_postfix_str(f"{t.name} · {e.label}")
                eps = rows[t.name].setdefault(e.label, [])
                for part in chunks(list(t.test_seeds)[:episodes]):
                    try:
                        batch = batch_metrics(policy, t, part)
                    except PolicyError as err:
                        spec = e.specs_for(t.name)[k]
                        raise PolicyError(f"{_row(e, spec)} on {t.name}, test seeds "
                                          f"{part[0]}–{part[-1]}: {err}; nothing "
                                          "written") from None  # fmt: skip
                    eps += [{**row, "model": k} for row in batch]
                    bar.update(len(part))
        finally:
            bar.close()
    return _Flown(chosen, entries, rows, nodes)


def bench(
    tasks: list[str], policies: list[PolicyItem], out: Path, *, episodes: int = 10,
    reps: int = REPS, progress: bool | None = None, backend: str = "local",
    address: str | None = None, skip_missing: bool = False,
    inference_budget: float | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Fly ``policies`` on ``tasks`` and write ``out/bench.json``, ``bench.md``, ``bench.png``.
    Every argument, task and policy is loaded and checked before anything is flown or written,
    ``out`` included (a folder that exists or can be created, writable): a ``TypeError`` (an
    argument of the wrong type: ``episodes=True``, a string of tasks) or a ``ValueError`` (an
    unknown task or policy, a count out of range, a policy that cannot act in a task, an
    ``out`` under a file) leaves ``out`` alone. A policy that fails while it flies (raises,
    returns actions of another shape or not finite, an ONNX call past ``inference_budget``
    seconds) stops the run with a ``PolicyError`` naming the row, the task and the seeds;
    nothing is written. The three files are written as one set (``write_results``).

    ``backend="ray"``: every (task, policy, seed) episode is a Ray task on the cluster
    ``address`` (or ``RAY_ADDRESS``, or a local Ray) reaches; model files are shipped by
    value. An episode's numbers depend on the policy, the task and the seeds it is flown with
    (``EPISODE_BATCH`` at a time, on both backends), so ``bench.json`` is the local backend's,
    byte for byte, but for the nodes recorded.

    ``skip_missing``: a row whose model files (its specs with ``{task}`` expanded) do not exist
    for a task is left out of that task (a learned baseline trained on some tasks only); a row
    with some of its files missing is still an error."""
    flown = _fly(tasks, policies, out, episodes=episodes, reps=reps, progress=progress,
                 backend=backend, address=address, skip_missing=skip_missing,
                 inference_budget=inference_budget)  # fmt: skip
    result = summarize(flown.tasks, flown.entries, flown.rows, episodes, reps)
    if backend == "ray":
        result["episode_nodes"] = sorted(set(flown.nodes))
    return write_results(result, Path(out))


def run_id(result: dict[str, Any]) -> str:
    """The run id of a result: the SHA-256 of its canonical JSON (sorted keys, no spaces, ∞ as
    null), ``run_id`` itself and the Ray nodes that flew it (``episode_nodes``: not part of what
    bench.md and bench.png show) left out. The same result has the same id on either backend
    (bench.json stays the same bytes for the same arguments); bench.md and bench.png carry
    it."""
    body = {k: v for k, v in json_safe(result).items() if k not in ("run_id", "episode_nodes")}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode()).hexdigest()


def write_results(result: dict[str, Any], out: Path) -> dict[str, Any]:
    """``out/bench.json`` (∞ written as null), ``bench.md`` and ``bench.png`` of a result,
    written as one set (``files.replace_set``): all three rendered to temporary files first,
    then renamed with SIGINT and SIGTERM held, bench.json last. bench.json records the run id
    (``run_id``), bench.md ends with it and bench.png carries it in its metadata
    (``check_results`` pairs them). Returns the result with its ``run_id``."""
    out = check_out_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    result = {k: v for k, v in result.items() if k != "run_id"}
    rid = run_id(result)
    items = list(result.items())
    result = dict([items[0], ("run_id", rid), *items[1:]])  # after "format"
    text = json.dumps(json_safe(result), indent=1) + "\n"
    replace_set([
        (out / "bench.md", markdown(result)),
        (out / "bench.png", lambda f: plot(result, f)),
        (out / "bench.json", text),
    ])  # fmt: skip
    return result


def read_results(path: Path) -> dict[str, Any]:
    """A ``bench.json`` (or the folder holding one), every field ``rebench`` uses checked: a
    one-line ``ValueError`` naming the file and what is wrong (missing, truncated, not JSON, not
    bench's, a run id its content does not give, a task this Shoal does not have or whose
    scenarios changed since, a row or episode missing a field)."""
    path = Path(path)
    if path.is_dir():
        path = path / "bench.json"
    try:
        stored = json.loads(path.read_text())
    except OSError as err:
        raise ValueError(f"{path}: cannot read it ({err.strerror or err})") from None
    except (ValueError, RecursionError) as err:
        first = " ".join(str(err).split()) or type(err).__name__
        raise ValueError(f"{path} is not JSON (truncated or damaged? {first})") from None
    bad = _invalid(stored)
    if bad:
        raise ValueError(f"{path} is not a bench.json written by shoal-agents bench: {bad}")
    if stored["format"] == BENCH_FORMAT and stored["run_id"] != run_id(stored):
        raise ValueError(f"{path}: its content does not give its run_id (edited or damaged "
                         "after it was written)")  # fmt: skip
    for name, task in stored["tasks"].items():
        mine = get(name)
        if task.get("scenario_sha256") != list(mine.scenario_sha256):
            raise ValueError(f"{path}: task {name} was flown with scenarios of sha256 "
                             f"{task.get('scenario_sha256')}, this Shoal's are "
                             f"{list(mine.scenario_sha256)}: not the same task")  # fmt: skip
    return stored


def _invalid(stored: Any) -> str | None:
    """What is wrong with a parsed bench.json (None: nothing ``rebench`` needs)."""
    if not isinstance(stored, dict):
        return "not a JSON object"
    if stored.get("format") not in READABLE_BENCH_FORMATS:
        return f"format {stored.get('format')!r}"
    if stored["format"] == BENCH_FORMAT and not isinstance(stored.get("run_id"), str):
        return "no run_id"
    for key, low in (("episodes", 1), ("reps", 100)):
        v = stored.get(key)
        if type(v) is not int or v < low:
            return f"{key} is {v!r}, not an int ≥ {low}"
    tasks, policies, results = (stored.get(k) for k in ("tasks", "policies", "results"))
    if not (isinstance(tasks, dict) and tasks and all(isinstance(t, dict) for t in tasks.values())):
        return "no tasks"
    if not (isinstance(policies, list) and policies and all(
            isinstance(p, dict) and isinstance(p.get("label"), str) and p["label"]
            and isinstance(p.get("spec"), str) and p["spec"] for p in policies)):  # fmt: skip
        return "policies is not a list of {label, spec}"
    if not (isinstance(results, dict) and set(results) == set(tasks)):
        return "its results are not those of its tasks"
    labels = {p["label"] for p in policies}
    ref = stored.get("reference")
    if not (isinstance(ref, str) and ref in labels):
        return (f"it has no row flying {REFERENCE} (the rows are re-flown against it)"
                if ref is None else f"its reference {ref!r} is not one of its rows")  # fmt: skip
    for name, per in results.items():
        if not isinstance(per, dict) or not set(per) <= labels:
            return f"the rows of {name} are not its policies"
        if ref not in per:
            return f"{name} has no {ref} row (the rows are re-flown against it)"
        for label, cell in per.items():
            eps = cell.get("episodes") if isinstance(cell, dict) else None
            if not (isinstance(eps, list) and eps):
                return f"{name} · {label} has no episodes"
            for x in eps:
                ok = (isinstance(x, dict) and type(x.get("seed")) is int
                      and type(x.get("model", 0)) is int
                      and isinstance(x.get("ended_early"), bool)
                      and all(k in x and (x[k] is None or (type(x[k]) in (int, float)))
                              for k in METRICS))  # fmt: skip
                if not ok:
                    return f"an episode of {name} · {label} lacks a metric, its seed or model"
    return None


def rebench(labels: list[str], out: Path, *, progress: bool | None = None,
            inference_budget: float | None = None) -> dict[str, Any]:  # fmt: skip
    """Re-fly the rows ``labels`` of ``out/bench.json`` and keep the others: it first re-flies
    the reference (adaptive SMC) row and refuses unless its episodes equal the stored ones
    (the kept rows are then what this code flies), then writes what the whole bench command
    would (every interval is bootstrapped from its own seed), as one set. Everything is
    checked before anything flies: bench.json (``read_results``), the labels (rows of it), and
    the models of every row re-flown on every task it has there (a row whose models are gone
    is an error, never a row silently dropped)."""
    labels = _names("labels", labels)
    if not labels or not all(isinstance(x, str) and x for x in labels):
        raise ValueError("rebench needs the labels of the rows to re-fly")
    stored = read_results(out)
    where = Path(out) / "bench.json" if Path(out).is_dir() else Path(out)
    out = where.parent
    entries = parse_entries([f"{x['label']}={x['spec']}" for x in stored["policies"]])
    unknown = sorted(set(labels) - {e.label for e in entries})
    if unknown:
        raise ValueError(f"no rows {unknown} in {where} (its rows: "
                         f"{', '.join(e.label for e in entries)})")  # fmt: skip
    tasks = list(stored["tasks"])
    for e in entries:
        if e.label not in labels:
            continue
        for t in tasks:
            if e.label not in stored["results"][t]:
                continue
            gone = [x for x in e.specs_for(t) if _missing(x)]
            if gone:
                raise ValueError(f"row {e.label!r} on {t}: {', '.join(gone)} missing (its "
                                 f"models in {where}); nothing re-flown")  # fmt: skip
    ref = stored["reference"]  # read_results: a row of every task
    fly = [f"{e.label}={e.spec}" for e in entries if e.label in labels or e.label == ref]
    flown = _fly(tasks, fly, out, episodes=stored["episodes"], reps=stored["reps"],
                 progress=progress, backend="local", address=None, skip_missing=True,
                 inference_budget=inference_budget)  # fmt: skip
    rows: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for t in tasks:
        if json_safe(flown.rows[t][ref]) != stored["results"][t][ref]["episodes"]:
            raise ValueError(f"{t}: the reference's episodes differ from those in {where}: the "
                             "stored suite is stale, run the whole bench command")  # fmt: skip
        rows[t] = {}
        for e in entries:
            if e.label in labels:
                eps = flown.rows[t].get(e.label)
            else:
                cell = stored["results"][t].get(e.label)
                # JSON's None is an ended episode's ∞ (json_safe); summarize wants the ∞ back.
                eps = None if cell is None else [
                    {k: (math.inf if k in METRICS and v is None else v) for k, v in x.items()}
                    for x in cell["episodes"]]  # fmt: skip
            if eps is not None:
                rows[t][e.label] = eps
    result = summarize(flown.tasks, entries, rows, stored["episodes"], stored["reps"])
    if "episode_nodes" in stored:
        result["episode_nodes"] = stored["episode_nodes"]
    return write_results(result, out)


def check_results(out: Path) -> str:
    """The run id of ``out``'s bench.json once bench.md and bench.png are shown to be of the
    same run (bench.md ends with it, bench.png's metadata carries it); a ``ValueError`` naming
    the file that is not."""
    out = Path(out)
    stored = read_results(out / "bench.json")
    rid = stored.get("run_id")
    if rid is None:
        raise ValueError(f"{out / 'bench.json'} is of format {stored['format']}: no run id "
                         "ties its bench.md and bench.png to it")  # fmt: skip
    try:
        md = (out / "bench.md").read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{out / 'bench.md'}: cannot read it ({err})") from None
    if not md.rstrip().endswith(_run_line(rid)):
        raise ValueError(f"{out / 'bench.md'} is not of the run of {out / 'bench.json'} "
                         f"(run {rid[:16]}…)")  # fmt: skip
    if png_text(out / "bench.png").get(PNG_RUN_KEY) != rid:
        raise ValueError(f"{out / 'bench.png'} is not of the run of {out / 'bench.json'} "
                         f"(run {rid[:16]}…)")  # fmt: skip
    return rid


PNG_RUN_KEY = "Shoal-Bench run"


def _run_line(rid: str) -> str:
    return f"Run `{rid}` (bench.json's `run_id`; bench.png carries it too)."


def png_text(path: Path) -> dict[str, str]:
    """The tEXt entries of a PNG file (a ``ValueError`` if it is not one)."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise ValueError(f"{path}: cannot read it ({err.strerror or err})") from None
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise ValueError(f"{path} is not a PNG file")
    found: dict[str, str] = {}
    i = 8
    while i + 8 <= len(data):
        size = int.from_bytes(data[i : i + 4], "big")
        kind = data[i + 4 : i + 8]
        chunk = data[i + 8 : i + 8 + size]
        if kind == b"tEXt" and b"\0" in chunk:
            key, _, value = chunk.partition(b"\0")
            found[key.decode("latin-1")] = value.decode("latin-1")
        if kind == b"IEND":
            break
        i += 12 + size
    return found


def _ray_batch(ref: tuple[str, Any], task_name: str, seeds: list[int]) -> tuple[list[Any], str]:
    """A Ray task: one batch of test episodes' metrics (and the node that flew them)."""
    from shoal_agents.cluster import node_id

    _key, policy = policy_on_node(ref)
    return batch_metrics(policy, get(task_name), seeds), node_id()


def _ray_rows(
    plan: list[tuple[Task, Entry, int, Policy]], episodes: int,
    rows: dict[str, dict[str, list[dict[str, Any]]]], address: str | None, show: bool,
    inference_budget: float | None = None,
) -> list[str]:  # fmt: skip
    """Every batch of ``plan`` as a Ray task; fills ``rows`` in the local backend's order. An
    ``.onnx`` travels with its contract and this run's ``inference_budget``."""
    from shoal_agents.cluster import connect, gather, require_ray

    ray = require_ray()
    slots: dict[tuple[str, str], list[Any]] = {}
    nodes: list[str] = []
    with connect(address) as cluster:
        task = ray.remote(num_cpus=1, max_retries=2, scheduling_strategy="SPREAD")(_ray_batch)
        jobs = {}
        refs: dict[str, Any] = {}
        for t, e, k, policy in plan:
            spec = e.specs_for(t.name)[k]
            key = f"{e.label}={spec}" if e.policy is not None else spec
            if key not in refs:
                shipped = policy_ref(policy if e.policy is not None else spec,
                                     inference_budget=inference_budget)  # fmt: skip
                refs[key] = ray.put(shipped)
            cell = slots.setdefault((t.name, e.label), [])
            for part in chunks(list(t.test_seeds)[:episodes]):
                jobs[task.remote(refs[key], t.name, part)] = (t.name, e.label, len(cell), k)
                cell.append(None)
        bar = tqdm(total=len(jobs), unit="batch", desc=f"bench on {cluster.describe()}",
                   disable=not show)  # fmt: skip

        def land(key: tuple[str, str, int, int], result: tuple[list[Any], str]) -> None:
            name, label, i, k = key
            batch, node = result
            slots[name, label][i] = [{**row, "model": k} for row in batch]
            nodes.append(node)

        gather(jobs, land, bar)
    for (name, label), cell in slots.items():
        rows[name][label] = [row for part in cell for row in part]
    return nodes


def reference_label(entries: list[Entry]) -> str | None:
    """The label of the row that flies the reference (``REFERENCE``, the adaptive SMC): the
    row labelled so, else the first whose spec it is (``smc=adaptive_smc``); None if no row
    flies it (then no probability of improvement can be computed, and bench says so)."""
    flying = [e.label for e in entries if e.policy is None and e.spec == REFERENCE]
    if REFERENCE in flying:
        return REFERENCE
    return flying[0] if flying else None


def summarize(
    tasks: list[Task], entries: list[Entry], rows: dict[str, dict[str, list[dict[str, Any]]]],
    episodes: int, reps: int,
) -> dict[str, Any]:  # fmt: skip
    """IQM and CI of every metric, and the probability of improvement on the reference
    (``result["reference"]``: the label of the row flying the adaptive SMC, None if none)."""
    reference = reference_label(entries)
    results: dict[str, Any] = {}
    for t in tasks:
        per: dict[str, Any] = {}
        for e in entries:
            eps = rows[t.name].get(e.label)
            if eps is None:  # not flown on this task (bench's skip_missing)
                continue
            models = [int(x.get("model", 0)) for x in eps]
            seeds = len(set(models))
            cell: dict[str, Any] = {"specs": e.specs_for(t.name), "episodes": eps,
                                    "models": seeds}  # fmt: skip
            for k in METRICS:
                values = [float(x[k]) for x in eps]
                if seeds > 1:  # several training seeds: resampled by seed, then episode
                    mid, lo, hi = iqm_ci_seeds(_groups(values, models), reps)
                else:
                    mid, lo, hi = iqm_ci(values, reps)
                cell[k] = {"iqm": mid, "ci95": [lo, hi]}
            cell["ended_early"] = int(sum(x["ended_early"] for x in eps))
            per[e.label] = cell
        ref = None if reference is None else per.get(reference)
        if ref is not None:
            theirs = np.asarray([x["slot_rmse"] for x in ref["episodes"]], dtype=np.float64)
            for cell in per.values():
                ours = [x["slot_rmse"] for x in cell["episodes"]]
                if cell["models"] > 1:
                    models = [int(x.get("model", 0)) for x in cell["episodes"]]
                    p, lo, hi = improvement_seeds(_groups(ours, models), theirs, reps)
                else:
                    p, lo, hi = improvement(ours, theirs.tolist(), reps)
                cell["improvement_over_reference"] = {"p": p, "ci95": [lo, hi]}
        results[t.name] = per
    return {
        "format": BENCH_FORMAT,
        "episodes": episodes,
        "reps": reps,
        "ci_seed": CI_SEED,
        "reference": reference,
        "metrics": METRICS,
        "lower_is_better": list(LOWER_IS_BETTER),
        "tasks": {t.name: t.to_dict() for t in tasks},
        "policies": [{"label": e.label, "spec": e.spec} for e in entries],
        "results": results,
        "versions": versions(),
    }


def _num(x: float | None) -> str:
    """A number of the tables; ∞ (None once written to JSON) for the errors of episodes that
    ended early."""
    if x is None or x == math.inf:
        return "∞"
    if not math.isfinite(x):
        return "n/a"
    if x == 0:
        return "0"
    digits = max(0, min(4, 2 - math.floor(math.log10(abs(x)))))
    return f"{x:.{digits}f}"


def _cell(c: dict[str, Any]) -> str:
    lo, hi = c["ci95"]
    return f"{_num(c['iqm'])} [{_num(lo)}, {_num(hi)}]"


COLUMNS = (("slot_rmse", "slot RMSE (m)"), ("p95_distance", "p95 distance (m)"),
           ("max_distance", "max distance (m)"), ("energy", "energy (J)"),
           ("chattering", "chattering"), ("collisions", "collisions"),
           ("packets", "packets"))  # fmt: skip


def markdown(result: dict[str, Any]) -> str:
    """``bench.md``: one table per task, IQM [95 % CI] over the test episodes."""
    ref = result["reference"]
    if ref is None:
        poi = (f"P(better than SMC) is not computed: no row flies {REFERENCE} (add it to "
               "--policies).")  # fmt: skip
    else:
        named = "" if ref == REFERENCE else f" (row {ref})"
        poi = (f"P(better than {ref}): the probability that an episode of the policy has a "
               f"lower slot RMSE than one of the adaptive SMC{named}.")  # fmt: skip
    lines = [
        f"IQM [95 % stratified-bootstrap CI] over {result['episodes']} test episodes per task "
        f"(rliable, {result['reps']} resamples); lower is better. " + poi,
        "",
    ]
    for name, per in result["results"].items():
        task = result["tasks"][name]
        lines += [f"### {name}", "", task["description"] + ".", ""]
        head = "| policy | " + " | ".join(h for _, h in COLUMNS) + " | P(better than SMC) |"
        lines += [head, "|" + "---|" * (len(COLUMNS) + 2)]
        for label, cell in per.items():
            imp = cell.get("improvement_over_reference")
            p = (
                "–"
                if imp is None
                else f"{imp['p']:.2f} [{imp['ci95'][0]:.2f}, {imp['ci95'][1]:.2f}]"
            )
            ended = f" ({cell['ended_early']} ended early)" if cell["ended_early"] else ""
            cols = " | ".join(_cell(cell[k]) for k, _ in COLUMNS)
            lines.append(f"| {label}{ended} | {cols} | {p} |")
        lines.append("")
    lines += poi_matrix(result)
    if result.get("run_id"):
        lines += [_run_line(result["run_id"]), ""]
    return "\n".join(lines)


def poi_matrix(result: dict[str, Any]) -> list[str]:
    """The probability-of-improvement matrix: a row per policy, a column per task."""
    tasks = [t for t, per in result["results"].items()
             if any("improvement_over_reference" in c for c in per.values())]  # fmt: skip
    if not tasks:
        return []
    lines = [f"### P(better than {result['reference']}), slot RMSE", "",
             "| policy | " + " | ".join(tasks) + " |", "|" + "---|" * (len(tasks) + 1)]  # fmt: skip
    for entry in result["policies"]:
        label = entry["label"]
        cells = []
        for t in tasks:
            imp = result["results"][t].get(label, {}).get("improvement_over_reference")
            cells.append("–" if imp is None else f"{imp['p']:.2f}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def plot(result: dict[str, Any], path: Path | IO[bytes]) -> None:
    """``bench.png``: per task, each policy's slot RMSE and p95 distance (IQM, 95 % CI), log
    scale; an infinite IQM (more than a quarter of the episodes ended early) is marked ∞ at the
    panel's right edge."""
    import matplotlib.pyplot as plt

    fig = figure(result)
    meta = {PNG_RUN_KEY: result["run_id"]} if result.get("run_id") else {}
    fig.savefig(path, dpi=110, format="png", metadata=meta)
    plt.close(fig)


def figure(result: dict[str, Any]) -> Any:
    """The matplotlib figure ``plot`` saves (the caller closes it)."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["results"])
    labels = [p["label"] for p in result["policies"]]
    cols = min(4, len(names))
    nrows = math.ceil(len(names) / cols)
    size = (3.6 * cols, max(3.0, (0.35 * len(labels) + 2.2) * nrows))
    fig, axes = plt.subplots(nrows, cols, figsize=size, squeeze=False, sharey=True)
    for ax in axes.flat[len(names) :]:
        ax.axis("off")
    y = np.arange(len(labels))
    series = (("slot_rmse", "tab:blue", -0.15), ("p95_distance", "tab:orange", 0.15))
    for ax, name in zip(axes.flat, names, strict=False):
        per = result["results"][name]
        finite = [v for label in labels if label in per for key, _, _ in series
                  for v in (per[label][key]["iqm"], *per[label][key]["ci95"])
                  if v is not None and math.isfinite(v) and v > 0]  # fmt: skip
        lo_lim, hi_lim = (min(finite) / 1.5, max(finite) * 2.5) if finite else (1e-3, 1.0)
        for key, color, off in series:
            for i, label in enumerate(labels):
                if label not in per:  # not flown on this task
                    continue
                c = per[label][key]
                m, (lo, hi) = c["iqm"], c["ci95"]
                if m is None or not math.isfinite(m):  # more than a quarter ended early
                    ax.plot([hi_lim], [i + off], ">", color=color, clip_on=False)
                    ax.annotate("∞", (hi_lim, i + off), xytext=(-16, -4),
                                textcoords="offset points", color=color)  # fmt: skip
                    continue
                hi = hi if hi is not None and math.isfinite(hi) else hi_lim
                name_ = key.replace("_", " ") if i == 0 else None
                ax.errorbar([m], [i + off], xerr=[[m - lo], [hi - m]], fmt="o", ms=4,
                            capsize=2, color=color, label=name_)  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlim(lo_lim, hi_lim)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(name, fontsize=10)
        ax.grid(axis="x", which="both", alpha=0.3)
        ax.set_xlabel("m")
    axes[0, 0].set_yticks(y, labels)
    axes[0, 0].set_ylim(len(labels) - 0.5, -0.5)
    handles, hl = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, hl, loc="lower center", ncol=2, frameon=False)
    title = (f"Shoal-Bench: IQM and 95 % CI over {result['episodes']} test episodes "
             "(lower is better; ∞: more than a quarter ended early)")  # fmt: skip
    # Wrapped to the figure's width (about 13 characters an inch at 10 pt): whole for one task.
    title = textwrap.fill(title, width=max(30, int(size[0] * 13)))
    fig.suptitle(title, fontsize=10)
    lines = title.count("\n") + 1
    top, bottom = 0.04 * lines, 0.45  # inches: tight_layout leaves the title room; the legend
    fig.tight_layout(rect=(0, bottom / size[1], 1, 1 - top / size[1]))
    return fig
