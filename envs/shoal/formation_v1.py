"""PettingZoo environment: the learned followers of an AUV formation.

| | |
|---|---|
| Import | `shoal.formation_v1`, `pettingzoo.make("parallel"/"aec", "shoal/formation-v1")` |
| Actions | `Box(-1, 1, (A,), float32)` per agent (A = 3 thrusts in `paper`, 6 in `paper_wrench`) |
| Parallel API | yes: `parallel_env()` (native); AEC by conversion: `env()` (wrapped), `raw_env()` |
| Agents | the learned followers, `follower_0` … (default: all followers) |
| Observation shape | `(D,)` float32 per agent: the core's layout (`task.observation_layout()`) |
| State shape | `(L D + 12 V + 1,)` float32 (`state()`, `state_space`) |

Observations, actions, rewards and episode end are those of `shoal.gym_env.FormationEnv`
(documented there and in docs/envs.md), per learned follower. Followers not listed in
``learned`` and the leader are flown by the analytic controller ``others`` inside the Rust step.
Every agent's ``info`` carries ``expert_action`` (the adaptive SMC's command now, in the same
action space), the slot distance, the time, the reward components and the episode-end flags,
with the same keys and types after ``reset`` as after ``step``. All agents end together (a
collision, a vehicle out of the workspace, divergence, or ``max_cycles``).

``state()`` is the global state for centralised critics (MAPPO and the like), see
`FormationParallelEnv.state`.

PettingZoo's naming: ``parallel_env()`` is the parallel env, ``raw_env()`` the AEC env
converted from it, ``env()`` that AEC env with PettingZoo's order-enforcing wrapper.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from numpy.typing import NDArray
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from shoal.formation import FormationTask, check_seed, learned_names
from shoal.gym_env import TASK_ARGS, _check_actions, _task_kwargs
from shoal.render import TaskRendering, episode_state
from shoal.seeding import next_world_seed

__all__ = ["FormationParallelEnv", "env", "parallel_env", "raw_env"]


class FormationParallelEnv(TaskRendering, ParallelEnv, EzPickle):
    """The learned followers of a formation as a PettingZoo ``ParallelEnv`` (module docs)."""

    metadata = {
        "name": "formation_v1",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self, render_mode: str | None = None, max_cycles: int | None = None, **kwargs: Any
    ) -> None:
        EzPickle.__init__(self, render_mode=render_mode, max_cycles=max_cycles, **kwargs)
        task_kwargs = _task_kwargs(
            kwargs,
            TASK_ARGS - {"max_episode_steps"},
            "FormationParallelEnv.__init__()",
            ("render_mode", "max_cycles"),
        )
        task_kwargs["learned"] = learned_names(task_kwargs.get("learned", "all"))
        if max_cycles is not None:
            task_kwargs["max_episode_steps"] = max_cycles
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.task = FormationTask(num_envs=1, **task_kwargs)
        self.metadata = {**self.metadata, "render_fps": round(1 / self.task.world.control_dt)}
        self.max_cycles = self.task.max_episode_steps
        self.possible_agents = list(self.task.learned)
        self.agents: list[str] = []
        obs_space = spaces.Box(self.task.obs_low, self.task.obs_high, dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.task.action_dim,), dtype=np.float32)
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(self.task.state_low, self.task.state_high, dtype=np.float32)
        self._rng = np.random.default_rng()

    def __getstate__(self) -> dict[str, Any]:
        return episode_state(self)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def _agent_space(self, spaces_: dict[str, spaces.Box], agent: str, what: str) -> spaces.Box:
        if isinstance(agent, str) and agent in spaces_:
            return spaces_[agent]
        raise (ValueError if isinstance(agent, str) else TypeError)(
            f"{what}(agent): agent must be one of {self.possible_agents} (one name), got {agent!r}"
        )

    def observation_space(self, agent: str) -> spaces.Box:
        try:
            return self._obs_spaces[agent]
        except (KeyError, TypeError):
            return self._agent_space(self._obs_spaces, agent, "observation_space")

    def action_space(self, agent: str) -> spaces.Box:
        try:
            return self._act_spaces[agent]
        except (KeyError, TypeError):
            return self._agent_space(self._act_spaces, agent, "action_space")

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._rng = np.random.default_rng(check_seed(seed))
        self.task.reset([next_world_seed(self._rng)])
        self.agents = list(self.possible_agents)
        if self._renderer is not None:
            self._renderer.reset()
        obs = self.task.observations()[0]
        infos = self.task.infos(None)[0]
        return (
            {a: obs[i].copy() for i, a in enumerate(self.agents)},
            {a: infos[i] for i, a in enumerate(self.agents)},
        )

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, NDArray[np.float32]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset()")
        if not isinstance(actions, Mapping):
            raise TypeError(
                "actions must be a dict {agent name: action} for the agents "
                f"{self.agents}, got {type(actions).__name__}"
            )
        bad = [k for k in actions if not isinstance(k, str)]
        if bad:
            raise TypeError(f"actions' keys must be agent names (str), got {bad[0]!r}")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for unknown or finished agents {sorted(unknown)}")
        missing = set(self.agents) - set(actions)
        if missing:
            raise ValueError(f"actions missing for agents {sorted(missing)}")
        agents = self.agents
        a = _check_actions([actions[ag] for ag in agents], self.task.action_dim)
        self.task.step(a[None])
        out = self.task.outcome()
        obs = self.task.observations()[0]  # a fresh array: rows are handed out as views
        infos = self.task.infos(out)[0]
        term, trunc = bool(out["terminated"][0]), bool(out["truncated"][0])
        rewards = out["reward"][0].tolist()
        result = (
            {ag: obs[i] for i, ag in enumerate(agents)},
            {ag: rewards[i] for i, ag in enumerate(agents)},
            {ag: term for ag in agents},
            {ag: trunc for ag in agents},
            {ag: infos[i] for i, ag in enumerate(agents)},
        )
        if term or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return result

    def state(self) -> NDArray[np.float32]:
        """The global state, a float32 vector in ``state_space``, for centralised critics:

        - every learned follower's observation, in ``possible_agents`` order (L × D, D its
          size: ``task.obs_dim``);
        - per vehicle of the world, the leader first and then every follower (learned or
          not), in the world's order: its position minus the workspace centre (m, NED), its
          inertial velocity (m/s) and sin, cos of its roll, pitch, yaw (12 × V);
        - the elapsed fraction of the episode, t / (max_cycles · control_dt), in [0, 1].

        It is defined after ``reset`` at every step, the last one included."""
        return self.task.global_state()[0]


@functools.wraps(FormationParallelEnv)
def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    """The parallel environment (see the module docs)."""
    return FormationParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC environment, converted from the parallel one, without wrappers."""
    return parallel_to_aec_wrapper(FormationParallelEnv(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC environment as PettingZoo hands it out: ``raw_env`` in the order-enforcing
    wrapper (actions outside the box are clipped by the env itself, NaN is an error)."""
    return OrderEnforcingWrapper(raw_env(**kwargs))
