"""shoal-agents: train, evaluate and compare follower policies against Shoal's SMC.

Every command fails with one line on stderr and a non-zero exit: 2 for bad arguments, files
or data (argparse's own usage errors included), 1 for anything unexpected (``--verbose``
shows its traceback), 128 + the signal number when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from shoal._core import ANALYTIC_KINDS

from shoal_agents.version import __version__

log = logging.getLogger("shoal_agents")
PROG = "shoal-agents"
POLICY_HELP = ("adaptive_smc, adaptive_smc_mpc, traditional_smc, pid, zero, random, the path "
               "of an SB3 model.zip written by train, of an RLlib checkpoint folder written "
               "by train --backend rllib (RLlib checkpoints are pickles: only load those "
               "you made or trust), or of a .pt written by bc")  # fmt: skip
ADDRESS_HELP = ("Ray cluster address (auto or HOST:PORT); default: "
                "$RAY_ADDRESS, else a local Ray on this machine")  # fmt: skip


# The largest counts the commands take: a larger one is a usage error naming its limit.
MAX_EPISODES = 1_000_000  # --episodes: shoal_agents.dataset.MAX_EPISODES (not imported here)
MAX_STEPS = 1_000_000  # control steps per episode (--steps, --episode-steps)
MAX_TIMESTEPS = 10**10  # --timesteps, --eval-every
MAX_COUNT = 10_000  # processes, shards, runners, threads, epochs, DAgger rounds, …
MAX_SEED = 2**32 - 1  # the first world / environment seed
MAX_REPS = 1_000_000  # --reps: shoal_agents.bench.MAX_REPS (not imported here)


# ---- argument types: argparse turns their errors into a usage line and exit status 2 --------


def _int_in(low: int, high: int, limit: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be ≥ {low}, got {value}")
        if value > high:
            raise argparse.ArgumentTypeError(f"must be ≤ {high:_} ({limit}), got {value:_}")
        return value

    parse.__name__ = "positive int" if low == 1 else "non-negative int"
    return parse


positive_int = _int_in(1, MAX_COUNT, "MAX_COUNT")
non_negative_int = _int_in(0, MAX_COUNT, "MAX_COUNT")
episodes_int = _int_in(1, MAX_EPISODES, "MAX_EPISODES")
steps_int = _int_in(1, MAX_STEPS, "MAX_STEPS")
timesteps_int = _int_in(1, MAX_TIMESTEPS, "MAX_TIMESTEPS")
eval_every_int = _int_in(0, MAX_TIMESTEPS, "MAX_TIMESTEPS")
seed_int = _int_in(0, MAX_SEED, "MAX_SEED")
reps_int = _int_in(100, MAX_REPS, "MAX_REPS")


def non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number ≥ 0, got {text}")
    return value


def positive_float(text: str) -> float:
    value = non_negative_float(text)
    if value == 0:
        raise argparse.ArgumentTypeError("must be a finite number > 0, got 0")
    return value


def unit_float(text: str) -> float:
    value = non_negative_float(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be within [0, 1], got {text}")
    return value


def existing_file(text: str) -> Path:
    path = Path(text)
    if not path.is_file():
        why = "is a folder" if path.is_dir() else "does not exist"
        raise argparse.ArgumentTypeError(f"{text} {why}")
    return path


def existing_path(text: str) -> Path:
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text} does not exist")
    return path


# ---- the parser's shared pieces ----------------------------------------------------------------


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """The default after the help text, unless the text already says it or there is none."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or action.default is False or "default" in text:
            return text
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one line, not the usage block
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Given(argparse.Action):
    """Store the value and note that it was given (``<dest>_given``)."""

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        setattr(namespace, self.dest, values)
        setattr(namespace, f"{self.dest}_given", True)


def _scenario_or_task(parser: argparse.ArgumentParser) -> None:
    """``--scenario``, or ``--task`` (a bench task: its training scenario and environment
    settings), and the observation's options."""
    parser.add_argument("--scenario", default="paper", action=_Given,
                        help="preset name or scenario TOML path")  # fmt: skip
    parser.set_defaults(scenario_given=False)
    parser.add_argument("--task", default=None,
                        help="a Shoal-Bench task (bench --list): its training scenario and "
                        "environment (observation version, reward); seeds stay its training "
                        "seeds")  # fmt: skip
    parser.add_argument("--observation-version", type=int, choices=(1, 2), default=None,
                        help="the observation's layout (docs/envs.md; default: 2, or the "
                        "task's)")  # fmt: skip
    parser.add_argument("--controller-state", action="store_true",
                        help="append the follower's own adaptive SMC memory (∫ε, f̃) to the "
                        "observation")  # fmt: skip


def _episode_backends(parser: argparse.ArgumentParser, episode: str) -> None:
    """``--backend local|ray`` and ``--address`` of a command that flies evaluation episodes,
    each ``episode`` tuple a Ray task with the ray backend."""
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help=f"ray: every {episode} episode as a Ray task over a cluster (the same numbers "
        "as local)",
    )
    parser.add_argument("--address", default=None, help=ADDRESS_HELP + " (--backend ray)")


# ---- commands: each one's arguments (_add_<command>) just above it -----------------------------


def _task_args(args: argparse.Namespace) -> dict[str, Any]:
    """``--task``: the bench task's training scenario and environment settings (and a check
    that the command's seeds are the task's training seeds); else ``--scenario``. The result
    has ``scenario`` and the ``FormationTask`` keyword arguments."""
    kwargs: dict[str, Any] = {}
    if getattr(args, "controller_state", False):
        kwargs["controller_state"] = True
    if getattr(args, "task", None) is None:
        version = getattr(args, "observation_version", None)
        if version is not None:
            kwargs["observation_version"] = version
        return {"scenario": args.scenario, **kwargs}
    from shoal.tasks import get

    task = get(args.task)
    if args.scenario_given:
        raise ValueError("--task sets the scenario: give --task or --scenario, not both")
    if getattr(args, "observation_version", None) is not None:
        raise ValueError("--task sets the observation version: drop --observation-version")
    seed = getattr(args, "seed", None)
    count = getattr(args, "episodes", None) or 1
    if (
        args.command == "dataset"
        and seed is not None
        and not (task.train_seeds.start <= seed and seed + count <= task.train_seeds.stop)
    ):
        raise ValueError(f"task {task.name} trains on environment seeds {task.train_seeds.start}"
                         f"–{task.train_seeds.stop - 1}: --seed {seed} --episodes {count} "
                         "reaches outside them")  # fmt: skip
    return {"scenario": task.scenario, **task.kwargs, **kwargs}


def _add_train(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "train",
        help="train a shared follower policy (SB3 PPO or SAC, or RLlib PPO on Ray)",
        description="Train a follower policy shared by every learned follower. "
        "The task (scenario, action mode) is saved with the model, so evaluate "
        "and leaderboard fly it as it was trained. SB3 trains whole rollouts and "
        "RLlib whole iterations: the count reported is the count trained. "
        "--backend rllib: multi-agent PPO with env runners spread over a Ray "
        "cluster; --timesteps counts env steps there (every learned follower acts "
        "once per env step).",
        formatter_class=_Help,
    )
    p.add_argument("--backend", choices=("sb3", "native", "rllib"), default="sb3",
                   help="sb3: Stable-Baselines3 in this process; native: Shoal's own PPO/MAPPO "
                   "on the batched task (the fast route; --critic centralised: MAPPO), "
                   "writing model.pt; rllib: RLlib on Ray")  # fmt: skip
    p.add_argument(
        "--algo", choices=("ppo", "sac"), default="ppo", help="sb3: ppo or sac; rllib: ppo"
    )
    _scenario_or_task(p)
    p.add_argument(
        "--timesteps",
        type=timesteps_int,
        default=100_000,
        help="timesteps to train (rounded up to whole rollouts, and said so)",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="training seed")
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument(
        "--action-mode",
        choices=("absolute", "residual"),
        default="absolute",
        help="residual: actions are corrections added to the adaptive SMC's command",
    )
    p.add_argument(
        "--residual-scale",
        type=non_negative_float,
        default=None,
        help="scale of residual actions (default: the task's, 0.5)",
    )
    p.add_argument(
        "--episode-steps",
        type=steps_int,
        default=None,
        help="truncate training episodes after this many control steps (default: "
        "the scenario's duration)",
    )
    p.add_argument(
        "--config",
        type=existing_file,
        default=None,
        help="hyperparameter TOML (default: the packaged one: ppo.toml, sac.toml, "
        "native_ppo.toml, native_mappo.toml, rllib_ppo.toml)",
    )
    p.add_argument(
        "--eval-every",
        type=eval_every_int,
        default=0,
        help="timesteps between evaluations on held-out seeds (0: none); the best "
        "model is saved as best_model.zip",
    )
    p.add_argument("--eval-episodes", type=positive_int, default=2, help="episodes per evaluation")
    r = p.add_argument_group("rllib and native backends")
    r.add_argument("--address", default=None, help=ADDRESS_HELP)
    r.add_argument(
        "--num-env-runners",
        type=non_negative_int,
        default=2,
        help="remote env runners of 1 CPU each (0: sample in the driver)",
    )
    r.add_argument("--num-envs-per-env-runner", type=positive_int, default=8,
                   help="vectorised envs in each env runner")  # fmt: skip
    r.add_argument(
        "--policies",
        choices=("shared", "per_follower"),
        default="shared",
        help="one policy for every learned follower, or one per follower",
    )
    r.add_argument("--init", type=existing_file, default=None,
                   help="native: start the policy from a behaviour-cloned .pt (bc), its "
                   "observation settings the task's")  # fmt: skip
    r.add_argument(
        "--critic",
        choices=("local", "centralised"),
        default="local",
        help="the value function's input: the agent's observation (independent PPO), or that "
        "and the global state (MAPPO: a centralised critic; the policy still acts on its own "
        "observation)",
    )
    r.add_argument(
        "--env-route",
        choices=("native", "pettingzoo"),
        default="native",
        help="native: an RLlib MultiAgentEnv over the task; pettingzoo: RLlib's "
        "ParallelPettingZooEnv over shoal.formation_v1",
    )
    r.add_argument(
        "--resume", action="store_true", help="continue from the latest checkpoint in --out"
    )
    r.add_argument(
        "--stop-score",
        type=non_negative_float,
        default=None,
        help="stop at the first evaluation whose formation score reaches this (needs --eval-every)",
    )
    p.set_defaults(run=_train)


def _train(args: argparse.Namespace) -> int:
    if args.backend == "rllib":
        return _train_rllib(args)
    if args.backend == "native":
        return _train_native(args)
    if args.init is not None:
        raise ValueError("--init is for --backend native")
    from shoal_agents.train import train

    kwargs = _task_args(args)
    scenario = kwargs.pop("scenario")
    cfg = train(algo=args.algo, scenario=scenario, timesteps=args.timesteps,
                seed=args.seed, out=args.out, action_mode=args.action_mode,
                residual_scale=args.residual_scale, max_episode_steps=args.episode_steps,
                config_path=args.config, eval_every=args.eval_every,
                eval_episodes=args.eval_episodes, progress=sys.stderr.isatty(),
                task_kwargs=kwargs)  # fmt: skip
    asked = cfg["timesteps_requested"]
    note = f" (asked {asked}: rounded up to whole rollouts)" if cfg["timesteps"] != asked else ""
    print(f"trained {args.algo} ({args.action_mode} actions, {scenario}) for "
          f"{cfg['timesteps']} timesteps{note} in {cfg['training_wall_time_s']:.1f} s → "
          f"{args.out / 'model.zip'}")  # fmt: skip
    best = cfg.get("best_model")
    if best:
        print(f"best evaluation at {best['timesteps']} timesteps (steady-state RMSE "
              f"{best['position_rmse_ss']:.4g} m) → {args.out / 'best_model.zip'}")  # fmt: skip
    return 0


def _train_native(args: argparse.Namespace) -> int:
    from shoal_agents.native_ppo import load_native_config, train_native

    if args.algo != "ppo":
        raise ValueError(f"--backend native trains PPO (MAPPO with --critic centralised); "
                         f"--algo {args.algo} is SB3's only")  # fmt: skip
    kwargs = _task_args(args)
    scenario = kwargs.pop("scenario")
    kwargs["action_mode"] = args.action_mode
    if args.residual_scale is not None:
        kwargs["residual_scale"] = args.residual_scale
    if args.episode_steps is not None:
        kwargs["max_episode_steps"] = args.episode_steps
    cfg = load_native_config(args.config, args.critic)
    r = train_native(scenario=scenario, timesteps=args.timesteps, seed=args.seed, out=args.out,
                     config=cfg, task_kwargs=kwargs, eval_every=args.eval_every,
                     eval_episodes=args.eval_episodes, progress=sys.stderr.isatty(),
                     init=args.init)  # fmt: skip
    algo = "MAPPO" if cfg.critic == "centralised" else "PPO"
    print(f"trained native {algo} ({args.action_mode} actions, {scenario}) for "
          f"{r['timesteps']} follower steps ({r['env_steps']} env steps) in "
          f"{r['training_wall_time_s']:.1f} s, {r['timesteps_per_s']:.0f} steps/s → "
          f"{args.out / 'model.pt'}")  # fmt: skip
    if r["curve"]:
        last = r["curve"][-1]
        print(f"last validation: slot RMSE {last['slot_rmse']:.4g} m (the adaptive SMC's "
              f"{r['smc_slot_rmse']:.4g} m on the same seeds)")  # fmt: skip
    return 0


def _train_rllib(args: argparse.Namespace) -> int:
    if args.algo != "ppo":
        raise ValueError(f"--backend rllib trains PPO; --algo {args.algo} is SB3's only")
    from shoal_agents.rllib import train_rllib

    if args.init is not None:
        raise ValueError("--init is for --backend native")
    kwargs = _task_args(args)
    scenario = kwargs.pop("scenario")
    cfg = train_rllib(scenario=scenario, timesteps=args.timesteps, seed=args.seed,
                      out=args.out, action_mode=args.action_mode,
                      residual_scale=args.residual_scale,
                      max_episode_steps=args.episode_steps, config_path=args.config,
                      eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                      address=args.address, num_env_runners=args.num_env_runners,
                      num_envs_per_env_runner=args.num_envs_per_env_runner,
                      policies=args.policies, env_route=args.env_route, resume=args.resume,
                      stop_score=args.stop_score, progress=sys.stderr.isatty(),
                      critic=args.critic, task_kwargs=kwargs, bench_task=args.task)  # fmt: skip
    c = cfg["cluster"]
    algo = "MAPPO" if args.critic == "centralised" else "PPO"
    print(f"trained RLlib {algo} ({args.action_mode} actions, {scenario}, {args.policies} "
          f"policy) for {cfg['env_steps']} env steps ({cfg['agent_steps']} agent steps; asked "
          f"{cfg['timesteps_requested']}) in {cfg['training_wall_time_s']:.1f} s on "
          f"{c['nodes']} node(s) / {c['cpus']} CPUs → {args.out / 'checkpoint'}")  # fmt: skip
    final = cfg.get("final_evaluation")
    if final:
        print(f"final evaluation: steady-state RMSE {final['position_rmse_ss']:.4g} m, "
              f"formation score {final['formation_score']:.4f}")  # fmt: skip
    return 0


def _add_evaluate(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score a policy on held-out seeds",
        description="Score a policy: steady-state position RMSE and max error "
        "after convergence (m), the formation-keeping scores (ℓ = 1 m and "
        "0.25 m), chattering, effort and collisions, with 95 % CIs over "
        "episodes. Learned policies fly the task they were trained on.",
        formatter_class=_Help,
    )
    p.add_argument("--policy", required=True, help=POLICY_HELP)
    p.add_argument(
        "--scenario",
        default=None,
        help="preset or TOML path (default: the policy's own, else paper)",
    )
    p.add_argument("--episodes", type=episodes_int, default=5, help="episodes (world seeds)")
    p.add_argument("--seed", type=seed_int, default=0, help="first world seed")
    p.add_argument(
        "--steps",
        type=steps_int,
        default=None,
        help="control steps per episode (default: the scenario's duration)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the full result here")
    p.add_argument("--inference-budget", type=positive_float, default=None, metavar="S",
                   help="seconds each inference call of an .onnx policy may take (default: "
                   "$SHOAL_ONNX_BUDGET_S, else 1)")  # fmt: skip
    p.set_defaults(run=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
    from shoal_agents.evaluation import evaluate
    from shoal_agents.loading import load_policy

    if args.json is not None:
        from shoal_agents.files import check_out_file

        check_out_file(args.json, what="--json")
    policy = load_policy(args.policy, seed=args.seed, inference_budget=args.inference_budget)
    _torch_threads(args)
    r = evaluate(policy, scenario=args.scenario, episodes=args.episodes, seed=args.seed,
                 steps=args.steps)  # fmt: skip
    ci = "" if len(r.seeds) < 2 else " (± 95 % CI)"
    mode = "" if policy.is_analytic else f", {r.task.get('action_mode', 'absolute')} actions"
    print(f"{r.policy} on {r.scenario}{mode}, {_plural(len(r.seeds), 'episode')}{ci}:")
    short = _too_short(r, args.steps)
    if short:
        print(f"  steady-state position RMSE and max error after convergence: none, {short}")
    else:
        print(
            f"  steady-state position RMSE {_pm(r.position_rmse_ss, r.position_rmse_ss_ci95)} "
            f"m, max error after convergence {_pm(r.max_error_after, r.max_error_after_ci95)} m"
        )
    print(
        f"  formation score {_pm(r.formation_score, r.formation_score_ci95)} "
        f"(ℓ = {r.score_length:g} m), "
        f"{_pm(r.formation_score_tight, r.formation_score_tight_ci95)} "
        f"(ℓ = {r.tight_score_length:g} m)"
    )
    print(
        f"  chattering {r.chattering_index:.1f} N/s, effort {r.control_effort:.0f} N²s, "
        f"episodes with collisions {r.collisions}, ended early {r.ended_early}"
    )
    if args.json is not None:
        from shoal_agents.files import atomic_write

        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(args.json, json.dumps(r.to_dict(), indent=2) + "\n")
    return 0


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _too_short(r: Any, steps: int | None) -> str | None:
    """Why there is no steady state when ``--steps`` ends the episodes before the convergence
    time: the episodes' length, that time and the steps it needs; else None."""
    if steps is None:
        return None
    import math

    from shoal import Scenario

    dt = Scenario(r.scenario).control_dt
    conv = float(r.convergence_time)
    if steps * dt >= conv - 1e-9:
        return None
    needed = math.ceil(conv / dt - 1e-9)
    return (f"the episodes ({steps} steps = {steps * dt:g} s) are shorter than the "
            f"convergence time ({conv:g} s): --steps {needed} or more")  # fmt: skip


def _pm(mean: float, ci: float) -> str:
    if mean != mean or mean in (float("inf"), float("-inf")):
        return "∞ (an episode ended before convergence)" if mean == float("inf") else "n/a"
    return f"{mean:.4g}" + ("" if ci != ci else f" ± {ci:.2g}")


def _add_dataset(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "dataset",
        help="expert dataset from an analytic controller",
        description="Write an expert dataset: the multi-agent format (numpy "
        "only) and, for adaptive_smc, its Minari view (follower_0). Never "
        "overwrites; an interrupted run leaves nothing.",
        formatter_class=_Help,
    )
    p.add_argument(
        "--controller",
        default="adaptive_smc",
        choices=ANALYTIC_KINDS,
        help="the expert that flies the episodes",
    )
    _scenario_or_task(p)
    p.add_argument("--episodes", type=episodes_int, default=10, help="episodes to write")
    p.add_argument(
        "--noise",
        type=unit_float,
        default=0.0,
        help="exploration noise while recording (DART): the standard deviation of Gaussian "
        "noise on the expert's normalised action; the label stays its clean action "
        "(adaptive_smc only)",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="environment seed of the first episode")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="dataset folder (must not exist; with --backend ray: or be this command's "
        "interrupted run, which is resumed)",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: processes on this machine; ray: shards as Ray tasks over a cluster",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="local: episode processes (default 2); ray: shards at once (default: the "
        "cluster's CPUs)",
    )
    p.add_argument("--address", default=None, help=ADDRESS_HELP + " (--backend ray)")
    p.add_argument(
        "--episodes-per-shard",
        type=positive_int,
        default=None,
        help="--backend ray: episodes per Ray task (default: up to 8, two shards per worker)",
    )
    p.set_defaults(run=_dataset)


def _dataset(args: argparse.Namespace) -> int:
    """The ``dataset`` command. Exit status: 0 written; 2 bad arguments or an I/O error (one
    line on stderr naming the target and the OS reason); 1 a worker died; 128 + the signal
    (130 SIGINT, 143 SIGTERM) when interrupted — the partial folder is removed either way."""
    from shoal_agents.dataset import WorkerDiedError, generate, generate_ray

    if args.backend == "ray":
        return _dataset_ray(args, generate_ray)
    if args.address is not None or args.episodes_per_shard is not None:
        raise ValueError("--address and --episodes-per-shard are for --backend ray")
    scenario, recipe = _recipe(args)
    try:
        r = generate(args.controller, args.episodes, args.seed, args.out,
                     scenario=scenario, workers=args.workers or 2, recipe=recipe)  # fmt: skip
    except KeyboardInterrupt as err:
        signum = getattr(err, "signum", signal.SIGINT)
        print(f"{PROG}: interrupted by {signal.Signals(signum).name}; nothing written to "
              f"{args.out}", file=sys.stderr)  # fmt: skip
        return 128 + signum
    except OSError as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return 2
    except WorkerDiedError as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return 1
    for p in r["removed_partials"]:
        print(f"{PROG}: removed {p}, left by a killed run", file=sys.stderr)
    for p in r["stale"]:
        print(f"{PROG}: left {p}", file=sys.stderr)
    minari = f" (Minari id {r['minari_id']})" if r["minari_id"] else ""
    print(f"wrote {_plural(r['episodes'], 'episode')} to {r['out']}{minari}")
    return 0


def _recipe(args: argparse.Namespace) -> tuple[str, Any]:
    """The dataset's scenario and ``Recipe`` from ``--task``/``--scenario``, ``--noise``,
    ``--observation-version`` and ``--controller-state``."""
    from shoal_agents.dataset import Recipe

    kwargs = _task_args(args)
    recipe = Recipe(noise=args.noise,
                    observation_version=int(kwargs.get("observation_version", 2)),
                    controller_state=bool(kwargs.get("controller_state", False)),
                    task=getattr(args, "task", None))  # fmt: skip
    return kwargs["scenario"], recipe


def _dataset_ray(args: argparse.Namespace, generate_ray: Callable[..., dict[str, Any]]) -> int:
    """``dataset --backend ray``: interrupted runs keep their finished shards (the same
    command resumes them)."""
    scenario, recipe = _recipe(args)
    try:
        r = generate_ray(args.controller, args.episodes, args.seed, args.out,
                         scenario=scenario, address=args.address, workers=args.workers,
                         episodes_per_shard=args.episodes_per_shard, recipe=recipe)  # fmt: skip
    except KeyboardInterrupt as err:
        signum = getattr(err, "signum", signal.SIGINT)
        name = signal.Signals(signum).name
        print(f"{PROG}: interrupted by {name}; the finished shards are kept in {args.out}: "
              "run the same command again to resume", file=sys.stderr)  # fmt: skip
        return 128 + signum
    except OSError as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return 2
    minari = f" (Minari id {r['minari_id']})" if r["minari_id"] else ""
    if r["already_complete"]:
        print(f"{r['out']} is complete: {_plural(r['episodes'], 'episode')} verified{minari}")
        return 0
    kept = f", {r['kept']} kept from an interrupted run" if r["kept"] else ""
    nodes = len(set(r["nodes"]))
    print(f"wrote {_plural(r['episodes'], 'episode')} to {r['out']}{minari}: "
          f"{r['generated']} generated on {nodes} node(s){kept}")  # fmt: skip
    return 0


def _add_bc(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "bc",
        help="behaviour-clone an MLP policy from a dataset",
        description="Behaviour-clone an MLP policy from either view of a "
        "dataset, optionally refined by DAgger rounds labelled by the adaptive "
        "SMC.",
        formatter_class=_Help,
    )
    p.add_argument(
        "--dataset",
        type=existing_path,
        required=True,
        help="a dataset folder, its multiagent/ or its minari/ folder",
    )
    p.add_argument(
        "--view",
        choices=("auto", "multiagent", "minari"),
        default="auto",
        help="auto: the multi-agent format if present, else the Minari view",
    )
    p.add_argument("--out", type=Path, required=True, help="the policy .pt to write")
    p.add_argument("--epochs", type=positive_int, default=30, help="behaviour-cloning epochs")
    p.add_argument("--seed", type=seed_int, default=0, help="training seed")
    p.add_argument(
        "--dagger",
        type=non_negative_int,
        default=0,
        help="DAgger rounds after cloning (labels from the adaptive SMC)",
    )
    p.add_argument("--hidden", type=positive_int, nargs="+", default=[256, 256],
                   help="the MLP's hidden layer sizes")  # fmt: skip
    p.add_argument("--frames", type=positive_int, default=1,
                   help="act on the last N observations (a policy with memory; exported with a "
                   "memory input and output)")  # fmt: skip
    p.add_argument(
        "--dagger-episodes",
        type=positive_int,
        default=4,
        help="learner episodes per DAgger round (every follower, training seeds)",
    )
    p.set_defaults(run=_bc)


def _bc(args: argparse.Namespace) -> int:
    from shoal_agents.bc import train_bc

    r = train_bc(args.dataset, args.out, epochs=args.epochs, seed=args.seed,
                 dagger=args.dagger, dagger_episodes=args.dagger_episodes,
                 view=args.view, hidden=tuple(args.hidden), frames=args.frames)  # fmt: skip
    bc_loss = r["losses"][r["bc_epochs"] - 1]
    print(f"behaviour cloning: loss {r['losses'][0]:.4g} → {bc_loss:.4g}; {args.dagger} DAgger "
          f"rounds, {r['samples']} samples; saved {r['out']}")  # fmt: skip
    return 0


def _add_leaderboard(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "leaderboard",
        help="compare policies on held-out seeds and flows",
        description="Compare policies on held-out seeds in the scenario's flow "
        "and in unseen flows; ranked by steady-state position RMSE (m). Writes "
        "leaderboard.md, .json and .png.",
        formatter_class=_Help,
    )
    default_policies = [*ANALYTIC_KINDS, "zero"]
    p.add_argument("--policies", nargs="+", default=default_policies, help=POLICY_HELP)
    p.add_argument("--scenario", default="paper", help="preset name or scenario TOML path")
    p.add_argument("--episodes", type=episodes_int, default=5,
                   help="episodes (world seeds) per policy and flow set")  # fmt: skip
    p.add_argument(
        "--steps",
        type=steps_int,
        default=None,
        help="control steps per episode (default: the scenario's duration)",
    )
    p.add_argument("--out", type=Path, default=Path("out/leaderboard"),
                   help="folder for leaderboard.md, .json and .png")  # fmt: skip
    _episode_backends(p, "(policy, flow set, seed)")
    p.set_defaults(run=_leaderboard)


def _leaderboard(args: argparse.Namespace) -> int:
    from shoal_agents.leaderboard import leaderboard

    if args.backend != "ray" and args.address is not None:
        raise ValueError("--address is for --backend ray")
    with terminate_as_interrupt():
        r = leaderboard(args.policies, args.out, episodes=args.episodes, steps=args.steps,
                        scenario=args.scenario, backend=args.backend,
                        address=args.address)  # fmt: skip
    print(r["table"], end="")
    print(f"wrote {args.out}/leaderboard.md, .json and .png")
    return 0


def _add_bench(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "bench",
        help="Shoal-Bench: policies on the frozen tasks, IQM with bootstrap CIs",
        description="Fly policies on the frozen tasks' test seeds (shoal.tasks) and report "
        "each metric as the interquartile mean over the episodes with its 95 % stratified "
        "bootstrap CI (rliable), and the probability of improving on the adaptive SMC. "
        "Writes bench.json, bench.md and bench.png (docs/bench.md).",
        formatter_class=_Help,
    )
    p.add_argument("--list", action="store_true", help="list the tasks and exit")
    p.add_argument("--json", action="store_true", help="with --list: as JSON")
    p.add_argument("--tasks", nargs="+", default=None, help="task names (default: all)")
    p.add_argument("--policies", nargs="+", default=None,
                   help=POLICY_HELP + ", or of an .onnx written by export; LABEL=SPEC names "
                   "one, and {task} in SPEC is each task's name (default: adaptive_smc "
                   "pid)")  # fmt: skip
    p.add_argument("--episodes", type=episodes_int, default=None,
                   help="test episodes per task and policy (the first test seeds; default "
                   "10)")  # fmt: skip
    p.add_argument(
        "--reps",
        type=reps_int,
        default=None,
        help="bootstrap resamples per confidence interval (100 to 1,000,000; default 2000)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for bench.json, .md, .png (checked before anything flies)",
    )
    p.add_argument("--rebench", nargs="+", metavar="LABEL", default=None,
                   help="re-fly these rows of --out's bench.json and keep the others (after "
                   "checking that the adaptive SMC's episodes are the stored ones)")  # fmt: skip
    p.add_argument("--inference-budget", type=positive_float, default=None, metavar="S",
                   help="seconds each inference call of an .onnx policy may take (default: "
                   "$SHOAL_ONNX_BUDGET_S, else 1)")  # fmt: skip
    p.add_argument("--skip-missing", action="store_true",
                   help="leave a row out of a task where its model files (SPEC with {task}) "
                   "do not exist, rather than fail")  # fmt: skip
    _episode_backends(p, "(task, policy, seed)")
    p.set_defaults(run=_bench)


def _bench(args: argparse.Namespace) -> int:
    if args.list:  # the frozen tasks' own facts: no world is built, nothing heavy imported
        from shoal.tasks import TASKS

        tasks = [t.to_dict() for t in TASKS.values()]
        if args.json:
            print(json.dumps(tasks, indent=1))
            return 0
        print(_task_table(tasks), end="")
        return 0
    from shoal_agents import bench

    if args.json:
        raise ValueError("--json is for --list")
    if args.out is None:
        raise ValueError("bench needs --out (or --list)")
    if args.backend != "ray" and args.address is not None:
        raise ValueError("--address is for --backend ray")
    if args.rebench is not None:
        given = [f"--{k.replace('_', '-')}" for k in ("tasks", "policies", "episodes", "reps")
                 if getattr(args, k) is not None]  # fmt: skip
        if given or args.skip_missing or args.backend != "local":
            extra = given + (["--skip-missing"] if args.skip_missing else []) + (
                ["--backend"] if args.backend != "local" else [])  # fmt: skip
            raise ValueError(f"--rebench reads the tasks, policies, episodes and resamples "
                             f"from --out's bench.json: drop {' '.join(extra)}")  # fmt: skip
        with terminate_as_interrupt():
            r = bench.rebench(args.rebench, args.out, inference_budget=args.inference_budget)
        print(bench.markdown(r), end="")
        print(f"re-flew {', '.join(args.rebench)}: wrote {args.out}/bench.json, bench.md and "
              "bench.png")  # fmt: skip
        return 0
    with terminate_as_interrupt():
        r = bench.bench(args.tasks or bench_task_names(), args.policies or DEFAULT_BENCH,
                        args.out, episodes=10 if args.episodes is None else args.episodes,
                        reps=2000 if args.reps is None else args.reps, backend=args.backend,
                        address=args.address, skip_missing=args.skip_missing,
                        inference_budget=args.inference_budget)  # fmt: skip
    print(bench.markdown(r), end="")
    print(f"wrote {args.out}/bench.json, bench.md and bench.png")
    return 0


DEFAULT_BENCH = ["adaptive_smc", "pid"]


def _task_table(tasks: list[dict[str, Any]]) -> str:
    """``bench --list``: one row per task with what a policy for it must take and give (the
    training scenario, the observation version, one follower's observation and action sizes,
    the followers), its seeds, then each task's description."""
    head = ("task", "scenario (test)", "obs version", "obs size", "action size", "followers",
            "train seeds", "test seeds")  # fmt: skip
    rows = []
    for t in tasks:
        scen = t["scenario"] + ("" if t["test_scenario"] == t["scenario"]
                                else f" ({t['test_scenario']})")  # fmt: skip
        train, test = t["train_seeds"], t["test_seeds"]
        rows.append((t["name"], scen, f"v{t['kwargs'].get('observation_version', 2)}",
                     str(t["observation_size"]), str(t["action_size"]), str(t["followers"]),
                     f"{train[0]}–{train[1] - 1}", f"{test[0]}–{test[1] - 1}"))  # fmt: skip
    widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
             for r in (head, *rows)]  # fmt: skip
    lines.append("")
    lines += [f"{t['name']} ({t['gym_id']}): {t['description']}" for t in tasks]
    lines.append("")
    lines.append("Train a policy for a task with `shoal-agents train --task NAME` (its scenario, "
                 "observation and reward); its gym id is `shoal/bench-NAME`.")  # fmt: skip
    return "\n".join(lines) + "\n"


def _add_export(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "export",
        help="export a learned policy to ONNX with its observation/action contract",
        description="Write an SB3 model.zip or a behaviour-cloned .pt as an ONNX model "
        "(input observation, output action, float32) and its contract (.json beside it), "
        "checked against the source policy to 1e-5; evaluate and bench run it through "
        "onnxruntime.",
        formatter_class=_Help,
    )
    p.add_argument("--policy", required=True, help="an SB3 model.zip or a bc .pt")
    p.add_argument("--out", type=Path, required=True, help="the .onnx file to write")
    p.set_defaults(run=_export)


def _export(args: argparse.Namespace) -> int:
    from shoal_agents.files import check_out_file

    check_out_file(args.out.with_suffix(".json"), what="the contract")  # --out: _precheck
    from shoal_agents.deploy import export_onnx
    from shoal_agents.loading import load_policy

    with terminate_as_interrupt():
        contract = export_onnx(load_policy(args.policy), args.out)
    print(f"wrote {args.out} and {args.out.with_suffix('.json')} (observation "
          f"{contract['input']['shape'][1]}, action {contract['output']['shape'][1]}; "
          f"max |ONNX − source| {contract['max_abs_difference']:.2g} over "
          f"{contract['checked_observations']} observations)")  # fmt: skip
    return 0


class Terminated(KeyboardInterrupt):
    """SIGTERM inside ``terminate_as_interrupt``: unwinds like Ctrl-C (temporary files are
    removed, nothing half written stays), exit status 143."""

    signum = signal.SIGTERM


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Inside the block SIGTERM raises ``Terminated`` (if nobody else handles it and this is
    the main thread): a command that writes results unwinds and leaves the old ones whole."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):  # fmt: skip
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise Terminated("SIGTERM")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def bench_task_names() -> list[str]:
    from shoal.tasks import names

    return names()


def _add_sweep(sub: argparse._SubParsersAction[_Parser]) -> None:
    p = sub.add_parser(
        "sweep",
        help="hyperparameter sweep with Ray Tune, optimising the formation score",
        description="Ray Tune over SB3 or RLlib hyperparameters: each trial trains, "
        "is evaluated on held-out seeds and reports the formation score. Writes "
        "sweep.json and best.toml (a train --config).",
        formatter_class=_Help,
    )
    p.add_argument("--config", type=existing_file, default=None, help="the sweep TOML")
    p.add_argument("--out", type=Path, default=None, help="sweep folder")
    p.add_argument("--address", default=None, help=ADDRESS_HELP)
    p.add_argument("--example", action="store_true", help="print the example sweep config")
    p.set_defaults(run=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    from importlib import resources

    if args.example:
        print(resources.files("shoal_agents").joinpath("configs/sweep.toml").read_text(), end="")
        return 0
    if args.config is None or args.out is None:
        raise ValueError("sweep needs --config and --out (or --example)")
    from shoal_agents.sweep import sweep

    r = sweep(args.config, args.out, address=args.address)
    metric = r["metric"]
    print(f"{len(r['trials'])} trials by {metric} ({r['mode']}), best first:")
    for t in r["trials"]:
        score = "failed: " + t["error"] if t["error"] else f"{metric} {t[metric]:.6g}"
        swept = {k: t["config"].get(k) for k in r["space"]}
        print(f"  {score}  {json.dumps(swept)}")
    print(f"wrote {args.out}/sweep.json and best.toml (train --config {args.out}/best.toml)")
    return 0


# ---- the parser ----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """The global options, then each command in ``--help``'s order: its ``_add_<command>`` adds
    its parser and arguments and sets ``run`` to the command."""
    parser = _Parser(prog=PROG, description=__doc__.split("\n\n")[0].split(": ", 1)[1],
                     formatter_class=_Help)  # fmt: skip
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="debug messages, and the traceback of an unexpected error",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    parser.add_argument(
        "--torch-threads",
        type=positive_int,
        default=1,
        help="torch's intra-op threads: the policies are small MLPs, for which "
        "more threads only contend with the simulator",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (_add_train, _add_evaluate, _add_dataset, _add_bc, _add_leaderboard, _add_bench,
                _add_export, _add_sweep):  # fmt: skip
        add(sub)
    return parser


def _configure_logging(verbose: bool, quiet: bool) -> None:
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{PROG}: %(message)s"))
    log.handlers[:] = [handler]
    log.setLevel(level)
    log.propagate = False


def _torch_threads(args: argparse.Namespace) -> None:
    """``--torch-threads``, applied once torch is imported (commands import it only after their
    arguments are checked: a usage error never waits for torch)."""
    if "torch" in sys.modules and _uses_torch(args):
        sys.modules["torch"].set_num_threads(args.torch_threads)


def _uses_torch(args: argparse.Namespace) -> bool:
    specs = [getattr(args, "policy", None), *(getattr(args, "policies", None) or [])]
    learned = any(str(s).endswith((".zip", ".pt")) or Path(str(s)).is_dir() for s in specs if s)
    return args.command in ("train", "bc") or learned


#: Each command's output: a folder or a file (checked before anything heavy is imported).
_OUTPUTS = {"train": "folder", "dataset": "folder", "leaderboard": "folder", "bench": "folder",
            "sweep": "folder", "bc": "file", "export": "file"}  # fmt: skip


def _precheck(args: argparse.Namespace) -> None:
    """What the arguments name, checked before a command imports anything heavy (torch, SB3,
    Ray, matplotlib) or flies an episode: the scenario (a preset or a file), the task, and
    that the outputs can be written."""
    from shoal_agents.files import check_out_file, check_out_folder

    scenario = getattr(args, "scenario", None)
    if scenario is not None and getattr(args, "scenario_given", True):
        from shoal import scenario_presets

        presets = scenario_presets()
        if scenario not in presets and Path(scenario).is_dir():
            raise ValueError(f"--scenario {scenario} is a folder, not a scenario TOML file")
        if scenario not in presets and not Path(scenario).is_file():
            raise ValueError(f"unknown scenario {scenario!r}: neither a preset nor a file "
                             f"(presets: {', '.join(presets)})")  # fmt: skip
    if getattr(args, "task", None) is not None:
        from shoal.tasks import get

        get(args.task)
    out = getattr(args, "out", None)
    kind = _OUTPUTS.get(args.command)
    if out is None or kind is None or (args.command == "bench" and args.list):
        return
    if args.command == "export" and out.suffix != ".onnx":
        raise ValueError(f"--out must end in .onnx, got {out}")
    if kind == "file":
        check_out_file(out)
    else:
        check_out_folder(out)


def main(argv: list[str] | None = None) -> int:
    """The CLI; returns the exit status."""
    args = build_parser().parse_args(argv)
    _configure_logging(args.verbose, args.quiet)
    from shoal import ScenarioError

    cancel = None
    # A command leaves the process's SIGINT and SIGTERM handled as it found them: Ray installs
    # handlers of its own (at import of ray.tune, at ray.init) and keeps them after it stops,
    # which would change what a signal does to a program that calls main() and goes on.
    handlers = _signal_handlers()
    try:
        _precheck(args)
        if _uses_torch(args):  # set when the command imports torch, after its own checks
            from shoal.hooks import after_import

            n = args.torch_threads
            cancel = after_import("torch", lambda torch: torch.set_num_threads(n))
        return int(args.run(args))
    except BrokenPipeError:  # `shoal-agents bench --list | head`: the reader has gone
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return 0
    except (ValueError, ScenarioError, OSError) as err:
        if args.verbose:
            log.exception("error")
        msg = " ".join(str(err).split()) or type(err).__name__
        print(f"{PROG}: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        signum = int(getattr(err, "signum", signal.SIGINT))
        print(f"{PROG}: interrupted by {signal.Signals(signum).name}", file=sys.stderr)
        return 128 + signum
    except Exception as err:
        if args.verbose:
            log.exception("unexpected error")
        msg = " ".join(str(err).split()) or "(no message)"
        print(f"{PROG}: unexpected {type(err).__name__}: {msg} (--verbose shows the "
              "traceback)", file=sys.stderr)  # fmt: skip
        return 1
    finally:
        if cancel is not None:
            cancel()
        for sig, handler in handlers.items():
            if handler is not None:  # None: installed outside Python, left as it is
                signal.signal(sig, handler)


def _signal_handlers() -> dict[int, Any]:
    """SIGINT's and SIGTERM's handlers now (none outside the main thread, which cannot set
    them)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}


if __name__ == "__main__":
    raise SystemExit(main())
