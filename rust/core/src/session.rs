//! A session: a world and, once configured, the learning task over it — what the binding
//! wraps. It owns the saved state: the state JSON (world and task) and its schema.

use serde::{Deserialize, Serialize};

use crate::control::ControllerKind;
use crate::data::EnvState;
use crate::error::{ScenarioError, SimulationError};
use crate::scenario::Scenario;
use crate::state::VehicleState;
use crate::task::{TaskConfig, TaskOutputs, TaskState};
use crate::world::{SavedWorld, World};

/// The version of the state schema (`Session::state_json`), checked on load.
pub const STATE_SCHEMA: &str = "shoal.state/2";

/// The state JSON as written: borrowed from the session.
#[derive(Serialize)]
struct SnapshotOut<'a> {
    schema: &'a str,
    num_envs: usize,
    is_reset: bool,
    vehicles: &'a [VehicleState],
    envs: &'a [EnvState],
    task: Option<&'a TaskState>,
    /// Whom the expert follows on request, when not every vehicle (see `SavedWorld`).
    #[serde(skip_serializing_if = "Option::is_none")]
    expert: Option<&'a [bool]>,
}

/// The state JSON as read.
#[derive(Deserialize)]
struct SnapshotIn {
    #[serde(default)]
    schema: String,
    num_envs: usize,
    is_reset: bool,
    vehicles: Vec<VehicleState>,
    envs: Vec<EnvState>,
    #[serde(default)]
    task: Option<TaskState>,
    #[serde(default)]
    expert: Option<Vec<bool>>,
}

/// A world and its learning task.
#[derive(Debug)]
pub struct Session {
    world: World,
    task: Option<TaskState>,
}

impl Session {
    /// A session over `world`, without a task.
    pub fn new(world: World) -> Self {
        Self { world, task: None }
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// The configured task.
    pub fn task(&self) -> Option<&TaskState> {
        self.task.as_ref()
    }

    /// Make the world a learning task (see `task`); the learned followers are flown
    /// `external` from now on. Replaces a task configured before.
    pub fn configure_task(&mut self, config: TaskConfig) -> Result<(), SimulationError> {
        let task = TaskState::new(&self.world, config)?;
        // The expert follows the learned vehicles when the task reads it: the expert action,
        // the residual's base or the controller-state block of the observation.
        let c = &task.config;
        let expert = c.expert || c.residual.is_some() || c.observation.controller_state;
        for &v in &task.config.learned {
            self.world.set_controller(v, ControllerKind::External)?;
            if expert {
                self.world.follow_expert(v, true)?;
            }
        }
        self.task = Some(task);
        Ok(())
    }

    /// Reset the envs `envs` (all when `None`) with `seeds` (one per env reset), world and
    /// task, and return the task's outputs.
    pub fn task_reset(
        &mut self,
        seeds: &[u64],
        envs: Option<&[usize]>,
    ) -> Result<TaskOutputs, SimulationError> {
        let Self { world, task } = self;
        let task = task.as_mut().ok_or_else(|| {
            SimulationError::Invalid("no task configured: call configure_task first".into())
        })?;
        let all: Vec<usize> = (0..world.num_envs()).collect();
        let envs = envs.unwrap_or(&all);
        if envs.len() != seeds.len() {
            return Err(SimulationError::Invalid(format!(
                "task_reset: {} envs but {} seeds",
                envs.len(),
                seeds.len()
            )));
        }
        if envs.len() == world.num_envs() && envs.iter().enumerate().all(|(i, &e)| i == e) {
            world.reset(seeds)?;
        } else {
            if !world.is_reset() {
                return Err(SimulationError::NotReset("task_reset"));
            }
            for (&e, &s) in envs.iter().zip(seeds) {
                world.reset_env(e, s)?;
            }
        }
        task.reset(world, envs, seeds);
        Ok(task.observe(world))
    }

    /// One step of the task with normalised actions (num_envs × learned × action_dim).
    pub fn task_step(&mut self, actions: &[f64]) -> Result<TaskOutputs, SimulationError> {
        if !self.world.is_reset() {
            return Err(SimulationError::NotReset("task_step"));
        }
        let task = self.task.as_mut().ok_or_else(|| {
            SimulationError::Invalid("no task configured: call configure_task first".into())
        })?;
        task.step(&mut self.world, actions)
    }

    /// The task's outputs for the current state, without stepping (zero rewards).
    pub fn task_observe(&mut self) -> Result<TaskOutputs, SimulationError> {
        let Self { world, task } = self;
        let task = task.as_mut().ok_or_else(|| {
            SimulationError::Invalid("no task configured: call configure_task first".into())
        })?;
        Ok(task.observe(world))
    }

    /// Serialise the full dynamic state (vehicles, clocks, RNG streams, the task) as JSON.
    pub fn state_json(&self) -> String {
        let w = &self.world;
        let snap = SnapshotOut {
            schema: STATE_SCHEMA,
            num_envs: w.num_envs(),
            is_reset: w.is_reset(),
            vehicles: w.vehicles(),
            envs: w.envs(),
            task: self.task.as_ref(),
            expert: (!w.scenario().expert.iter().all(|&x| x)).then_some(&w.scenario().expert[..]),
        };
        serde_json::to_string(&snap).expect("world state serialises")
    }

    /// Rebuild a session from a scenario and `state_json` output: the schema, then every
    /// length, index and range of the world and the task are checked against the scenario.
    pub fn from_state_json(
        scenario: Scenario,
        json: &str,
        threads: Option<usize>,
    ) -> Result<Self, ScenarioError> {
        let limit = crate::limits::MAX_STATE_BYTES;
        if json.len() > limit {
            return Err(ScenarioError::Parse {
                origin: "world state".into(),
                message: format!(
                    "{} bytes of JSON, more than the limit of {limit} (shoal._core.MAX_STATE_BYTES)",
                    json.len()
                ),
            });
        }
        // The parsed state takes at most a few bytes per byte of JSON (a number of ≥ 2 bytes,
        // `0,`, becomes 8, in vectors that grow by doubling): probe that much first, so a state
        // the system cannot hold is an error, not an abort.
        let mut probe: Vec<u8> = Vec::new();
        probe
            .try_reserve_exact(json.len().saturating_mul(8))
            .map_err(|_| {
                ScenarioError::Memory(format!(
                    "a world state of {} bytes of JSON needs about {} MB to read",
                    json.len(),
                    json.len().saturating_mul(8) >> 20
                ))
            })?;
        drop(probe);
        let snap: SnapshotIn = serde_json::from_str(json).map_err(|e| ScenarioError::Parse {
            origin: "world state".into(),
            message: crate::scenario::redact_message(&e.to_string()),
        })?;
        if snap.schema != STATE_SCHEMA {
            return Err(ScenarioError::invalid(
                "state.schema",
                format!("is not a state this Shoal reads ({STATE_SCHEMA})"),
            ));
        }
        let task = snap.task;
        let saved = SavedWorld {
            num_envs: snap.num_envs,
            is_reset: snap.is_reset,
            vehicles: snap.vehicles,
            envs: snap.envs,
            expert: snap.expert,
        };
        let (n, na) = (scenario.num_vehicles(), scenario.actuator.action_dim());
        let world = World::from_saved(scenario, saved, threads)?;
        if task
            .as_ref()
            .is_some_and(|t| !t.fits(world.num_envs(), n, na))
        {
            return Err(ScenarioError::invalid(
                "state.task",
                "does not match the scenario (learned vehicles, lengths or ranges)",
            ));
        }
        Ok(Self { world, task })
    }
}
