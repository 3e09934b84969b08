"""Hyperparameter sweeps with Ray Tune: ``shoal-agents sweep --config sweep.toml``.

Each trial trains a follower policy (SB3 PPO/SAC through ``train``, or RLlib PPO through
``train_rllib`` sampling in the trial's own process) with the fixed hyperparameters of the
``[fixed]`` table and one draw of the ``[space]`` table, then evaluates it on held-out seeds
(``evaluate``, world seeds 10000, …) and reports the formation score — the metric the sweep
optimises (``metric``: ``formation_score`` or ``formation_score_tight``, maximised, or
``position_rmse_ss``, minimised). Trials take 1 CPU each and run wherever the cluster has one.

The config file (see ``configs/sweep.toml``, packaged)::

    [sweep]
    backend = "sb3"            # "sb3" or "rllib"
    algo = "ppo"               # sb3: "ppo" or "sac"; rllib: "ppo"
    scenario = "paper"
    action_mode = "residual"   # as train's --action-mode
    residual_scale = 0.5       # optional: as train's --residual-scale
    timesteps = 8192           # per trial (SB3: agent steps; RLlib: env steps)
    episode_steps = 300        # optional: training episodes' length
    num_samples = 4            # trials
    max_concurrent = 2         # trials at once (default: as many as fit)
    metric = "formation_score"
    eval_episodes = 2
    seed = 0

    [fixed]                    # hyperparameters of every trial (train's config keys)
    num_envs = 4

    [space]                    # Ray Tune search space, one distribution per key
    learning_rate = { loguniform = [1e-4, 1e-3] }
    n_epochs = { choice = [3, 5, 10] }
    gamma = { uniform = [0.97, 0.995] }
    batch_size = { grid = [128, 256] }   # every value (× num_samples)

What it writes to ``out``: ``tune/`` (Ray Tune's experiment folder, with each trial's run
folder: its artifacts are synced there, so ``sweep.json``'s ``model`` paths are under
``out``), ``sweep.json`` (every trial's hyperparameters and scores, the best first), the best
trial's model as ``best_model.zip`` (SB3) or ``best_checkpoint/`` (RLlib), and ``best.toml``:
the best trial's hyperparameters as a config for ``train --config``, with the whole task it
was trained on in a ``[task]`` table (which the trainers' config loaders skip) and the
``train`` command that reproduces it in its header. On a cluster of several machines, ``out``
must be on a filesystem every node shares (Ray Tune's ``storage_path``).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

from shoal_agents.cluster import connect, require_ray
from shoal_agents.files import atomic_write

BACKENDS = ("sb3", "rllib")
METRICS = {"formation_score": "max", "formation_score_tight": "max", "position_rmse_ss": "min"}
DISTRIBUTIONS = ("loguniform", "uniform", "choice", "randint", "grid")
SWEEP_KEYS = ("backend", "algo", "scenario", "action_mode", "residual_scale", "timesteps",
              "episode_steps", "num_samples", "max_concurrent", "metric", "eval_episodes",
              "seed")  # fmt: skip
# The [sweep] keys that are train's task and run arguments, as best.toml's [task] table.
TASK_KEYS = ("backend", "algo", "scenario", "action_mode", "residual_scale", "episode_steps",
             "timesteps", "seed")  # fmt: skip
EVAL_SEED = 10_000


def load_sweep(path: str | Path) -> dict[str, Any]:
    """The sweep config, checked: ``ValueError`` naming the file and the key otherwise."""
    try:
        cfg = tomllib.loads(Path(path).read_text())
    except OSError as err:
        raise ValueError(f"cannot read sweep config {path}: {err.strerror or err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"sweep config {path} is not valid TOML: {err}") from None
    unknown = set(cfg) - {"sweep", "fixed", "space"}
    if unknown:
        raise ValueError(f"sweep config {path}: unknown tables {sorted(unknown)} (sweep, fixed, "
                         "space)")  # fmt: skip
    sweep = dict(cfg.get("sweep", {}))
    for key in sweep:
        if key not in SWEEP_KEYS:
            raise ValueError(f"sweep config {path}: unknown key sweep.{key} (accepted: "
                             f"{', '.join(SWEEP_KEYS)})")  # fmt: skip
    sweep.setdefault("backend", "sb3")
    sweep.setdefault("algo", "ppo")
    sweep.setdefault("scenario", "paper")
    sweep.setdefault("action_mode", "absolute")
    sweep.setdefault("timesteps", 8192)
    sweep.setdefault("num_samples", 4)
    sweep.setdefault("metric", "formation_score")
    sweep.setdefault("eval_episodes", 2)
    sweep.setdefault("seed", 0)
    if sweep["backend"] not in BACKENDS:
        raise ValueError(f"sweep config {path}: backend must be one of {BACKENDS}")
    if sweep["backend"] == "rllib" and sweep["algo"] != "ppo":
        raise ValueError(f"sweep config {path}: the rllib backend trains ppo")
    if sweep["metric"] not in METRICS:
        raise ValueError(f"sweep config {path}: metric must be one of {sorted(METRICS)}")
    rs = sweep.get("residual_scale")
    if rs is not None and not (isinstance(rs, int | float) and not isinstance(rs, bool)
                               and 0 <= rs < math.inf):  # fmt: skip
        raise ValueError(f"sweep config {path}: sweep.residual_scale must be a number ≥ 0, "
                         f"got {rs!r}")  # fmt: skip
    for key in ("timesteps", "num_samples", "eval_episodes", "max_concurrent",
                "episode_steps"):  # fmt: skip
        v = sweep.get(key)
        if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
            raise ValueError(f"sweep config {path}: sweep.{key} must be an int ≥ 1, got {v!r}")
    space = dict(cfg.get("space", {}))
    if not space:
        raise ValueError(f"sweep config {path}: [space] is empty: nothing to sweep")
    for key, dist in space.items():
        if not (isinstance(dist, dict) and len(dist) == 1 and next(iter(dist)) in DISTRIBUTIONS):
            raise ValueError(f"sweep config {path}: space.{key} must be one of "
                             f"{{{' | '.join(DISTRIBUTIONS)} = [...]}}, got {dist!r}")  # fmt: skip
        ((kind, args),) = dist.items()
        if not isinstance(args, list) or not args:
            raise ValueError(f"sweep config {path}: space.{key}.{kind} needs a list")
        if kind in ("loguniform", "uniform", "randint") and len(args) != 2:
            raise ValueError(f"sweep config {path}: space.{key}.{kind} needs [low, high]")
    fixed = dict(cfg.get("fixed", {}))
    both = set(fixed) & set(space)
    if both:
        raise ValueError(f"sweep config {path}: {sorted(both)} both fixed and swept")
    _check_keys(sweep, {**fixed, **{k: None for k in space}}, path)
    return {"sweep": sweep, "fixed": fixed, "space": space}


def _check_keys(sweep: dict[str, Any], hyper: dict[str, Any], path: str | Path) -> None:
    if sweep["backend"] == "sb3":
        from shoal_agents.train import CONFIG_KEYS, algo_kwargs

        accepted = algo_kwargs(sweep["algo"]) | set(CONFIG_KEYS)
    else:
        from shoal_agents.rllib import CONFIG_KEYS as RLLIB_KEYS
        from shoal_agents.rllib import training_kwargs

        accepted = training_kwargs() | set(RLLIB_KEYS)
    for key in hyper:
        if key not in accepted:
            raise ValueError(f"sweep config {path}: {key!r} is not a {sweep['backend']} "
                             f"{sweep['algo']} hyperparameter")  # fmt: skip


def _space(space: dict[str, Any]) -> dict[str, Any]:
    from ray import tune

    out = {}
    for key, dist in space.items():
        ((kind, args),) = dist.items()
        if kind == "loguniform":
            out[key] = tune.loguniform(*args)
        elif kind == "uniform":
            out[key] = tune.uniform(*args)
        elif kind == "randint":
            out[key] = tune.randint(args[0], args[1] + 1)  # both ends included
        elif kind == "choice":
            out[key] = tune.choice(args)
        else:
            out[key] = tune.grid_search(args)
    return out


def toml_text(table: dict[str, Any]) -> str:
    """A flat table of numbers, strings, booleans and lists of them as TOML."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise ValueError(f"cannot write {v!r} as a TOML value")

    return "".join(f"{k} = {value(v)}\n" for k, v in table.items())


def _trial(config: dict[str, Any], setup: dict[str, Any]) -> None:
    """One Ray Tune trial: train, evaluate on held-out seeds, report."""
    import torch
    from ray import tune

    from shoal_agents.evaluation import evaluate
    from shoal_agents.loading import load_policy

    torch.set_num_threads(1)
    sweep = setup["sweep"]
    hyper = {**setup["fixed"], **config}
    trial = Path(tune.get_context().get_trial_dir())
    trial.mkdir(parents=True, exist_ok=True)
    hyper_file = trial / "hyper.toml"
    header = {"algo": sweep["algo"]} if sweep["backend"] == "sb3" else {}
    atomic_write(hyper_file, toml_text({**header, **hyper}))
    run = trial / "run"
    common = {"scenario": sweep["scenario"], "timesteps": sweep["timesteps"],
              "seed": sweep["seed"], "out": run, "action_mode": sweep["action_mode"],
              "max_episode_steps": sweep.get("episode_steps"),
              "residual_scale": sweep.get("residual_scale"),
              "config_path": hyper_file}  # fmt: skip
    if sweep["backend"] == "sb3":
        from shoal_agents.train import train

        cfg = train(algo=sweep["algo"], **common)
        model = "run/model.zip"
    else:
        from shoal_agents.rllib import train_rllib

        cfg = train_rllib(num_env_runners=0, num_envs_per_env_runner=4, **common)
        model = "run/checkpoint"
    policy = load_policy(str(trial / model))
    r = evaluate(policy, scenario=sweep["scenario"], episodes=sweep["eval_episodes"],
                 seed=EVAL_SEED)  # fmt: skip
    metrics = {
        "formation_score": r.formation_score,
        "formation_score_tight": r.formation_score_tight,
        "position_rmse_ss": r.position_rmse_ss if math.isfinite(r.position_rmse_ss) else 1e9,
        "max_error_after": r.max_error_after if math.isfinite(r.max_error_after) else 1e9,
        "timesteps": int(cfg["timesteps"]),
        "wall_time_s": float(cfg["training_wall_time_s"]),
        "model": model,  # relative to the trial folder, which Tune syncs under --out
    }
    tune.report(metrics)


def sweep(config_path: str | Path, out: Path, *, address: str | None = None) -> dict[str, Any]:
    """Run the sweep of ``config_path`` (module docs); returns the ``sweep.json`` dict."""
    setup = load_sweep(config_path)
    require_ray()
    from ray import tune

    s = setup["sweep"]
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    metric, mode = s["metric"], METRICS[s["metric"]]
    with connect(address) as cluster:
        trainable = tune.with_resources(tune.with_parameters(_trial, setup=setup), {"cpu": 1})
        tuner = tune.Tuner(
            trainable,
            param_space=_space(setup["space"]),
            tune_config=tune.TuneConfig(
                metric=metric,
                mode=mode,
                num_samples=s["num_samples"],
                max_concurrent_trials=s.get("max_concurrent"),
            ),
            # The trials' folders (their models) are synced to out/tune/, not left in Ray's
            # session folder (on another machine's disk, on a cluster).
            run_config=tune.RunConfig(
                name="tune",
                storage_path=str(out),
                verbose=0,
                sync_config=tune.SyncConfig(sync_artifacts=True),
            ),
        )
        grid = tuner.fit()
    trials = []
    for r in grid:
        row = {"config": {**setup["fixed"], **(r.config or {})}, "error": None}
        if r.error is not None:
            row["error"] = str(r.error).strip().splitlines()[-1]
        m = r.metrics or {}
        for k in ("formation_score", "formation_score_tight", "position_rmse_ss",
                  "max_error_after", "timesteps", "wall_time_s", "model"):  # fmt: skip
            row[k] = m.get(k)
        if row["model"] is not None:
            row["model"] = str(Path(r.path) / row["model"])  # the trial's folder under out
        trials.append(row)
    ok = [t for t in trials if t["error"] is None and t[metric] is not None]
    if not ok:
        first = next((t["error"] for t in trials if t["error"]), "no trial reported")
        raise RuntimeError(f"every trial of the sweep failed: {first}")
    sign = -1.0 if mode == "max" else 1.0
    ok.sort(key=lambda t: sign * t[metric])
    failed = [t for t in trials if t not in ok]
    best = ok[0]
    best_model = _keep_best_model(best, out, s["backend"])
    header = {"algo": s["algo"]} if s["backend"] == "sb3" else {}
    task = {k: s[k] for k in TASK_KEYS if s.get(k) is not None}
    atomic_write(
        out / "best.toml",
        f"# best of {len(trials)} trials by {metric} ({mode}): {best[metric]:.6g}\n"
        f"# {train_command(task, out / 'best.toml')}\n"
        + toml_text({**header, **best["config"]})
        + "\n[task]  # the task and run the trials trained (read by you, skipped by train)\n"
        + toml_text(task),
    )
    result = {
        "config": str(config_path),
        "sweep": s,
        "space": setup["space"],
        "metric": metric,
        "mode": mode,
        "cluster": {"nodes": cluster.nodes, "cpus": cluster.cpus},
        "best": best,
        "best_model": best_model,
        "trials": ok + failed,
    }
    atomic_write(out / "sweep.json", json.dumps(result, indent=2, default=str) + "\n")
    return result


def train_command(task: dict[str, Any], config: Path) -> str:
    """The ``shoal-agents train`` command line of ``task`` (best.toml's ``[task]``)."""
    flags = {"backend": "--backend", "algo": "--algo", "scenario": "--scenario",
             "action_mode": "--action-mode", "residual_scale": "--residual-scale",
             "episode_steps": "--episode-steps", "timesteps": "--timesteps",
             "seed": "--seed"}  # fmt: skip
    args = [f"{flags[k]} {task[k]}" for k in flags if k in task]
    return f"shoal-agents train {' '.join(args)} --config {config} --out RUN"


def _keep_best_model(best: dict[str, Any], out: Path, backend: str) -> str | None:
    """Copy the best trial's model to ``out/best_model.zip`` or ``out/best_checkpoint``."""
    import shutil

    src = Path(best["model"]) if best.get("model") else None
    if src is None or not src.exists():
        return None
    dst = out / ("best_model.zip" if backend == "sb3" else "best_checkpoint")
    if dst.is_dir():
        shutil.rmtree(dst)
    if src.is_dir():
        shutil.copytree(src, dst)
    else:
        shutil.copy2(src, dst)
    return str(dst)
