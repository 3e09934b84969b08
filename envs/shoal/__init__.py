"""Shoal: fast, faithful simulation of AUV teams flying in formation through moving water.

The simulation lives in the compiled core (:mod:`shoal._core`, Rust); this package holds the
thin Python layers over it.

>>> import numpy as np, shoal
>>> world = shoal.World("paper", num_envs=4)
>>> state = world.reset(seed=0)
>>> state = world.step(np.zeros((4, world.num_vehicles, world.action_dim)))
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from shoal._core import (
    ANALYTIC_KINDS,
    CONTROLLER_KINDS,
    METRICS_DEFAULTS,
    SCENARIO_SECTIONS,
    STATUS_AGROUND,
    STATUS_BEYOND_DATA,
    STATUS_FAILED,
    STATUS_NON_FINITE,
    STATUS_PITCH_SINGULARITY,
    STATUS_RUNNING,
    InternalError,
    Scenario,
    ScenarioError,
    SimulationError,
    World,
    __version__,
    _register_field_reader,
    preset_control_steps,
    preset_toml,
    scenario_presets,
    vehicle_presets,
)
from shoal.hooks import after_import

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import ArrayLike, NDArray


def _read_field(request: Any) -> Any:
    """The core's gridded-field reader: :func:`shoal.currents.read_field`, imported when a
    scenario first needs a field (the reader needs NumPy, xarray and the file libraries)."""
    from shoal import currents

    return currents.read_field(request)


def _field_digest(path: str) -> str:
    from shoal import currents

    return currents.sha256(path)


#: Submodules loaded when first read as attributes (PEP 562): ``shoal.currents`` imports NumPy
#: and is needed only by gridded flows.
_LAZY = {"currents": "currents"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return importlib.import_module(f"shoal.{_LAZY[name]}")
    raise AttributeError(f"module 'shoal' has no attribute {name!r}")


# shoal.currents.data_dir() without importing it: its folder is this package's data/.
_register_field_reader(_read_field, os.path.join(os.path.dirname(__file__), "data"), _field_digest)

__all__ = [
    "ANALYTIC_KINDS",
    "CONTROLLER_KINDS",
    "METRICS_DEFAULTS",
    "SCENARIO_SECTIONS",
    "STATUS_AGROUND",
    "STATUS_BEYOND_DATA",
    "STATUS_FAILED",
    "STATUS_NON_FINITE",
    "STATUS_PITCH_SINGULARITY",
    "STATUS_RUNNING",
    "InternalError",
    "Scenario",
    "ScenarioError",
    "SimulationError",
    "World",
    "__version__",
    "flow_velocity",
    "preset_toml",
    "scenario_presets",
    "vehicle_presets",
]


#: The Gymnasium ids and their keyword arguments. ``FormationOcean-v1`` keeps the observation
#: of version 1 it was registered with (the others are the same under either version).
_GYM_VARIANTS: dict[str, dict[str, object]] = {
    "shoal/Formation-v1": {},
    "shoal/FormationResidual-v1": {"action_mode": "residual"},
    "shoal/FormationWrench-v1": {"scenario": "paper_wrench"},
    "shoal/FormationTorpedo-v1": {"scenario": "paper_torpedo"},
    "shoal/FormationCurrentStep-v1": {"scenario": "current_step"},
    "shoal/FormationOcean-v1": {"scenario": "ocean", "observation_version": 1},
    "shoal/FormationOcean-v2": {"scenario": "ocean", "observation_version": 2},
    "shoal/FormationOcean-v3": {"scenario": "ocean_v3", "observation_version": 2},
}


def _bench_variants() -> dict[str, dict[str, object]]:
    """The frozen tasks' Gymnasium ids (``shoal.tasks``): each flies its training scenario
    with the task's environment settings."""
    from shoal.tasks import TASKS

    return {t.gym_id: {"scenario": t.scenario, **t.kwargs} for t in TASKS.values()}


_GYM_VARIANTS.update(_bench_variants())


def _register_gymnasium(gymnasium: Any) -> None:
    """Register the Gymnasium ids. Each spec carries ``max_episode_steps``: its scenario's
    duration in control steps."""
    for env_id, kwargs in _GYM_VARIANTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point="shoal.gym_env:FormationEnv",
                vector_entry_point="shoal.gym_env:FormationVectorEnv",
                max_episode_steps=preset_control_steps(str(kwargs.get("scenario", "paper"))),
                kwargs=kwargs,
            )


def _register_pettingzoo(pettingzoo: Any) -> None:
    """Register the PettingZoo ids (parallel and AEC, one name); ``max_cycles`` is left to the
    env: the chosen scenario's duration."""
    for env_id, kwargs in _bench_variants().items():  # the tasks' PettingZoo ids
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", env_id, "shoal.formation_v1:parallel_env",
                                kwargs=kwargs)  # fmt: skip
        if env_id not in pettingzoo.aec_registry:
            pettingzoo.register("aec", env_id, "shoal.formation_v1:env", kwargs=kwargs)
    if "shoal/formation-v1" not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", "shoal/formation-v1", "shoal.formation_v1:parallel_env")
    if "shoal/formation-v1" not in pettingzoo.aec_registry:
        pettingzoo.register("aec", "shoal/formation-v1", "shoal.formation_v1:env")


# Registered on import: at once where Gymnasium / PettingZoo are imported already, else as soon
# as they are (shoal.hooks; importing them here would double a light command's start-up).
after_import("gymnasium", _register_gymnasium)
after_import("pettingzoo", _register_pettingzoo)


def flow_velocity(
    x: ArrayLike,
    y: ArrayLike,
    z: ArrayLike,
    t: ArrayLike,
    scenario: str | os.PathLike[str] | Scenario | World = "paper",
    *,
    seed: int | Sequence[int] | None = 0,
    env: int = 0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Water velocity (u, v, w) in m/s, inertial NED axes, at points (x, y, z) and times t.

    The inputs broadcast against each other; the three outputs have the broadcast shape.
    ``scenario`` is a preset name, a path to a scenario TOML file, a :class:`Scenario`, or a
    :class:`World` (whose
    env ``env`` is queried as it is now). For a scenario, a one-env world is reset with
    ``seed``, which matters for the flows with per-episode random state: the Gauss–Markov
    current (returned in its reset state), a gridded flow's window (its file, start time and
    offset: ``random_start``, ``random_offset``, several ``files``) and ``[randomize]
    flow_speed``.
    """
    import numpy as np

    if isinstance(scenario, World):
        world = scenario
    else:
        world = World(scenario, 1)
        world.reset(seed=seed)
        env = 0
    arrays = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, z, t)))
    shape = arrays[0].shape
    flat = [np.ascontiguousarray(a.reshape(-1)) for a in arrays]
    u, v, w = world.flow_velocity(*flat, env=env)
    return u.reshape(shape), v.reshape(shape), w.reshape(shape)
