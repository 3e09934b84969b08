"""Model files from elsewhere: loading an SB3 zip unpickles nothing (SB3 pickles some entries of
its ``data`` with cloudpickle; shoal_agents rebuilds them from their JSON fields instead), and an
RLlib folder without Shoal's record is refused before RLlib reads it."""

from __future__ import annotations

import base64
import contextlib
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from shoal_agents.cli import main
from shoal_agents.loading import load_policy


class _Marker:
    """Writes its file when unpickled."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path(self.path).write_text, ("pwned",))


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    from shoal.sb3 import FormationVecEnv
    from stable_baselines3 import PPO, SAC

    root = tmp_path_factory.mktemp("models")
    env = FormationVecEnv(num_envs=1, scenario="paper", action_mode="residual")
    out = {}
    for name, cls, kw in (("ppo", PPO, {"n_steps": 16, "batch_size": 16}),
                          ("sac", SAC, {"learning_starts": 0, "batch_size": 8})):  # fmt: skip
        model = cls("MlpPolicy", env, device="cpu", seed=0, policy_kwargs={"net_arch": [8]}, **kw)
        model.learn(16)
        model.save(root / f"{name}.zip")
        out[name] = root / f"{name}.zip"
    return out


def _tampered(model: Path, out: Path, key: str, payload: object) -> Path:
    """``model`` with the ``:serialized:`` bytes of its data entry ``key`` replaced."""
    with zipfile.ZipFile(model) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    import cloudpickle

    blob = base64.b64encode(cloudpickle.dumps(payload)).decode()
    if key in data and isinstance(data[key], dict):
        data[key][":serialized:"] = blob
    else:
        data[key] = {":type:": "<class 'object'>", ":serialized:": blob}
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(out, "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)
    return out


KEYS = ["policy_class", "observation_space", "action_space", "lr_schedule", "_last_obs",
        "ep_info_buffer", "a_new_entry"]  # fmt: skip


@pytest.mark.parametrize("algo", ["ppo", "sac"])
@pytest.mark.parametrize("key", KEYS)
def test_a_crafted_sb3_zip_runs_no_code(models, tmp_path, algo, key) -> None:
    marker = tmp_path / "marker"
    bad = _tampered(models[algo], tmp_path / "model.zip", key, _Marker(marker))
    with contextlib.suppress(ValueError):  # refused (an unknown pickled entry), or loaded
        load_policy(str(bad))
    assert not marker.exists()


def test_a_crafted_sb3_zip_is_refused_in_one_line_by_the_cli(models, tmp_path, capsys) -> None:
    marker = tmp_path / "marker"
    bad = _tampered(models["ppo"], tmp_path / "model.zip", "exploit", _Marker(marker))
    assert main(["evaluate", "--policy", str(bad), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "refusing model entry 'exploit'" in err[-1]  # after the no-task warning
    assert not marker.exists()


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_honest_models_act_as_sb3_loads_them(models, algo) -> None:
    from stable_baselines3 import PPO, SAC

    reference = {"ppo": PPO, "sac": SAC}[algo].load(models[algo], device="cpu")
    policy = load_policy(str(models[algo]))
    obs = np.random.default_rng(0).normal(size=(7, policy.obs_dim)).astype(np.float32)
    assert np.array_equal(policy.act(obs), reference.predict(obs, deterministic=True)[0])
    assert policy.action_dim == reference.action_space.shape[0]


def test_sb3_reads_the_zips_tensors_with_weights_only() -> None:
    import inspect

    from stable_baselines3.common import save_util

    source = inspect.getsource(save_util.load_from_zip_file)
    assert "th.load(param_file, map_location=device, weights_only=True)" in source


def test_an_rllib_folder_without_shoals_record_is_refused(tmp_path, capsys) -> None:
    from shoal_agents.rllib import load_rllib_policy

    (tmp_path / "learner_group").mkdir()
    with pytest.raises(ValueError, match=r"shoal_agents\.json"):
        load_rllib_policy(tmp_path)
    assert main(["evaluate", "--policy", str(tmp_path), "--episodes", "1"]) == 2
