"""Type stubs of the compiled core, ``shoal._core`` (kept in step with rust/python/src/lib.rs)."""

import os
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any, Literal, final

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ANALYTIC_KINDS",
    "CONTROLLER_KINDS",
    "MAX_ARRAY_LEN",
    "MAX_FILE_BYTES",
    "MAX_GRID_VALUES",
    "MAX_LANES",
    "MAX_MAGNITUDE",
    "MAX_STATE_BYTES",
    "MAX_STEP_WORK",
    "MAX_SUBSTEPS",
    "MAX_TEXT_BYTES",
    "MAX_THREADS",
    "MAX_VEHICLES",
    "MAX_VEHICLE_SLOTS",
    "METRICS_DEFAULTS",
    "OBSERVATION_VERSIONS",
    "OBS_BASE",
    "OBS_CONTROLLER_STATE",
    "OBS_LEADER_VELOCITY",
    "OBS_PREVIOUS_ACTION",
    "REWARD_WEIGHTS",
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
    "_register_field_reader",
    "_world_from_state",
    "observation_bounds",
    "observation_layout",
    "preset_control_steps",
    "preset_toml",
    "scenario_presets",
    "vehicle_presets",
]
__version__: str
STATUS_RUNNING: int
STATUS_NON_FINITE: int
STATUS_PITCH_SINGULARITY: int
STATUS_FAILED: int
STATUS_BEYOND_DATA: int
STATUS_AGROUND: int
MAX_VEHICLE_SLOTS: int
MAX_VEHICLES: int
MAX_STEP_WORK: int
MAX_SUBSTEPS: int
MAX_THREADS: int
MAX_LANES: int
MAX_ARRAY_LEN: int
MAX_MAGNITUDE: float
MAX_FILE_BYTES: int
#: Largest scenario TOML text parsed (`World.from_toml`, a pickle's scenario).
MAX_TEXT_BYTES: int
#: Largest saved-state JSON read (a pickle's state): MAX_VEHICLE_SLOTS × 4096 bytes.
MAX_STATE_BYTES: int
MAX_GRID_VALUES: int
#: Observation values of a learned follower besides its previous action.
OBS_BASE: int
#: Index of the leader's velocity (3 values) in the observation.
OBS_LEADER_VELOCITY: int
#: Index of the previous action (action_dim values) in the observation.
OBS_PREVIOUS_ACTION: int
#: The default reward weights: formation, effort, smoothness, collision.
REWARD_WEIGHTS: dict[str, float]
#: Values of the controller-state block (``controller_state=True``).
OBS_CONTROLLER_STATE: int
#: The observation versions a task can ask for (docs/envs.md).
OBSERVATION_VERSIONS: tuple[int, ...]
_Kind = Literal["adaptive_smc", "adaptive_smc_mpc", "traditional_smc", "pid", "external"]
#: Every controller kind, in the core's order (``external``: actions from ``World.step``).
CONTROLLER_KINDS: tuple[_Kind, ...]
#: The analytic controllers: ``CONTROLLER_KINDS`` without ``external``.
ANALYTIC_KINDS: tuple[_Kind, ...]
#: The ``[metrics]`` defaults: convergence_time, score_length, convergence_threshold,
#: collision_distance.
METRICS_DEFAULTS: dict[str, float]
#: A scenario's sections besides name, description and vehicles (what ``derive`` may drop).
SCENARIO_SECTIONS: tuple[str, ...]

class ScenarioError(ValueError):
    """A scenario or vehicle description that cannot be used (the message names the field)."""

class SimulationError(RuntimeError):
    """The world cannot carry out the request in its current state (e.g. step before reset)."""

class InternalError(SimulationError):
    """An internal error (a bug in Shoal): the call failed without harming the process."""

_StateDict = dict[str, NDArray[np.float64] | NDArray[np.uint8]]
_FlowKind = Literal["none", "uniform", "meandering_jet", "gauss_markov", "gridded"]

@final
class Scenario:
    """A compiled scenario: a preset's name, a scenario file, or ``Scenario.from_toml(text)``.
    Read-only; ``derive`` makes another."""

    def __new__(cls, scenario: _ScenarioArg) -> Scenario: ...
    @staticmethod
    def from_toml(text: str, base_dir: str | os.PathLike[str] | None = None) -> Scenario: ...
    def derive(
        self,
        overrides: Mapping[str, Any] | None = None,
        drop: Sequence[str] | None = None,
    ) -> Scenario: ...
    def to_toml(self) -> str: ...
    def section(self, name: str) -> dict[str, Any] | None: ...
    @property
    def sections(self) -> list[str]: ...
    @property
    def name(self) -> str: ...
    @property
    def description(self) -> str: ...
    @property
    def base_dir(self) -> pathlib.Path | None: ...
    @property
    def physics_dt(self) -> float: ...
    @property
    def control_dt(self) -> float: ...
    @property
    def substeps(self) -> int: ...
    @property
    def duration(self) -> float: ...
    @property
    def control_steps(self) -> int: ...
    @property
    def workspace(self) -> tuple[list[float], list[float]]: ...
    @property
    def num_vehicles(self) -> int: ...
    @property
    def vehicle_names(self) -> list[str]: ...
    @property
    def vehicles(self) -> list[dict[str, Any]]: ...
    @property
    def controllers(self) -> list[_Kind]: ...
    @property
    def actuation_mode(self) -> Literal["wrench", "thrusters", "propeller_fins"]: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def action_limit(self) -> list[float]: ...
    @property
    def flow_kind(self) -> _FlowKind: ...
    @property
    def flow_files(self) -> dict[str, list[list[str]]]: ...
    @property
    def metrics(self) -> dict[str, float]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __reduce__(self) -> tuple[object, tuple[str, pathlib.Path | None]]: ...

_ScenarioArg = Scenario | str | os.PathLike[str]

@final
class World:
    """A batch of ``num_envs`` independent worlds sharing one scenario."""

    def __new__(
        cls,
        scenario: _ScenarioArg | None = None,
        num_envs: int | None = None,
        *,
        threads: int | None = None,
        controllers: str | Mapping[str | int, str] | None = None,
        expert: bool | Sequence[str | int] | None = None,
    ) -> World: ...
    @staticmethod
    def from_toml(
        text: str,
        num_envs: int | None = None,
        *,
        threads: int | None = None,
        controllers: str | Mapping[str | int, str] | None = None,
        base_dir: str | os.PathLike[str] | None = None,
        expert: bool | Sequence[str | int] | None = None,
    ) -> World: ...
    @property
    def controllers(self) -> list[str]: ...
    def set_controller(self, vehicle: str | int, kind: str) -> None: ...
    def expert_action(self) -> NDArray[np.float64]: ...
    @property
    def expert(self) -> list[bool]: ...
    def follow_expert(self, vehicle: str | int, on: bool = True) -> None: ...
    def references(self) -> dict[str, NDArray[np.float64]]: ...
    def control_info(
        self,
    ) -> dict[str, NDArray[np.float64] | NDArray[np.bool_] | NDArray[np.int64]]: ...
    @property
    def observation_extras(self) -> int: ...
    def metrics(self, env: int | None = None) -> dict[str, Any]: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def num_vehicles(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def actuation_mode(self) -> Literal["wrench", "thrusters", "propeller_fins"]: ...
    @property
    def action_limit(self) -> NDArray[np.float64]: ...
    @property
    def physics_dt(self) -> float: ...
    @property
    def control_dt(self) -> float: ...
    @property
    def substeps(self) -> int: ...
    @property
    def duration(self) -> float: ...
    @property
    def threads(self) -> int | None: ...
    @property
    def kernel(self) -> str: ...
    @kernel.setter
    def kernel(self, name: str) -> None: ...
    @property
    def scenario_name(self) -> str: ...
    @property
    def scenario_toml(self) -> str: ...
    @property
    def scenario(self) -> Scenario: ...
    @property
    def flow_fields(self) -> list[dict[str, Any]]: ...
    @property
    def vehicle_names(self) -> list[str]: ...
    @property
    def workspace(self) -> tuple[list[float], list[float]]: ...
    @property
    def seeds(self) -> list[int]: ...
    def reset(self, seed: int | Sequence[int] | None = None) -> _StateDict: ...
    def reset_envs(
        self, indices: Sequence[int], seeds: int | Sequence[int] | None = None
    ) -> _StateDict: ...
    def step(self, actions: NDArray[np.float64] | NDArray[np.float32]) -> _StateDict: ...
    def state(self) -> _StateDict: ...
    def configure_task(
        self,
        learned: Sequence[int],
        *,
        max_episode_steps: int,
        residual_scale: float | None = None,
        observation_noise: float = 0.0,
        leader_delay: int | None = None,
        weights: tuple[float, float, float, float] | None = None,
        expert: bool = True,
        observation_version: int = 2,
        controller_state: bool = False,
        reward_length: float | None = None,
    ) -> None: ...
    def task_reset(
        self,
        seed: int | Sequence[int] | None = None,
        envs: Sequence[int] | None = None,
        *,
        state: bool = True,
    ) -> dict[str, Any]: ...
    def task_step(
        self,
        actions: NDArray[np.float64] | NDArray[np.float32],
        *,
        state: bool = True,
        vector_info: bool = False,
    ) -> dict[str, Any]: ...
    def task_observe(self) -> dict[str, Any]: ...
    def set_vehicle_state(
        self,
        env: int,
        vehicle: str | int,
        position: Sequence[float],
        attitude: Sequence[float],
        body_velocity: Sequence[float],
    ) -> None: ...
    def flow_velocity(
        self,
        x: NDArray[np.float64],
        y: NDArray[np.float64],
        z: NDArray[np.float64],
        t: NDArray[np.float64],
        env: int | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]: ...
    def disturbance_force(
        self, env: int, vehicle: str | int, t: NDArray[np.float64]
    ) -> NDArray[np.float64]: ...
    def _inject_fault(self, env: int, phase: str) -> None: ...
    def _panic_for_test(self) -> None: ...
    def __reduce__(self) -> tuple[object, tuple[str, str, int | None]]: ...

def _world_from_state(scenario_toml: str, state_json: str, threads: int | None = None) -> World: ...
def observation_bounds(
    action_dim: int,
    extras: int = 0,
    controller_state: bool = False,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]: ...
def observation_layout(
    action_dim: int,
    extras: int = 0,
    version: int = 2,
    controller_state: bool = False,
) -> list[dict[str, Any]]: ...
def scenario_presets() -> list[str]: ...
def vehicle_presets() -> list[str]: ...
def preset_toml(name: str) -> str: ...
def preset_control_steps(name: str) -> int: ...
def _register_field_reader(
    reader: Any, data_dir: str | os.PathLike[str] | None = None, digest: Any = None
) -> None: ...
