"""shoal-agents on a real multi-node Ray cluster: two nodes of 1 CPU each on this machine
(``ray.cluster_utils.Cluster``: a head and a worker node, each its own raylet). RLlib training,
a sharded dataset and a two-policy leaderboard, each checked to have run on both nodes; the
Ray backends give the local backends' numbers; the cluster is shut down and leaves no process
behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("ray.rllib")
import ray
from ray.cluster_utils import Cluster
from shoal_agents.cli import main
from shoal_agents.dataset import generate, generate_ray, load, load_minari

pytestmark = [
    # Ray and RLlib warn about their own deprecations at import, init and build time.
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    pytest.mark.filterwarnings("ignore::FutureWarning"),
    pytest.mark.filterwarnings("ignore::ResourceWarning"),
    pytest.mark.filterwarnings("ignore::UserWarning"),
    pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning"),
]

TINY_RLLIB = ("train_batch_size_per_learner = 800\nminibatch_size = 200\nnum_epochs = 1\n"
              "fcnet_hiddens = [32, 32]\n")  # fmt: skip
TINY_PPO = ('algo = "ppo"\nnum_envs = 2\nn_steps = 64\nbatch_size = 128\nn_epochs = 1\n'
            "net_arch = [32, 32]\n")  # fmt: skip


def _session_processes(session: str) -> list[int]:
    """Processes of this machine whose command line names the Ray session folder."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if session in cmd:
            pids.append(int(entry))
    return pids


class _Cluster:
    def __init__(self) -> None:
        # Ray installs a SIGTERM handler of its own (the cluster's head, ray.init) and keeps it
        # after shutdown: the one found here is put back.
        self.sigterm = signal.getsignal(signal.SIGTERM)
        self.c = Cluster(initialize_head=True,
                         head_node_args={"num_cpus": 1, "include_dashboard": False})  # fmt: skip
        self.c.add_node(num_cpus=1)
        self.c.wait_for_nodes()
        self.address = self.c.address
        self.session = self.c.head_node.get_session_dir_path()
        quiet = {"env_vars": {"PYTHONWARNINGS": "ignore::DeprecationWarning"}}
        ray.init(address=self.address, logging_level="ERROR", runtime_env=quiet)
        self.nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
        self.down = False

    def shutdown(self) -> None:
        if not self.down:
            ray.shutdown()
            self.c.shutdown()
            signal.signal(signal.SIGTERM, self.sigterm)  # ray.shutdown leaves Ray's
            self.down = True


@pytest.fixture(scope="module")
def cluster():
    # Ray installs SIGINT/SIGTERM handlers of its own (the head node, ray.init, RLlib) and
    # keeps them after it stops: the module leaves the ones it found.
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    c = _Cluster()
    assert len(c.nodes) == 2
    yield c
    c.shutdown()
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


@pytest.fixture(scope="module")
def rllib_run(cluster, tmp_path_factory) -> Path:
    """RLlib PPO for 1600 env steps, two env runners (one per node), then resumed to 3200."""
    out = tmp_path_factory.mktemp("rllib") / "run"
    cfg = out.parent / "tiny.toml"
    cfg.write_text(TINY_RLLIB)
    argv = ["train", "--backend", "rllib", "--timesteps", "1600", "--num-env-runners", "2",
            "--num-envs-per-env-runner", "2", "--episode-steps", "100", "--config", str(cfg),
            "--eval-every", "1600", "--eval-episodes", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    return out


def test_rllib_training_runs_its_env_runners_on_both_nodes(cluster, rllib_run) -> None:
    cfg = json.loads((rllib_run / "config.json").read_text())
    assert cfg["backend"] == "rllib" and cfg["policies"] == "shared"
    assert cfg["env_steps"] >= 1600 and cfg["agent_steps"] == 2 * cfg["env_steps"]
    assert set(cfg["env_runner_nodes"]) == cluster.nodes  # one runner on each node
    assert cfg["cluster"] == {"nodes": 2, "cpus": 2, "address": None}
    lines = [json.loads(x) for x in (rllib_run / "metrics.jsonl").read_text().splitlines()]
    iters = [x for x in lines if "iteration" in x]
    evals = [x["eval"] for x in lines if "eval" in x]
    assert iters and all(x["env_steps_per_s"] > 0 for x in iters)
    assert len(evals) == 1 and 0.0 <= evals[0]["formation_score"] <= 1.0
    assert evals[0] == {k: v for k, v in cfg["final_evaluation"].items()}
    assert any(
        p.name.startswith("events.out.tfevents") for p in (rllib_run / "tensorboard").iterdir()
    )
    record = json.loads((rllib_run / "checkpoint" / "shoal_agents.json").read_text())
    assert record["task"] == {"scenario": "paper", "action_mode": "absolute",
                              "max_episode_steps": 100}  # fmt: skip
    assert record["env_steps"] == cfg["env_steps"]
    assert (rllib_run / "best_checkpoint" / "shoal_agents.json").is_file()


def test_rllib_training_resumes_from_its_checkpoint(cluster, rllib_run, tmp_path) -> None:
    before = json.loads((rllib_run / "config.json").read_text())
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_RLLIB)
    base = ["train", "--backend", "rllib", "--num-env-runners", "2",
            "--num-envs-per-env-runner", "2", "--episode-steps", "100", "--config", str(cfg),
            "--out", str(rllib_run)]  # fmt: skip
    # Without --resume an existing run is not overwritten.
    assert main([*base, "--timesteps", "3200"]) == 2
    assert main([*base, "--timesteps", "3200", "--resume"]) == 0
    after = json.loads((rllib_run / "config.json").read_text())
    assert after["env_steps"] >= 3200 > before["env_steps"]
    lines = [json.loads(x) for x in (rllib_run / "metrics.jsonl").read_text().splitlines()]
    steps = [x["env_steps"] for x in lines if "iteration" in x]
    assert steps == sorted(steps) and steps[-1] == after["env_steps"]  # continued, not restarted
    assert after["eval_history"] == before["eval_history"]  # the run's history carried over
    assert after["training_wall_time_s"] > before["training_wall_time_s"]
    # A resume with another task is refused.
    assert main([*base, "--timesteps", "4000", "--resume", "--action-mode", "residual"]) == 2


def test_an_rllib_checkpoint_is_evaluated_like_an_sb3_model(cluster, rllib_run) -> None:
    from shoal_agents import evaluate, load_policy

    policy = load_policy(str(rllib_run / "checkpoint"))
    assert policy.task["max_episode_steps"] == 100 and policy.action_dim == 3
    r1 = evaluate(policy, episodes=1, seed=7, steps=60)
    r2 = evaluate(load_policy(str(rllib_run / "checkpoint")), episodes=1, seed=7, steps=60)
    assert r1.formation_score == r2.formation_score  # deterministic actions
    assert 0.0 < r1.formation_score <= 1.0


def test_dataset_shards_over_both_nodes_with_the_local_arrays(cluster, tmp_path) -> None:
    local = tmp_path / "local"
    generate("adaptive_smc", 4, 11, local, workers=1)
    # The CLI in its own process, pointed at the cluster by --address.
    out = tmp_path / "ray2"
    cmd = [sys.executable, "-m", "shoal_agents", "dataset", "--backend", "ray", "--address",
           cluster.address, "--episodes", "4", "--seed", "11", "--episodes-per-shard", "1",
           "--out", str(out)]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "4 generated on 2 node(s)" in p.stdout
    one = tmp_path / "ray1"
    generate_ray("adaptive_smc", 4, 11, one, workers=1, episodes_per_shard=3)
    meta_l, eps_l = load(local)
    for path in (out, one):
        meta, eps = load(path)
        assert meta["seeds"] == meta_l["seeds"] == [11, 12, 13, 14]
        assert meta["world_seeds"] == meta_l["world_seeds"]
        for a, b in zip(eps, eps_l, strict=True):
            assert a.keys() == b.keys()
            for k in a:
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        # The Minari view is each episode's follower_0, as in the local dataset.
        _, views = load_minari(path)
        for v, e in zip(views, eps, strict=True):
            np.testing.assert_array_equal(v["actions"][:, 0], e["actions"][:, 0])
    manifest = json.loads((out / "multiagent" / "manifest.json").read_text())
    assert manifest["seeds"] == [11, 12, 13, 14] and manifest["versions"]["shoal"]
    assert set(manifest["sha256"]) == set(manifest["files"])
    assert set(manifest["run"]["shard_nodes"]) == cluster.nodes  # both nodes flew shards
    assert manifest["run"]["cluster"] == {"nodes": 2, "cpus": 2}


def test_dataset_resumes_keeping_verified_shards(cluster, tmp_path) -> None:
    out = tmp_path / "ds"
    first = generate_ray("traditional_smc", 4, 2, out, episodes_per_shard=1)
    assert first["generated"] == 4
    _, ref = load(out)
    multi = out / "multiagent"
    # An interrupted run's state: no manifest yet, one shard lost, one damaged on disk.
    (multi / "manifest.json").unlink()
    (multi / "episode_0001.npz").unlink()
    damaged = multi / "episode_0002.npz"
    damaged.write_bytes(b"\0" * damaged.stat().st_size)
    with pytest.raises(ValueError, match="not a complete dataset"):
        load(out)
    again = generate_ray("traditional_smc", 4, 2, out, episodes_per_shard=1)
    assert (again["kept"], again["generated"]) == (2, 2)
    _, eps = load(out)
    for a, b in zip(eps, ref, strict=True):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    done = generate_ray("traditional_smc", 4, 2, out)  # complete: verified, left alone
    assert done["already_complete"] and done["generated"] == 0
    with pytest.raises(ValueError, match="other arguments"):
        generate_ray("traditional_smc", 5, 2, out)
    with pytest.raises(ValueError, match="never overwritten"):
        generate_ray("traditional_smc", 4, 2, tmp_path)  # an existing folder of something else
    # The damaged file is detected by load's checksums too.
    damaged.write_bytes(b"\1" * damaged.stat().st_size)
    with pytest.raises(ValueError, match="SHA-256"):
        load(out)


def test_an_interrupted_dataset_run_keeps_its_shards_and_resumes(cluster, tmp_path) -> None:
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "shoal_agents", "dataset", "--backend", "ray", "--address",
           cluster.address, "--controller", "traditional_smc", "--episodes", "40",
           "--episodes-per-shard", "1", "--workers", "1", "--out", str(out)]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = out / ".progress.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if journal.is_file() and len(journal.read_text().splitlines()) >= 3:  # 2 shards in
            break
        time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    # Its own lines: the cluster it connected to (an info line), the reason. Ray's processes may
    # add theirs ("(raylet) … over 95% full" on a full disk): the cluster's news, not ours.
    lines = [x for x in err.splitlines() if x.startswith("shoal-agents:")]
    assert len(lines) == 2 and "2 nodes, 2 CPUs" in lines[0], err
    assert "interrupted by SIGINT; the finished shards are kept" in lines[1], err
    kept = len(journal.read_text().splitlines()) - 1
    assert 2 <= kept < 40
    assert not (out / "multiagent" / "manifest.json").exists()
    r = generate_ray("traditional_smc", 40, 0, out, episodes_per_shard=4)
    assert (r["kept"], r["generated"]) == (kept, 40 - kept)
    meta, eps = load(out)
    assert meta["seeds"] == list(range(40)) and len(eps) == 40


def test_the_local_backend_starts_its_own_ray_beside_a_running_cluster(cluster) -> None:
    # ray.init(address=None) would attach to the cluster this module runs (2 nodes).
    code = ("from shoal_agents.cluster import connect\n"
            "with connect(num_cpus=1) as c:\n    print(c.nodes, c.address)\n")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=180, env=env)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["1", "None"], p.stdout


def test_leaderboard_on_the_cluster_equals_the_local_one(cluster, rllib_run, tmp_path) -> None:
    from shoal_agents.leaderboard import leaderboard

    policies = ["traditional_smc", str(rllib_run / "checkpoint")]
    kw = {"episodes": 2, "steps": 80}
    local = leaderboard(policies, tmp_path / "local", **kw)
    remote = leaderboard(policies, tmp_path / "ray", backend="ray", **kw)
    assert remote["rows"] == local["rows"]
    assert remote["table"] == local["table"]
    assert set(remote["episode_nodes"]) == cluster.nodes  # 2 policies × 2 flows × 2 seeds
    assert len(remote["episode_nodes"]) == 8


def test_bench_on_the_cluster_equals_the_local_one(cluster, rllib_run, tmp_path) -> None:
    from shoal_agents.bench import bench

    policies = ["adaptive_smc", f"rllib={rllib_run / 'checkpoint'}"]
    kw = {"episodes": 2, "reps": 200}
    local = bench(["current-step-v1"], policies, tmp_path / "local", **kw)
    remote = bench(["current-step-v1"], policies, tmp_path / "ray", backend="ray", **kw)
    assert remote["results"] == local["results"]
    assert set(remote["episode_nodes"]) == cluster.nodes  # 2 policies × 2 seeds, spread
    assert (tmp_path / "ray" / "bench.md").read_text() == (
        tmp_path / "local" / "bench.md"
    ).read_text()


def _onnx_pair(folder: Path, weight: float) -> Path:
    """``folder/p.onnx`` (action = tanh(observation · W), W filled with ``weight``: NaN for a
    policy that fails in flight) and its contract, for the current_step scenario."""
    from onnx import TensorProto as T
    from onnx import helper as h
    from shoal.formation import FormationTask
    from shoal_agents.deploy import make_contract, write_onnx

    task = FormationTask(scenario="current_step", num_envs=1, learned="all", expert=False,
                         observation_version=1)  # fmt: skip
    w = h.make_tensor("W", T.FLOAT, [27, 3], np.full(81, weight, np.float32))
    nodes = [h.make_node("MatMul", ["observation", "W"], ["m"]),
             h.make_node("Tanh", ["m"], ["action"])]  # fmt: skip
    g = h.make_graph(nodes, "policy",
                     [h.make_tensor_value_info("observation", T.FLOAT, ["batch", 27])],
                     [h.make_tensor_value_info("action", T.FLOAT, ["batch", 3])], [w])  # fmt: skip
    blob = h.make_model(g, opset_imports=[h.make_opsetid("", 18)]).SerializeToString()
    folder.mkdir(parents=True)
    record = {"scenario": "current_step", "action_mode": "absolute", "observation_version": 1}
    contract = make_contract(task, blob, model_name="p.onnx", source="test", record=record)
    write_onnx(folder / "p.onnx", blob, contract)
    return folder / "p.onnx"


def _copies_left(cluster: _Cluster, before: set[str]) -> list[str]:
    """The policies' private folders (``shoal-agents-<pid>-…``) made since ``before`` in the
    temporary folder by the cluster's processes (or of no process: an older naming)."""
    import tempfile

    pids = set(_session_processes(cluster.session))
    new = {p.name for p in Path(tempfile.gettempdir()).glob("shoal-agents-*")} - before
    return sorted(n for n in new
                  if not (pid := n.split("-")[2]).isdigit() or int(pid) in pids)  # fmt: skip


def test_an_onnx_policy_flies_on_the_cluster_and_leaves_no_copies(cluster, tmp_path) -> None:
    """An exported pair moved to another folder benches and leaderboards on the cluster (its
    contract shipped with it) as it flies here; the nodes keep no copy of its files, after a
    run that passes and after one whose policy fails on a node (the error is the policy's own
    line, naming the file as given, not Ray's traceback)."""
    import shutil
    import tempfile

    pytest.importorskip("onnxruntime")
    from shoal.tasks import get
    from shoal_agents.bench import batch_metrics, bench
    from shoal_agents.leaderboard import leaderboard
    from shoal_agents.loading import load_policy
    from shoal_agents.policies import PolicyError

    before = {p.name for p in Path(tempfile.gettempdir()).glob("shoal-agents-*")}
    scenarios = {p.name for p in Path(tempfile.gettempdir()).glob("shoal-scenario-*")}
    made = _onnx_pair(tmp_path / "export", 0.01)
    moved = tmp_path / "elsewhere" / "p.onnx"
    moved.parent.mkdir()
    for f in (made, made.with_suffix(".json")):
        shutil.copy(f, moved.parent / f.name)
    shutil.rmtree(made.parent)
    remote = bench(["current-step-v1"], [str(moved)], tmp_path / "ray", episodes=2, reps=100,
                   backend="ray", progress=False, inference_budget=2.0)  # fmt: skip
    task = get("current-step-v1")
    here = batch_metrics(load_policy(str(moved)), task, list(task.test_seeds)[:2])
    there = remote["results"]["current-step-v1"][str(moved)]["episodes"]
    assert [{k: v for k, v in row.items() if k != "model"} for row in there] == here
    board = leaderboard([str(moved)], tmp_path / "board", episodes=1, steps=20,
                        scenario="current_step", backend="ray")  # fmt: skip
    assert board["rows"][0]["policy"] == str(moved)
    assert _copies_left(cluster, before) == []
    # The unseen flows' scenario file each worker wrote is gone too (no atexit on Ray workers).
    left = {p.name for p in Path(tempfile.gettempdir()).glob("shoal-scenario-*")} - scenarios
    assert left == set(), left
    nan = _onnx_pair(tmp_path / "nan", float("nan"))
    with pytest.raises(PolicyError) as err:
        bench(["current-step-v1"], [str(nan)], tmp_path / "fails", episodes=1, reps=100,
              backend="ray", progress=False)  # fmt: skip
    msg = str(err.value)
    assert f"{nan}: output 'action' is not finite" in msg and "\n" not in msg, msg
    assert "ray::" not in msg and "shoal-agents-" not in msg, msg
    assert not (tmp_path / "fails").exists() or not list((tmp_path / "fails").iterdir())
    assert _copies_left(cluster, before) == []


SWEEPS = {
    "sb3": ('[sweep]\nbackend = "sb3"\naction_mode = "residual"\ntimesteps = 256\n'
            "episode_steps = 60\nnum_samples = 2\nmax_concurrent = 2\neval_episodes = 1\n"
            "[fixed]\nnum_envs = 2\nn_steps = 64\nbatch_size = 128\nn_epochs = 1\n"
            "net_arch = [16, 16]\n[space]\nlearning_rate = { loguniform = [1e-4, 1e-3] }\n"),
    "rllib": ('[sweep]\nbackend = "rllib"\ntimesteps = 400\nepisode_steps = 50\n'
              "num_samples = 2\nmax_concurrent = 2\neval_episodes = 1\n[fixed]\n"
              "train_batch_size_per_learner = 200\nminibatch_size = 100\nnum_epochs = 1\n"
              "fcnet_hiddens = [16, 16]\n[space]\nlr = { loguniform = [1e-4, 1e-3] }\n"),
}  # fmt: skip


@pytest.mark.parametrize("backend", ["sb3", "rllib"])
def test_sweep_on_the_cluster_optimises_the_formation_score(cluster, tmp_path, backend) -> None:
    pytest.importorskip("stable_baselines3")
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SWEEPS[backend])
    assert main(["sweep", "--config", str(cfg), "--out", str(tmp_path / "sw")]) == 0
    r = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert len(r["trials"]) == 2 and all(t["error"] is None for t in r["trials"])
    scores = [t["formation_score"] for t in r["trials"]]
    assert scores == sorted(scores, reverse=True) and r["best"] == r["trials"][0]
    key = "learning_rate" if backend == "sb3" else "lr"
    assert len({t["config"][key] for t in r["trials"]}) == 2
    # best.toml is a config for train --config.
    if backend == "sb3":
        from shoal_agents.train import load_config

        best = load_config("ppo", tmp_path / "sw" / "best.toml")
    else:
        from shoal_agents.rllib import load_rllib_config

        best = load_rllib_config(tmp_path / "sw" / "best.toml")
    assert best[key] == r["best"]["config"][key]
    # Every trial's model is under --out (not in Ray's session folder); the best one is kept.
    sw = (tmp_path / "sw").resolve()
    for t in r["trials"]:
        assert Path(t["model"]).is_relative_to(sw / "tune") and Path(t["model"]).exists(), t
    kept = sw / ("best_model.zip" if backend == "sb3" else "best_checkpoint")
    assert r["best_model"] == str(kept) and kept.exists()
    # best.toml carries the whole task the trials trained on, and the train command.
    import tomllib

    text = (sw / "best.toml").read_text()
    task = tomllib.loads(text)["task"]
    sweep_table = tomllib.loads(SWEEPS[backend])["sweep"]
    assert task["action_mode"] == sweep_table.get("action_mode", "absolute")
    assert task["episode_steps"] == sweep_table["episode_steps"]
    assert task["scenario"] == "paper" and task["timesteps"] == sweep_table["timesteps"]
    assert f"--episode-steps {task['episode_steps']}" in text.splitlines()[1]


def test_the_cluster_shuts_down_and_leaves_no_process(cluster) -> None:
    assert _session_processes(cluster.session)  # the cluster's processes while it runs
    cluster.shutdown()
    deadline = time.monotonic() + 30
    while (left := _session_processes(cluster.session)) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not left, f"processes left by the cluster: {left}"
    assert not ray.is_initialized()


# ---- without a cluster -------------------------------------------------------------------


def test_native_and_pettingzoo_routes_fly_the_same_episode() -> None:
    from shoal_agents.rllib import make_env

    task = {"scenario": "paper", "max_episode_steps": 30}
    a = make_env({"route": "native", "task": task})
    b = make_env({"route": "pettingzoo", "task": task})
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(30):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        act = {k: rng.uniform(-1, 1, 3).astype(np.float32) for k in oa}
        oa, ra, ta, ua, _ = a.step(act)
        ob, rb, tb, ub, _ = b.step(act)
        assert ra == rb and ta == tb and ua == ub
    assert ua["__all__"]  # truncated at max_episode_steps (30), like formation_v1


def test_one_policy_per_follower_trains_and_evaluates(tmp_path) -> None:
    from shoal_agents import evaluate, load_policy
    from shoal_agents.rllib import train_rllib

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_RLLIB.replace("800", "200").replace("minibatch_size = 200",
                                                            "minibatch_size = 100"))  # fmt: skip
    out = tmp_path / "pf"
    # For a bench task (train --backend rllib --task): its scenario and environment.
    from shoal.tasks import get

    task = get("paper-noisy-v2")
    r = train_rllib(scenario=task.scenario, timesteps=200, seed=1, out=out,
                    max_episode_steps=50, config_path=cfg, num_env_runners=0,
                    num_envs_per_env_runner=1, policies="per_follower", env_route="pettingzoo",
                    task_kwargs=dict(task.kwargs), bench_task=task.name)  # fmt: skip
    assert r["modules"] == ["follower_0", "follower_1"] and r["env_route"] == "pettingzoo"
    assert r["task"]["observation_version"] == 2 and r["task"]["reward_length"] == 1.0
    assert "--task paper-noisy-v2" in r["reproduce"], r["reproduce"]
    assert r["cluster"]["address"] is None  # a local Ray, started and stopped
    assert not ray.is_initialized()
    modules = out / "checkpoint" / "learner_group" / "learner" / "rl_module"
    assert {p.name for p in modules.iterdir() if p.is_dir()} == {"follower_0", "follower_1"}
    policy = load_policy(str(out / "checkpoint"))
    assert policy.obs_dim == task.observation_size
    res = evaluate(policy, scenario=task.scenario, episodes=1, seed=3, steps=30)
    assert 0.0 < res.formation_score <= 1.0
    with pytest.raises(ValueError, match="acts for 2 followers"):
        policy.act(np.zeros((1, policy.obs_dim), np.float32))


def test_mappo_critic_reads_the_global_state_and_the_policy_only_its_observation(
    tmp_path,
) -> None:
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule
    from shoal_agents import evaluate, load_policy
    from shoal_agents.rllib import make_env, train_rllib

    # The env hands each agent its observation, then the global state (formation_v1's).
    env = make_env({"route": "native", "task": {"scenario": "paper"}, "critic": "centralised"})
    obs, _ = env.reset(seed=2)
    state = env.task.global_state()[0]
    d = env.task.obs_dim
    for i, agent in enumerate(env.agents):
        np.testing.assert_array_equal(obs[agent][:d], env.task.observations()[0, i])
        np.testing.assert_array_equal(obs[agent][d:], state)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_RLLIB.replace("800", "200").replace("minibatch_size = 200",
                                                            "minibatch_size = 100"))  # fmt: skip
    out = tmp_path / "mappo"
    r = train_rllib(scenario="paper", timesteps=200, seed=1, out=out, max_episode_steps=50,
                    config_path=cfg, num_env_runners=0, num_envs_per_env_runner=1,
                    critic="centralised")  # fmt: skip
    assert r["critic"] == "centralised"
    module = RLModule.from_checkpoint(
        str(out / "checkpoint" / "learner_group" / "learner" / "rl_module" / "shared")
    )
    assert type(module).__name__ == "CentralisedCriticModule"
    x = torch.as_tensor(np.stack([obs[a] for a in env.agents]), dtype=torch.float32)
    y = x.clone()
    y[:, d:] += 1.0  # another global state, the same observations
    with torch.no_grad():
        assert not torch.allclose(
            module.compute_values({"obs": x}), module.compute_values({"obs": y})
        )
        a = module.forward_inference({"obs": x})["action_dist_inputs"]
        b = module.forward_inference({"obs": y})["action_dist_inputs"]
    torch.testing.assert_close(a, b)  # the policy reads its own observation only
    policy = load_policy(str(out / "checkpoint"))
    assert (policy.obs_dim, policy.action_dim) == (d, 3)
    assert 0.0 < evaluate(policy, episodes=1, seed=3, steps=30).formation_score <= 1.0
    with pytest.raises(ValueError, match="native env route"):
        make_env({"route": "pettingzoo", "task": {"scenario": "paper"}, "critic": "centralised"})
    # Exported to ONNX it acts as the checkpoint does, from the observation alone.
    from shoal_agents.deploy import export_onnx

    contract = export_onnx(policy, tmp_path / "mappo.onnx")
    assert contract["input"]["shape"] == ["batch", d] and contract["max_abs_difference"] <= 1e-5
    onnx_policy = load_policy(str(tmp_path / "mappo.onnx"))
    local = np.stack([obs[a][:d] for a in env.agents])
    np.testing.assert_allclose(onnx_policy.act(local), policy.act(local), atol=1e-5, rtol=0)


def test_iterations_without_a_finished_episode_count_zero() -> None:
    from shoal_agents.rllib import _count

    # RLlib reports NaN episode statistics for an iteration in which no episode ended.
    result = {"env_runners": {"num_episodes": float("nan"), "num_env_steps_sampled": 4096}}
    assert _count(result, "env_runners", "num_episodes") == 0
    assert _count(result, "env_runners", "num_env_steps_sampled") == 4096
    assert _count(result, "env_runners", "missing") == 0


def test_ray_backend_cli_errors_are_one_line(capsys, tmp_path) -> None:
    for argv in (["train", "--backend", "rllib", "--algo", "sac", "--out", str(tmp_path)],
                 ["dataset", "--address", "auto", "--out", str(tmp_path / "x")],
                 ["leaderboard", "--address", "auto", "--out", str(tmp_path / "y")],
                 ["sweep", "--out", str(tmp_path / "z")],
                 ["dataset", "--backend", "ray", "--address", "127.0.0.1:1", "--out",
                  str(tmp_path / "d")],
                 ["train", "--backend", "rllib", "--address", "127.0.0.1:1", "--out",
                  str(tmp_path / "t")]):  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0], err
    # Nothing listens there: said at once, and nothing is created.
    assert "cannot connect to a Ray cluster at '127.0.0.1:1'" in err[0]
    assert not (tmp_path / "d").exists() and not (tmp_path / "t").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nbackend = "sb3"\n[space]\nnot_a_ppo_key = { choice = [1, 2] }\n')
    assert main(["sweep", "--config", str(bad), "--out", str(tmp_path / "w")]) == 2
    assert "not_a_ppo_key" in capsys.readouterr().err
