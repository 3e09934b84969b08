"""Score a follower policy on held-out seeds with the core's formation metrics.

Each episode is a full run of the scenario from world seed ``seed + i`` with every follower
flown by the policy — exactly what ``shoal run`` does for an analytic controller on the same
seed, so both report the same numbers (tested). A learned policy is flown on the task it was
trained on (its action mode and observation settings, see ``Policy.task``).

Besides the core's ``World.metrics()`` (Table-2 statistics, the formation-keeping score with
ℓ = the scenario's ``score_length``, effort, chattering), every episode samples each
follower's slot error e = p − p_slot at reset and after every control step — the samples the
core's metrics are computed from (tested: they reproduce its score, its mean distance and its
per-axis maxima after convergence) — and reports, in metres:

- ``position_rmse_ss``, the steady-state position RMSE: sqrt(mean of ‖e‖²) over the samples
  with t ≥ ``convergence_time`` (11 s), pooled over the followers;
- ``max_error_after``: the largest ‖e‖ over those samples and followers;
- ``formation_score_tight``: the formation-keeping score with ℓ = 0.25 m, mean over the
  followers and every sample of exp(−(‖e‖/ℓ)²) — the 1 m score saturates near 1 for every
  working controller (an error of 5 cm costs 0.25 %), 0.25 m separates them.

Means over episodes come with the half-width of their 95 % Student-t confidence interval
(``shoal.stats.mean_ci``: t_{0.975, n−1} · s / √n, from ``scipy.stats.t.ppf``). An episode that
ends (a collision, a vehicle out of the workspace) before ``convergence_time`` has no
steady-state samples: its steady-state errors are ∞.
"""

from __future__ import annotations

import logging
import math
import os
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shoal import METRICS_DEFAULTS, Scenario, World
from shoal.formation import FormationTask
from shoal.stats import mean_ci
from tqdm import tqdm

from shoal_agents.policies import ActFn, Policy, PolicyError

log = logging.getLogger(__name__)

TIGHT_SCORE_LENGTH = 0.25  # m: the leaderboard's second score


@dataclass
class EvaluationResult:
    """Means over the episodes (``*_ci95``: 95 % CI half-widths) and every episode's row."""

    policy: str
    scenario: str
    seeds: list[int]
    formation_score: float
    formation_score_ci95: float
    chattering_index: float
    control_effort: float
    collisions: int
    position_rmse_ss: float = math.nan
    position_rmse_ss_ci95: float = math.nan
    max_error_after: float = math.nan
    max_error_after_ci95: float = math.nan
    formation_score_tight: float = math.nan
    formation_score_tight_ci95: float = math.nan
    score_length: float = METRICS_DEFAULTS["score_length"]
    tight_score_length: float = TIGHT_SCORE_LENGTH
    convergence_time: float = METRICS_DEFAULTS["convergence_time"]
    ended_early: int = 0
    steps: int | None = None
    task: dict[str, Any] = field(default_factory=dict)
    episodes: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (non-finite numbers, e.g. the steady-state error of an episode that
        ended before convergence, become None)."""
        return json_safe(asdict(self))


def iqm(scores: Any) -> float:
    """The interquartile mean of a (runs, tasks) score matrix, pooled: rliable's
    ``metrics.aggregate_iqm`` (scipy's ``trim_mean(…, 0.25)``: ⌊n/4⌋ values cut from each end),
    by a sort (scipy's generic path is ~40× slower, and bench's bootstrap calls it ``reps``
    times; tested equal). An episode that ended early is ∞: in the middle half, so is the IQM."""
    x = np.sort(np.ravel(np.asarray(scores, dtype=np.float64)))
    cut = int(0.25 * x.size)
    return float(np.mean(x[cut : x.size - cut]))


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (strict JSON has no NaN or ∞)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    return obj


def metrics_config(world: World | Scenario) -> dict[str, float]:
    """The scenario's ``[metrics]`` settings (docs/scenarios.md), defaults filled in."""
    return (world.scenario if isinstance(world, World) else world).metrics


class SlotErrors:
    """Every follower's slot error e = p − p_slot of env ``env``, sampled as the core's
    metrics sample it (at reset and after each control step)."""

    def __init__(self, world: World, env: int = 0) -> None:
        self.world = world
        self.env = env
        self.followers = list(world.vehicle_names[1:])
        self.config = metrics_config(world)
        self.times: list[float] = []
        self.errors: list[NDArray[np.float64]] = []
        #: Each follower's propulsive work so far (J): ∑ |τ · ν| over the steps recorded after
        #: the first, τ the applied actuator wrench, ν the body velocity, times control_dt.
        self.work = np.zeros(len(self.followers))

    def record(self, state: dict[str, Any], refs: NDArray[np.float64] | None = None) -> None:
        """Sample the state (``refs``: ``World.references()["eta"]`` now, when the caller
        has it for every env)."""
        pos = state["position"][self.env]
        eta = self.world.references()["eta"] if refs is None else refs
        slots = eta[self.env][:, :3]
        if self.times:  # the first record is the reset's: no step's work yet
            power = np.abs(np.einsum("vi,vi->v", state["applied_wrench"][self.env, 1:],
                                     state["body_velocity"][self.env, 1:]))  # fmt: skip
            self.work += power * self.world.control_dt
        self.times.append(float(state["time"][self.env]))
        self.errors.append(np.asarray(pos[1:] - slots[1:], dtype=np.float64))

    def summary(self, tight_length: float = TIGHT_SCORE_LENGTH) -> dict[str, Any]:
        """Pooled and per-follower steady-state RMSE, max error after convergence and the score
        with ℓ = ``tight_length`` (see the module docstring)."""
        t = np.array(self.times)
        e = np.stack(self.errors)  # (samples, followers, 3)
        d = np.linalg.norm(e, axis=-1)
        after = t >= self.config["convergence_time"] - 1e-9  # the core's rule (metrics.rs)
        per: dict[str, dict[str, float]] = {}
        for j, name in enumerate(self.followers):
            da = d[after, j]
            per[name] = {
                "position_rmse_ss": float(np.sqrt(np.mean(da**2))) if da.size else math.inf,
                "max_error_after": float(da.max()) if da.size else math.inf,
                "formation_score_tight": float(np.mean(np.exp(-((d[:, j] / tight_length) ** 2)))),
                "formation_score": float(
                    np.mean(np.exp(-((d[:, j] / self.config["score_length"]) ** 2)))
                ),
                "mean_distance_after": float(da.mean()) if da.size else math.nan,
            }
        da = d[after]
        tights = list(per.values())
        return {
            "position_rmse_ss": float(np.sqrt(np.mean(da**2))) if da.size else math.inf,
            "max_error_after": float(da.max()) if da.size else math.inf,
            "p95_error_after": float(np.percentile(da, 95)) if da.size else math.inf,
            "energy": float(self.work.mean()),
            "formation_score_tight": float(np.mean([p["formation_score_tight"] for p in tights])),
            "samples_after": int(after.sum()),
            "followers": per,
        }


def make_task(
    policy: Policy,
    scenario: str | os.PathLike[str],
    task_kwargs: dict[str, Any] | None = None,
    num_envs: int = 1,
) -> FormationTask:
    """The ``FormationTask`` (``num_envs`` envs, every follower learned) ``policy`` flies
    ``scenario`` in: a learned policy's own task arguments (what its observation and action
    mean), with ``task_kwargs`` (a bench task's environment) beneath them; an analytic
    controller flies every follower from inside the core. ``ValueError`` if the policy cannot
    act there, or if it learned another observation version than ``task_kwargs`` asks for."""
    given = dict(task_kwargs or {})
    own = policy.task_kwargs()
    for key in ("observation_version",):
        if key in given and key in own and given[key] != own[key]:
            recorded = "" if key in policy.task else " (it records none: saved before versions)"
            raise ValueError(f"{policy.name} learned the observation of version {own[key]}"
                             f"{recorded}; this task's is version {given[key]}")  # fmt: skip
    kwargs = {**given, **own}
    task = FormationTask(scenario=scenario, num_envs=num_envs, learned="all", expert=False,
                         **kwargs)  # fmt: skip
    if policy.controller is not None:
        for name in task.learned:
            task.world.set_controller(name, policy.controller)
    else:
        policy.check_task(task.obs_dim, task.action_dim, str(scenario))
        if policy.check_env is not None:
            policy.check_env(task, str(scenario))
    return task


def actions(policy: Policy, act: ActFn, obs: NDArray[np.float32], action_dim: int, step: int,
            seeds: list[int]) -> NDArray[np.float64]:  # fmt: skip
    """``act(obs)`` as the (rows, ``action_dim``) float64 actions a task steps with; a
    ``PolicyError`` naming the policy, the control step and the episodes' world seeds if it
    raises or returns anything else — another shape, no numbers, NaN or ∞ (never flown)."""
    rows = len(obs)

    def where() -> str:  # formatted only for an error: this runs at every control step
        return f"at control step {step} of the episodes of world seeds {seeds}"

    try:
        raw = act(obs)
    except PolicyError as err:
        raise PolicyError(f"policy {policy.name} failed {where()}: {err}") from None
    except Exception as err:
        msg = " ".join(str(err).split()) or "(no message)"
        raise PolicyError(f"policy {policy.name} raised {type(err).__name__} {where()}: "
                          f"{msg}") from None  # fmt: skip
    try:
        a = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise PolicyError(f"policy {policy.name} returned {type(raw).__name__}, not numbers, "
                          f"{where()} ({' '.join(str(err).split())})") from None  # fmt: skip
    if a.shape != (rows, action_dim):
        raise PolicyError(f"policy {policy.name} returned actions of shape {a.shape} {where()}; "
                          f"{rows} observations take ({rows}, {action_dim})")  # fmt: skip
    bad = ~np.isfinite(a)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        raise PolicyError(f"policy {policy.name} returned a non-finite action ({a[row, col]}, "
                          f"row {row}, component {col}) {where()}: actions are never flown "
                          "unless finite")  # fmt: skip
    return a


def reset_policy(policy: Policy, seed: int) -> None:
    """``policy.reset(seed)``, a ``PolicyError`` naming it if it raises."""
    if policy.reset is None:
        return
    try:
        policy.reset(seed)
    except PolicyError:
        raise
    except Exception as err:
        msg = " ".join(str(err).split()) or "(no message)"
        raise PolicyError(f"policy {policy.name}: reset({seed}) raised "
                          f"{type(err).__name__}: {msg}") from None  # fmt: skip


def run_episode(
    policy: Policy, scenario: str | os.PathLike[str], seed: int, steps: int | None = None,
    *, task: FormationTask | None = None, task_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """One episode (world seed ``seed``) of every follower flown by ``policy``; returns
    ``{"metrics": World.metrics(0), "errors": SlotErrors.summary(), "ended_early": bool,
    "packets": packets received per follower}``. ``task`` reuses the policy's FormationTask
    (``make_task``). Analytic and learned followers end by one rule: a collision, a vehicle
    out of the workspace or divergence ends the episode (``ended_early``)."""
    task = task if task is not None else make_task(policy, scenario, task_kwargs)
    act = None if policy.is_analytic else policy.act_in(task.action_dim)
    reset_policy(policy, seed)  # a stateful policy (memory, a seeded random one) restarts
    zeros = np.zeros((1, task.num_learned, task.action_dim))
    trace = SlotErrors(task.world)
    task.reset([seed])
    trace.record(task.state)
    n = task.max_episode_steps if steps is None else steps
    ended = False
    for k in range(n):
        if act is None:
            task.step(zeros)
        else:
            obs = task.observations()[0]
            task.step(actions(policy, act, obs, task.action_dim, k, [seed])[None])
        trace.record(task.state)
        if task.outcome()["terminated"][0]:
            ended = True
            break
    return {"metrics": task.world.metrics(0), "errors": trace.summary(), "ended_early": ended,
            "packets": _packets(task.world)}  # fmt: skip


#: Episodes flown in one batched world by ``run_episodes`` (and by each of bench's Ray tasks):
#: a fixed unit, so a learned policy acts on the same batches whichever backend flies them.
EPISODE_BATCH = 10


def run_episodes(
    policy: Policy, scenario: str | os.PathLike[str], seeds: list[int],
    steps: int | None = None, *, task_kwargs: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:  # fmt: skip
    """``run_episode`` for each world seed of ``seeds``, flown together in one batched world
    (one core call and one policy call per control step for every episode): the same result
    per episode — each env's trajectory is its own, bit for bit, whatever the batch (an
    analytic controller's results equal ``run_episode``'s exactly; a learned policy's actions
    are computed on the batch, which a float32 network may round differently in the last
    bit). An episode that ends early keeps the metrics it had then."""
    if not seeds:
        return []
    task = make_task(policy, scenario, task_kwargs, num_envs=len(seeds))
    act = None if policy.is_analytic else policy.act_in(task.action_dim)
    reset_policy(policy, seeds[0])
    e_, l_ = len(seeds), task.num_learned
    zeros = np.zeros((e_, l_, task.action_dim))
    traces = [SlotErrors(task.world, env=e) for e in range(e_)]
    task.reset(list(seeds))
    refs = task.world.references()["eta"]
    for tr in traces:
        tr.record(task.state, refs)
    n = task.max_episode_steps if steps is None else steps
    results: list[dict[str, Any] | None] = [None] * e_
    live = np.ones(e_, bool)

    def close(e: int, ended: bool) -> None:
        results[e] = {"metrics": task.world.metrics(e), "errors": traces[e].summary(),
                      "ended_early": ended, "packets": _packets(task.world, e)}  # fmt: skip

    for k in range(n):
        if act is None:
            task.step(zeros)
        else:
            obs = task.observations()
            a = actions(policy, act, obs.reshape(e_ * l_, -1), task.action_dim, k, seeds)
            task.step(a.reshape(e_, l_, -1))
        refs = task.world.references()["eta"]
        terminated = task.outcome()["terminated"]
        for e in np.flatnonzero(live):
            traces[e].record(task.state, refs)
            if terminated[e]:
                close(e, True)
                live[e] = False
        if not live.any():
            break
    for e in np.flatnonzero(live):
        close(e, False)
    return [r for r in results if r is not None]


def _packets(world: World, env: int = 0) -> float:
    """Acoustic packets received per follower in env ``env`` so far (0 without a link)."""
    received = world.control_info().get("packets_received")
    return 0.0 if received is None else float(np.mean(received[env, 1:]))


def _mean_ci(values: list[float]) -> tuple[float, float]:
    x = np.asarray(values, dtype=np.float64)
    if not np.isfinite(x).all():  # an episode that ended before convergence
        return math.inf if np.isinf(x).any() else math.nan, math.nan
    return mean_ci(x)


def evaluate(
    policy: Policy, *, scenario: str | os.PathLike[str] | None = None, episodes: int = 5,
    seed: int = 0, steps: int | None = None,
) -> EvaluationResult:  # fmt: skip
    """Evaluate ``policy`` on world seeds seed, seed + 1, …: means and 95 % CIs over episodes.

    ``scenario`` defaults to the one a learned policy was trained on, else ``paper``. Raises
    ``ValueError`` for bad arguments or a policy that cannot act in the scenario."""
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an int ≥ 1, got {episodes!r}")
    if steps is not None and not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps must be an int ≥ 1, got {steps!r}")
    if scenario is None:
        scenario = policy.scenario or "paper"
    task = make_task(policy, scenario)
    if policy.scenario and str(scenario) != policy.scenario:
        log.debug("%s was trained on %r; evaluating it on %r", policy.name, policy.scenario,
                 str(scenario))  # fmt: skip
    cfg = metrics_config(task.world)
    seeds = [seed + i for i in range(episodes)]
    rows = [
        episode_row(policy, scenario, s, steps, task=task)
        for s in tqdm(seeds, desc=f"evaluate {policy.name}", disable=not sys.stderr.isatty())
    ]
    return summarize(policy, scenario, seeds, rows, cfg, steps)


def episode_row(
    policy: Policy, scenario: str | os.PathLike[str], seed: int, steps: int | None = None,
    *, task: FormationTask | None = None,
) -> dict[str, Any]:  # fmt: skip
    """One episode's row of an evaluation (world seed ``seed``): what ``summarize`` pools.
    A row depends on the policy, the scenario, the seed and the steps only, so rows computed
    anywhere (another process, another node) pool into the same result."""
    r = run_episode(policy, scenario, seed, steps, task=task)
    m, err = r["metrics"], r["errors"]
    followers = m["followers"]
    return {
        "seed": seed,
        "formation_score": float(np.mean([f["formation_score"] for f in followers.values()])),
        "formation_score_tight": err["formation_score_tight"],
        "position_rmse_ss": err["position_rmse_ss"],
        "max_error_after": err["max_error_after"],
        "chattering_index": float(np.mean([f["chattering_index"] for f in followers.values()])),
        "control_effort": float(np.mean([f["control_effort"] for f in followers.values()])),
        "collision_steps": int(m["collision_steps"]),
        "ended_early": bool(r["ended_early"]),
        "time": float(m["time"]),
        "followers": followers,
        "slot_errors": err["followers"],
    }


def summarize(
    policy: Policy, scenario: str | os.PathLike[str], seeds: list[int],
    rows: list[dict[str, Any]], cfg: dict[str, float], steps: int | None,
) -> EvaluationResult:  # fmt: skip
    """Means and 95 % CIs over the episodes' rows (``episode_row``), in ``seeds`` order."""
    stat = {k: _mean_ci([r[k] for r in rows]) for k in ("formation_score",
            "formation_score_tight", "position_rmse_ss", "max_error_after")}  # fmt: skip
    if len(rows) == 1:  # one episode: no spread to estimate
        stat = {k: (v[0], math.nan) for k, v in stat.items()}
    return EvaluationResult(
        policy=policy.name,
        scenario=str(scenario),
        seeds=seeds,
        formation_score=stat["formation_score"][0],
        formation_score_ci95=stat["formation_score"][1],
        chattering_index=float(np.mean([r["chattering_index"] for r in rows])),
        control_effort=float(np.mean([r["control_effort"] for r in rows])),
        collisions=int(sum(r["collision_steps"] > 0 for r in rows)),
        position_rmse_ss=stat["position_rmse_ss"][0],
        position_rmse_ss_ci95=stat["position_rmse_ss"][1],
        max_error_after=stat["max_error_after"][0],
        max_error_after_ci95=stat["max_error_after"][1],
        formation_score_tight=stat["formation_score_tight"][0],
        formation_score_tight_ci95=stat["formation_score_tight"][1],
        score_length=cfg["score_length"],
        tight_score_length=TIGHT_SCORE_LENGTH,
        convergence_time=cfg["convergence_time"],
        ended_early=int(sum(r["ended_early"] for r in rows)),
        steps=steps,
        task={
            "scenario": str(scenario),
            **(
                policy.task_kwargs()
                if not policy.is_analytic
                else {"controller": policy.controller}
            ),
        },
        episodes=rows,
    )
