"""Shoal-Bench as a BenchMARL task family (shoal_agents.benchmarl), and RLlib's PettingZoo route
on a remote env runner (docs/agents.md, BenchMARL; docs/ray.md)."""

from __future__ import annotations

import csv
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl")

import pettingzoo
import shoal
from shoal.tasks import TASKS
from shoal_agents.benchmarl import (
    GROUP,
    ShoalTask,
    ShoalTaskClass,
    SlotRmseCallback,
    make_env,
    policy_of,
    slot_rmse,
    task_name,
)

# TorchRL's PettingZoo wrapper names the PettingZoo version it was tested with; BenchMARL 1.5
# uses TorchRL's collector (deprecated in TorchRL 0.11) and warns of episodes longer than a batch.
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
def test_each_task_builds_its_env_with_the_specs_of_the_bench_task(member: ShoalTask) -> None:
    task = member.get_task()
    bench = TASKS[task_name(member.name)]
    env = task.get_env_fun(num_envs=1, continuous_actions=True, seed=0, device="cpu")()
    agents = [f"follower_{i}" for i in range(bench.followers)]
    assert task.group_map(env) == {GROUP: agents}
    obs = task.observation_spec(env)
    assert obs[GROUP, "observation"].shape == (bench.followers, bench.observation_size)
    assert list(obs[GROUP].keys()) == ["observation"] and "state" not in list(obs.keys())
    act = task.action_spec(env)[GROUP, "action"]
    assert act.shape == (bench.followers, bench.action_size)
    assert float(act.space.low.min()) == -1.0 and float(act.space.high.max()) == 1.0
    assert {"slot_distance", "time"} <= set(task.info_spec(env)[GROUP, "info"].keys())
    # The state is the PettingZoo env's state(): the global state of centralised critics.
    raw = env._env  # the wrapped pettingzoo.make("parallel", bench.gym_id)
    assert raw.metadata["name"] == "formation_v1" and raw.task.obs_dim == bench.observation_size
    assert task.state_spec(env)["state"].shape == raw.state_space.shape
    assert task.action_mask_spec(env) is None
    assert task.max_steps(env) == raw.max_cycles
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    with pytest.raises(ValueError, match="continuous actions only"):
        task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")


def test_the_env_flies_the_pettingzoo_episode_and_the_metric_reads_its_infos() -> None:
    env = make_env("paper-v1", seed=3, max_steps=5)
    td = env.rollout(10, break_when_any_done=False)
    assert td.batch_size == (10,) and bool(td["next", "done"][4])  # max_steps: 5 steps
    raw = pettingzoo.make("parallel", "shoal/bench-paper-v1")
    obs, _ = raw.reset(seed=3)
    first = td[GROUP, "observation"][0].numpy()
    np.testing.assert_array_equal(first, np.stack([obs[a] for a in raw.possible_agents]))
    info = td["next", GROUP, "info"]
    d, t = info["slot_distance"].double(), info["time"].double()
    assert slot_rmse(td, 0.0) == pytest.approx(math.sqrt(float((d**2).mean())))
    assert slot_rmse(td, float(t.max()) + 1.0) is None
    late = t >= float(t[2, 0])
    assert slot_rmse([td, td], float(t[2, 0])) == pytest.approx(
        math.sqrt(float((d[late] ** 2).mean()))
    )
    with pytest.raises(ValueError, match="not a training seed"):
        make_env("paper-v1", seed=TASKS["paper-v1"].test_seeds.start)


@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_a_benchmarl_experiment_runs_and_logs_the_slot_rmse(algo: str, tmp_path: Path) -> None:
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    cfg.loggers, cfg.render, cfg.save_folder = ["csv"], False, str(tmp_path)
    cfg.on_policy_collected_frames_per_batch, cfg.on_policy_n_envs_per_worker = 40, 2
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 1, 20
    cfg.max_n_frames, cfg.max_n_iters = None, 1
    cfg.evaluation_interval, cfg.evaluation_episodes = 40, 1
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
    assert experiment.total_frames == 40 and experiment.group_map == {
        GROUP: ["follower_0", "follower_1"]
    }
    assert callback.last is not None and math.isfinite(callback.last)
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
    ray.init(address="local", num_cpus=1, include_dashboard=False, logging_level="ERROR",
             runtime_env=quiet)  # fmt: skip
    yield ray
    ray.shutdown()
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
