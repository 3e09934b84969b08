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
import json
import math
import sys
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
from shoal_agents.loading import load_policy, policy_on_node, policy_ref
from shoal_agents.policies import Policy
from shoal_agents.version import versions

#: The reference policy of the probability-of-improvement matrix.
REFERENCE = "adaptive_smc"
#: Bootstrap resamples of each CI (rliable's default is 50 000; 2 000 keep a 7-task suite fast
#: and move a CI bound by well under its width here).
REPS = 2000
CI_SEED = 0
BENCH_FORMAT = "shoal-bench.results/1"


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

    def load(self, spec: str) -> Policy:
        return self.policy if self.policy is not None else load_policy(spec)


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


def bench(
    tasks: list[str], policies: list[PolicyItem], out: Path, *, episodes: int = 10,
    reps: int = REPS, progress: bool | None = None, backend: str = "local",
    address: str | None = None, skip_missing: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Fly ``policies`` on ``tasks`` and write ``out/bench.json``, ``bench.md``, ``bench.png``.
    Every task and policy is loaded and checked before anything is flown or written: a
    ``ValueError`` (an unknown task, a policy that cannot act in a task) leaves ``out`` alone.

    ``backend="ray"``: every (task, policy, seed) episode is a Ray task on the cluster
    ``address`` (or ``RAY_ADDRESS``, or a local Ray) reaches; model files are shipped by
    value. An episode's numbers depend on the policy, the task and the seeds it is flown with
    (``EPISODE_BATCH`` at a time, on both backends), so ``bench.json`` is the local backend's,
    byte for byte, but for the nodes recorded.

    ``skip_missing``: a row whose model files (its specs with ``{task}`` expanded) do not exist
    for a task is left out of that task (a learned baseline trained on some tasks only); a row
    with some of its files missing is still an error."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if not tasks:
        raise ValueError("no tasks to run")
    if not policies:
        raise ValueError("no policies to compare")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks repeat: {tasks}")
    chosen = [get(t) for t in tasks]
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an int ≥ 1, got {episodes!r}")
    for t in chosen:
        if episodes > len(t.test_seeds):
            raise ValueError(f"task {t.name} has {len(t.test_seeds)} test seeds, not {episodes}")
    if not (isinstance(reps, int) and reps >= 100):
        raise ValueError(f"reps must be an int ≥ 100, got {reps!r}")
    entries = parse_entries(policies)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} exists and is not a folder")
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
                policy = e.load(spec)
                make_task(policy, t.test_scenario, t.kwargs)  # ValueError if it cannot act
                plan.append((t, e, k, policy))
    show = sys.stderr.isatty() if progress is None else progress
    rows: dict[str, dict[str, list[dict[str, Any]]]] = {t.name: {} for t in chosen}
    nodes: list[str] = []
    if backend == "ray":
        nodes = _ray_rows(plan, episodes, rows, address, show)
    else:
        bar = tqdm(total=len(plan) * episodes, unit="episode", desc="bench", disable=not show)
        try:
            for t, e, k, policy in plan:
                bar.set_postfix_str(f"{t.name} · {e.label}")
                eps = rows[t.name].setdefault(e.label, [])
                for part in chunks(list(t.test_seeds)[:episodes]):
                    eps += [{**row, "model": k} for row in batch_metrics(policy, t, part)]
                    bar.update(len(part))
        finally:
            bar.close()
    result = summarize(chosen, entries, rows, episodes, reps)
    if backend == "ray":
        result["episode_nodes"] = sorted(set(nodes))
    write_results(result, out)
    return result


def write_results(result: dict[str, Any], out: Path) -> None:
    """``out/bench.json`` (∞ written as null), ``bench.md`` and ``bench.png`` of a result."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(json_safe(result), indent=1) + "\n")
    (out / "bench.md").write_text(markdown(result))
    plot(result, out / "bench.png")


def _ray_batch(ref: tuple[str, Any], task_name: str, seeds: list[int]) -> tuple[list[Any], str]:
    """A Ray task: one batch of test episodes' metrics (and the node that flew them)."""
    from shoal_agents.cluster import node_id

    _key, policy = policy_on_node(ref)
    return batch_metrics(policy, get(task_name), seeds), node_id()


def _ray_rows(
    plan: list[tuple[Task, Entry, int, Policy]], episodes: int,
    rows: dict[str, dict[str, list[dict[str, Any]]]], address: str | None, show: bool,
) -> list[str]:  # fmt: skip
    """Every batch of ``plan`` as a Ray task; fills ``rows`` in the local backend's order."""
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
                refs[key] = ray.put(policy_ref(policy if e.policy is not None else spec))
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


def summarize(
    tasks: list[Task], entries: list[Entry], rows: dict[str, dict[str, list[dict[str, Any]]]],
    episodes: int, reps: int,
) -> dict[str, Any]:  # fmt: skip
    """IQM and CI of every metric, and the probability of improvement on the reference."""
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
        ref = per.get(REFERENCE)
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
        "reference": REFERENCE,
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
    lines = [
        f"IQM [95 % stratified-bootstrap CI] over {result['episodes']} test episodes per task "
        f"(rliable, {result['reps']} resamples); lower is better. P(better than "
        f"{result['reference']}): the probability that an episode of the policy has a lower "
        "slot RMSE than one of the adaptive SMC.",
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


def plot(result: dict[str, Any], path: Path) -> None:
    """``bench.png``: per task, each policy's slot RMSE and p95 distance (IQM, 95 % CI), log
    scale; an infinite IQM (more than a quarter of the episodes ended early) is marked ∞ at the
    panel's right edge."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["results"])
    labels = [p["label"] for p in result["policies"]]
    cols = min(4, len(names))
    nrows = math.ceil(len(names) / cols)
    size = (3.6 * cols, (0.35 * len(labels) + 2.2) * nrows)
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
    fig.suptitle(f"Shoal-Bench: IQM and 95 % CI over {result['episodes']} test episodes "
                 "(lower is better; ∞: more than a quarter ended early)", fontsize=10)  # fmt: skip
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def list_tasks() -> list[dict[str, Any]]:
    """Every task's description (``--list``)."""
    from shoal.tasks import TASKS

    return [t.to_dict() for t in TASKS.values()]
