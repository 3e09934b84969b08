"""Shoal-Bench as a BenchMARL task family (shoal_agents.benchmarl), and RLlib's PettingZoo route
on a remote env runner (docs/agents.md, BenchMARL; docs/ray.md)."""

from __future__ import annotations

import csv
import dataclasses
import math
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("benchmarl")

import pettingzoo
import shoal
from shoal.tasks import TASKS
from shoal_agents.benchmarl import (
    GROUP,
    ShoalEnv,
    ShoalTask,
    ShoalTaskClass,
    SlotRmseCallback,
    make_env,
    make_pettingzoo_env,
    policy_of,
    slot_rmse,
    task_name,
)

# TorchRL's PettingZoo wrapper (the unbatched route) names the PettingZoo version it was tested
# with; BenchMARL 1.5 uses TorchRL's collector (deprecated in TorchRL 0.11) and warns of
# episodes longer than a batch.
pytestmark = [
    pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning"),
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    pytest.mark.filterwarnings("ignore:No episode terminated this iteration:UserWarning"),
]


def test_the_family_lists_every_bench_task() -> None:
    assert [task_name(m.name) for m in ShoalTask] == list(TASKS)
    assert ShoalTask.env_name() == "shoal"
    with pytest.raises(ValueError, match="unknown task"):
        task_name("NOT_A_TASK")
    with pytest.raises(ValueError, match="unknown config keys"):
        ShoalTask.PAPER_V1.get_task({"scenario": "ocean"})


@pytest.mark.parametrize("member", list(ShoalTask), ids=lambda m: m.name.lower())
def test_each_task_builds_its_batched_env_with_the_specs_of_the_bench_task(
    member: ShoalTask,
) -> None:
    task = member.get_task()
    bench = TASKS[task_name(member.name)]
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")()
    assert isinstance(env, ShoalEnv) and env.batch_size == (3,)
    agents = [f"follower_{i}" for i in range(bench.followers)]
    assert task.group_map(env) == {GROUP: agents}
    # BenchMARL reads one env's specs (unbatched), as of its vectorised tasks.
    obs = task.observation_spec(env)
    assert obs[GROUP, "observation"].shape == (bench.followers, bench.observation_size)
    assert list(obs[GROUP].keys()) == ["observation"] and "state" not in list(obs.keys())
    act = task.action_spec(env)[GROUP, "action"]
    assert act.shape == (bench.followers, bench.action_size)
    assert float(act.space.low.min()) == -1.0 and float(act.space.high.max()) == 1.0
    assert {"slot_distance", "time"} <= set(task.info_spec(env)[GROUP, "info"].keys())
    # The state is the global state of centralised critics (the PettingZoo env's state()).
    f = env.formation
    assert f.obs_dim == bench.observation_size and f.num_envs == 3
    assert task.state_spec(env)["state"].shape == f.state_low.shape
    assert task.action_mask_spec(env) is None
    assert task.max_steps(env) == f.scenario_steps == env.max_steps
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    with pytest.raises(ValueError, match="continuous actions only"):
        task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")


def test_the_batched_env_passes_torchrl_s_spec_check_and_resets_only_the_masked_envs() -> None:
    from torchrl.envs.utils import check_env_specs

    env = make_env("paper-noisy-v2", seed=5, num_envs=3, max_steps=4)
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=False)  # TorchRL resets each env as it ends
    assert td.batch_size == (3, 10)
    done = td["next", "done"][..., 0]
    assert done[:, [3, 7]].all() and int(done.sum()) == 6
    assert (td["next", GROUP, "done"][..., 0] == done[..., None]).all()
    assert td["next", GROUP, "reward"].shape == (3, 10, 2, 1)
    # A partial reset: env 1 starts again (its next seed), envs 0 and 2 carry on.
    first = env.reset()
    step = env.rand_step(first.clone())["next"]
    t = env.formation.time().copy()
    mask = step.clone()  # what TorchRL's collectors hand reset: the last data and the mask
    mask.set("_reset", torch.tensor([[False], [True], [False]]))
    after = env.reset(mask)
    np.testing.assert_array_equal(env.formation.time(), [t[0], 0.0, t[2]])
    obs = after[GROUP, "observation"]
    assert torch.equal(obs[[0, 2]], step[GROUP, "observation"][[0, 2]])
    assert not torch.equal(obs[1], first[GROUP, "observation"][1])  # a new episode
    assert not torch.equal(obs[1], step[GROUP, "observation"][1])
    with pytest.raises(ValueError, match="not a training seed"):
        make_env("paper-v1", seed=TASKS["paper-v1"].train_seeds.stop - 2, num_envs=3)
    with pytest.raises(ValueError, match="not a training seed"):
        env.set_seed(TASKS["paper-v1"].test_seeds.start)


def test_env_e_of_seed_s_flies_the_pettingzoo_episode_of_seed_s_plus_e() -> None:
    env = make_env("paper-v1", seed=3, num_envs=2)
    td = env.reset()
    for e in range(2):
        raw = pettingzoo.make("parallel", "shoal/bench-paper-v1")
        obs, _ = raw.reset(seed=3 + e)
        first = td[GROUP, "observation"][e].numpy()
        np.testing.assert_array_equal(first, np.stack([obs[a] for a in raw.possible_agents]))
        np.testing.assert_array_equal(td["state"][e].numpy(), raw.state())
    # The unbatched route (TorchRL's PettingZooWrapper) flies the same first observation.
    wrapped = make_pettingzoo_env("paper-v1", seed=3, max_steps=5)
    np.testing.assert_array_equal(wrapped.reset()[GROUP, "observation"].numpy(),
                                  td[GROUP, "observation"][0].numpy())  # fmt: skip
    with pytest.raises(ValueError, match="not a training seed"):
        make_pettingzoo_env("paper-v1", seed=TASKS["paper-v1"].test_seeds.start)


def test_the_metric_reads_the_env_s_infos() -> None:
    env = make_env("paper-v1", seed=3, num_envs=2, max_steps=5)
    td = env.rollout(10, break_when_any_done=False)
    info = td["next", GROUP, "info"]
    d, t = info["slot_distance"].double(), info["time"].double()
    assert slot_rmse(td, 0.0) == pytest.approx(math.sqrt(float((d**2).mean())))
    assert slot_rmse(td, float(t.max()) + 1.0) is None
    late = t >= float(t[0, 2, 0])
    assert slot_rmse([td, td], float(t[0, 2, 0])) == pytest.approx(
        math.sqrt(float((d[late] ** 2).mean()))
    )


@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_a_benchmarl_experiment_runs_and_logs_the_slot_rmse(algo: str, tmp_path: Path) -> None:
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    cfg.loggers, cfg.render, cfg.save_folder = ["csv"], False, str(tmp_path)
    cfg.on_policy_collected_frames_per_batch, cfg.on_policy_n_envs_per_worker = 40, 2
    cfg.evaluation_episodes = 2
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 1, 20
    cfg.max_n_frames, cfg.max_n_iters = None, 1
    cfg.evaluation_interval = 40
    cfg.checkpoint_at_end = False
    model = MlpConfig.get_from_yaml()
    model.num_cells = [16]
    algorithm = {"mappo": MappoConfig, "ippo": IppoConfig}[algo].get_from_yaml()
    # 20-step episodes whose window starts at once: both logs have samples to measure.
    task = ShoalTask.CURRENT_STEP_V1.get_task({"max_steps": 20})
    task.task = dataclasses.replace(TASKS["current-step-v1"], window_from=0.0)
    callback = SlotRmseCallback()
    experiment = Experiment(task=task, algorithm_config=algorithm, model_config=model, seed=0,
                            config=cfg, callbacks=[callback])  # fmt: skip
    experiment.run()
    assert experiment.test_env.batch_size == (2,)  # the batched env, not a SerialEnv
    assert experiment.total_frames == 40 and experiment.group_map == {
        GROUP: ["follower_0", "follower_1"]
    }
    assert callback.last is not None and math.isfinite(callback.last)
    assert callback.history == [(40, callback.last)]
    logged = {p.stem: p for p in Path(experiment.folder_name).rglob("*.csv")}
    rows = {k: list(csv.reader(logged[k].read_text().splitlines()))
            for k in ("collection_shoal_slot_rmse", "eval_shoal_slot_rmse")}  # fmt: skip
    assert all(r and all(math.isfinite(float(x[1])) for x in r) for r in rows.values()), rows
    assert float(rows["eval_shoal_slot_rmse"][-1][1]) == pytest.approx(callback.last)
    # The trained policy is a bench policy: deterministic actions in [-1, 1] per follower.
    act = policy_of(experiment)
    obs = np.random.default_rng(0).normal(size=(4, 27)).astype(np.float32)
    a = act(obs)
    assert a.shape == (4, 3) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(a, act(obs))
    np.testing.assert_allclose(a[2:], act(obs[2:]), atol=1e-6)
    with pytest.raises(ValueError, match="observations"):
        act(obs[:3])


def test_the_task_class_is_benchmarl_s() -> None:
    from benchmarl.environments.common import TaskClass

    task = ShoalTask.OCEAN_V3.get_task()
    assert isinstance(task, ShoalTaskClass) and isinstance(task, TaskClass)
    assert task.config == {"max_steps": None} and task.task.name == "ocean-v3"
    assert ShoalTask.OCEAN_V3.get_from_yaml() == task


# -- RLlib's PettingZoo route, on a real env runner ---------------------------------------


def _creator_with_import(env_config: dict) -> object:
    import shoal  # noqa: F401  (registers Shoal's ids in the env runner's process)
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(pettingzoo.make("parallel", env_config["id"]))


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    from ray import cloudpickle

    # The creators go to the runner by value, as a user's script's do (its __main__).
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    quiet = {"env_vars": {"PYTHONWARNINGS": "ignore::DeprecationWarning"}}
    sigterm = signal.getsignal(signal.SIGTERM)  # ray.init installs its own; shutdown keeps it
    ray.init(address="local", num_cpus=1, include_dashboard=False, logging_level="ERROR",
             runtime_env=quiet)  # fmt: skip
    yield ray
    ray.shutdown()
    signal.signal(signal.SIGTERM, sigterm)
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _algo(creator: object, name: str) -> object:
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    register_env(name, creator)
    return (
        PPOConfig()
        .environment(name, env_config={"id": "shoal/bench-paper-v1"})
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent, *a, **k: "shared")
        .env_runners(num_env_runners=1, num_cpus_per_env_runner=1)
        .learners(num_learners=0)
        .build_algo()
    )


def _sample(algo: object) -> list[int]:
    def steps(runner: object) -> int:
        episodes = runner.sample(num_timesteps=8, random_actions=True)
        return sum(e.env_steps() for e in episodes)

    return algo.env_runner_group.foreach_env_runner(steps, local_env_runner=False)


@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_rllib_pettingzoo_route_on_a_remote_env_runner(local_ray) -> None:
    from shoal_agents.rllib import make_pettingzoo_env

    # A creator that does not import shoal fails there (PettingZoo's NamespaceNotFound in the
    # runner, an IndexError in the driver: docs/ray.md); not flown here, as RLlib waits on the
    # dead runner for minutes. With `import shoal` in the creator, and with Shoal's creator:
    for creator, name in ((_creator_with_import, "shoal-bench-import"),
                          (make_pettingzoo_env, "shoal-bench-shoal")):  # fmt: skip
        algo = _algo(creator, name)
        try:
            assert _sample(algo) == [8], name
        finally:
            algo.stop()
    with pytest.raises(ValueError, match="PettingZoo id"):
        make_pettingzoo_env({})
    assert shoal.__version__
