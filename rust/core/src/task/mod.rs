//! The learning task every environment adapter shares, in one call per step: normalised
//! actions of the learned followers in; observations, rewards, episode-end flags and the info
//! arrays out (docs/envs.md). The Gymnasium, vector, PettingZoo and SB3 adapters only reshape
//! these arrays and build their dicts.
//!
//! The task is a layer above the world: it reads the world (and steps it with the commands its
//! actions stand for), the world knows nothing of it. Brax's shape: the physics step knows no
//! RL; the env's state wraps it.

pub mod observation;

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::SimulationError;
use crate::kinematics::Attitude;
use crate::limits;
use crate::rng::{Purpose, normal3, stream};
use crate::state::Status;
use crate::world::World;
use observation::{LEADER_VELOCITY, LearnerOutputs, PREVIOUS_ACTION, learner_outputs};
pub use observation::{ObservationSpec, observation_bounds};

/// Reward weights (docs/envs.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RewardWeights {
    pub formation: f64,
    pub effort: f64,
    pub smoothness: f64,
    pub collision: f64,
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self {
            formation: 1.0,
            effort: 0.01,
            smoothness: 0.01,
            collision: 10.0,
        }
    }
}

/// What the task is: who learns, how actions map to commands, how it is rewarded and ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskConfig {
    /// Vehicle indices of the learned followers (flown `external`).
    pub learned: Vec<usize>,
    /// `Some(scale)`: actions are added to the adaptive SMC's command, scaled by `scale`.
    pub residual: Option<f64>,
    pub max_episode_steps: u64,
    /// Standard deviation of extra noise on observations 0–5 (m, m/s).
    pub observation_noise: f64,
    /// Steps of delay of the leader-velocity observation.
    pub leader_delay: usize,
    pub weights: RewardWeights,
    /// Compute the expert's action for the infos (the adaptive SMC's command, normalised).
    pub expert: bool,
    /// What the observation holds (its version, the controller-state block); saved tasks
    /// from before it read as version 1.
    #[serde(default)]
    pub observation: ObservationSpec,
    /// The length ℓ (m) of the formation term exp(−(d/ℓ)²); `None`: the scenario's
    /// `[metrics] score_length`.
    #[serde(default)]
    pub reward_length: Option<f64>,
}

/// The task's per-env memory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskState {
    pub config: TaskConfig,
    /// Steps since reset, per env.
    pub steps: Vec<u64>,
    /// The last (clipped, normalised) action per env and learned follower.
    pub previous: Vec<f64>,
    noise: Vec<rand_pcg::Pcg64>,
    /// The leader's inertial velocity over the last `leader_delay + 1` steps, per env.
    leader: Vec<VecDeque<[f64; 3]>>,
    /// The observation's bounds, worked out once (they follow from the config and the
    /// world's scenario, which do not change under a task).
    #[serde(skip)]
    bounds: BoundsCache,
}

/// A cache of the observation bounds: not part of the task's state (never saved, equal
/// whatever it holds).
#[derive(Debug, Clone, Default)]
struct BoundsCache(std::sync::OnceLock<(Vec<f32>, Vec<f32>)>);

impl PartialEq for BoundsCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Everything a step (or a reset) gives the adapters, env-major.
#[derive(Debug, Clone, Default)]
pub struct TaskOutputs {
    /// num_envs × learned × (`OBS_BASE` + A), float32, clipped into the observation space.
    pub obs: Vec<f32>,
    pub reward: Vec<f64>,
    pub reward_formation: Vec<f64>,
    pub reward_effort: Vec<f64>,
    pub reward_smoothness: Vec<f64>,
    pub reward_collision: Vec<f64>,
    pub slot_distance: Vec<f64>,
    /// num_envs × learned × A, float32 (zeros in residual mode, or without `expert`).
    pub expert: Vec<f32>,
    /// Per env.
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub collision: Vec<bool>,
    pub out_of_workspace: Vec<bool>,
    pub diverged: Vec<bool>,
    pub time: Vec<f64>,
}

impl TaskConfig {
    /// The task's rules, in one place (the binding and saved states are checked by them):
    /// learned followers that exist and are listed once, an episode of ≥ 1 step, a leader
    /// delay within the limit, finite noise and weights within ±1e6, a residual scale in
    /// (0, 1000].
    pub fn validate(&self, num_vehicles: usize) -> Result<(), SimulationError> {
        let invalid = |m: String| Err(SimulationError::Invalid(m));
        let w = &self.weights;
        for (name, v) in [
            ("observation_noise", self.observation_noise),
            ("weights[0]", w.formation),
            ("weights[1]", w.effort),
            ("weights[2]", w.smoothness),
            ("weights[3]", w.collision),
        ] {
            if !(v.is_finite() && v.abs() <= 1e6) {
                return invalid(format!("{name} must be finite and within ±1e6, got {v}"));
            }
        }
        if self.observation_noise < 0.0 {
            return invalid(format!(
                "observation_noise must be ≥ 0, got {}",
                self.observation_noise
            ));
        }
        if let Some(r) = self.residual {
            if !(r.is_finite() && r > 0.0 && r <= 1e3) {
                return invalid(format!("residual_scale must be within (0, 1000], got {r}"));
            }
        }
        if self.learned.is_empty() {
            return invalid("the task needs at least one learned follower".into());
        }
        let n = num_vehicles;
        for (i, &v) in self.learned.iter().enumerate() {
            if v == 0 || v >= n {
                return invalid(format!(
                    "learned vehicle {v} is not a follower (vehicles 1..{n})"
                ));
            }
            if self.learned[..i].contains(&v) {
                return invalid(format!("learned vehicle {v} is listed twice"));
            }
        }
        if self.leader_delay > limits::MAX_DELAY_STEPS {
            return invalid(format!(
                "leader_delay must be ≤ {} steps",
                limits::MAX_DELAY_STEPS
            ));
        }
        if self.max_episode_steps == 0 {
            return invalid("max_episode_steps must be ≥ 1".into());
        }
        if let Some(l) = self.reward_length {
            if !(l.is_finite() && l > 0.0 && l <= 1e6) {
                return invalid(format!("reward_length must be within (0, 1e6] m, got {l}"));
            }
        }
        if !observation::OBSERVATION_VERSIONS.contains(&self.observation.version) {
            return invalid(format!(
                "observation_version must be one of {:?}, got {}",
                observation::OBSERVATION_VERSIONS,
                self.observation.version
            ));
        }
        Ok(())
    }
}

impl TaskState {
    pub fn new(world: &World, config: TaskConfig) -> Result<Self, SimulationError> {
        config.validate(world.num_vehicles())?;
        if config.leader_delay > 0 && config.observation.version >= 2 && heard_leader(world) {
            return Err(SimulationError::Invalid(
                "leader_delay delays the leader's navigation velocity, which an observation of \
                 version 2 does not read where the followers hear the leader (the link has its \
                 own latency): use leader_delay = 0, or observation_version = 1"
                    .into(),
            ));
        }
        let e = world.num_envs();
        Ok(Self {
            steps: vec![0; e],
            previous: vec![0.0; e * config.learned.len() * world.action_dim()],
            noise: (0..e).map(|i| stream(i as u64, Purpose::Task)).collect(),
            leader: vec![VecDeque::new(); e],
            config,
            bounds: BoundsCache::default(),
        })
    }

    /// A saved task fits a world of `num_envs` envs × `num_vehicles` vehicles with
    /// `action_dim` actions: its rules hold, every per-env memory has one entry per env, the
    /// leader logs the configured delay's length, and the values are finite and in range.
    pub fn fits(&self, num_envs: usize, num_vehicles: usize, action_dim: usize) -> bool {
        let l = self.config.learned.len();
        self.config.validate(num_vehicles).is_ok()
            && self.steps.len() == num_envs
            && self.previous.len() == num_envs * l * action_dim
            && self
                .previous
                .iter()
                .all(|x| x.is_finite() && x.abs() <= 1.0)
            && self.noise.len() == num_envs
            && self.leader.len() == num_envs
            && self.leader.iter().all(|h| {
                h.len() <= self.config.leader_delay + 1 && h.iter().flatten().all(|x| x.is_finite())
            })
    }

    fn learned_len(&self) -> usize {
        self.config.learned.len()
    }

    /// After `world` reset the envs `envs` with `seeds`: restart their task memory.
    pub fn reset(&mut self, world: &World, envs: &[usize], seeds: &[u64]) {
        let block = self.learned_len() * world.action_dim();
        for (&e, &seed) in envs.iter().zip(seeds) {
            self.steps[e] = 0;
            self.previous[e * block..(e + 1) * block].fill(0.0);
            self.noise[e] = stream(seed, Purpose::Task);
            let v = leader_velocity(world, e);
            self.leader[e] = std::iter::repeat_n(v, self.config.leader_delay + 1).collect();
        }
    }

    /// The world's commands for normalised actions (num_envs × learned × A).
    pub fn commands(&self, world: &World, actions: &[f64]) -> Vec<f64> {
        let (e, n, a, l) = (
            world.num_envs(),
            world.num_vehicles(),
            world.action_dim(),
            self.learned_len(),
        );
        let limit = world.scenario().actuator.bounds();
        let mut full = vec![0.0; e * n * a];
        for env in 0..e {
            for (li, &v) in self.config.learned.iter().enumerate() {
                // The residual's base: the expert the task asked to follow this vehicle.
                let base = self.config.residual.map(|_| {
                    world
                        .expert_action(env, v)
                        .expect("a residual task's expert follows its learned vehicles")
                });
                for k in 0..a {
                    let x = actions[(env * l + li) * a + k].clamp(-1.0, 1.0) * limit[k];
                    let cmd = match (&base, self.config.residual) {
                        (Some(ex), Some(scale)) => (ex[k] + scale * x).clamp(-limit[k], limit[k]),
                        _ => x,
                    };
                    full[(env * n + v) * a + k] = cmd;
                }
            }
        }
        full
    }

    /// One step of the task: the world steps with the learned followers' actions, then the
    /// outputs of the new state. Actions outside [−1, 1] are clipped; a non-finite action is an
    /// error (nothing is stepped).
    pub fn step(
        &mut self,
        world: &mut World,
        actions: &[f64],
    ) -> Result<TaskOutputs, SimulationError> {
        let (e, a, l) = (world.num_envs(), world.action_dim(), self.learned_len());
        if actions.len() != e * l * a {
            return Err(SimulationError::ActionLength {
                expected: e * l * a,
                got: actions.len(),
                per_vehicle: a,
            });
        }
        if let Some(i) = actions.iter().position(|x| !x.is_finite()) {
            return Err(SimulationError::NonFiniteAction {
                env: i / (l * a),
                vehicle: self.config.learned[(i / a) % l],
                index: i % a,
                value: actions[i],
            });
        }
        let commands = self.commands(world, actions);
        world.step(&commands)?;
        for env in 0..e {
            self.steps[env] += 1;
            let v = leader_velocity(world, env);
            let hist = &mut self.leader[env];
            hist.push_back(v);
            while hist.len() > self.config.leader_delay + 1 {
                hist.pop_front();
            }
        }
        // The action taken: the given one, clipped; for a learned follower whose controller
        // was switched to an analytic one (expert datasets), the command it flew, normalised.
        let mut clipped: Vec<f64> = actions.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
        let sc = world.scenario();
        let limit = sc.actuator.bounds();
        for (li, &v) in self.config.learned.iter().enumerate() {
            if sc.kinds[v] == crate::control::ControllerKind::External {
                continue;
            }
            for env in 0..e {
                let applied = &world.envs()[env].previous[v * a..(v + 1) * a];
                for k in 0..a {
                    clipped[(env * l + li) * a + k] = (applied[k] / limit[k]).clamp(-1.0, 1.0);
                }
            }
        }
        let learner = self.learner(world);
        let mut out = self.outputs(world, Some(&clipped), &learner);
        self.previous = clipped;
        out.obs = self.observations(world, &learner.obs);
        sanitize(&mut out, l);
        Ok(out)
    }

    /// The outputs of the current state (after a reset: no action, zero rewards).
    pub fn observe(&mut self, world: &World) -> TaskOutputs {
        let learner = self.learner(world);
        let mut out = self.outputs(world, None, &learner);
        out.obs = self.observations(world, &learner.obs);
        sanitize(&mut out, self.learned_len());
        out
    }

    fn learner(&self, world: &World) -> LearnerOutputs {
        learner_outputs(
            world,
            &self.config.learned,
            world.scenario().config.metrics.collision_distance,
            &self.config.observation,
        )
    }

    /// The length of this task's observation in `world`.
    pub fn observation_dim(&self, world: &World) -> usize {
        observation::observation_dim(
            world.action_dim(),
            observation::observation_extras(world),
            &self.config.observation,
        )
    }

    /// Observations, with the previous action, the leader delay and the noise.
    fn observations(&mut self, world: &World, obs: &[f64]) -> Vec<f32> {
        let (e, a, l) = (world.num_envs(), world.action_dim(), self.learned_len());
        let extras = observation::observation_extras(world);
        let dim = self.observation_dim(world);
        let (lo, hi) = self
            .bounds
            .0
            .get_or_init(|| observation::spec_bounds(a, extras, &self.config.observation));
        let mut out = vec![0.0f32; obs.len()];
        for env in 0..e {
            for li in 0..l {
                let base = (env * l + li) * dim;
                let mut o = obs[base..base + dim].to_vec();
                o[PREVIOUS_ACTION..PREVIOUS_ACTION + a]
                    .copy_from_slice(&self.previous[(env * l + li) * a..][..a]);
                if self.config.observation_noise > 0.0 {
                    let s = self.config.observation_noise;
                    let (n1, n2) = (normal3(&mut self.noise[env]), normal3(&mut self.noise[env]));
                    for k in 0..3 {
                        o[k] += s * n1[k];
                        o[3 + k] += s * n2[k];
                    }
                }
                if self.config.leader_delay > 0 {
                    let v = self.config.learned[li];
                    let m = &world.envs()[env].measured[v];
                    let r = Attitude::new(m.eta[3], m.eta[4], m.eta[5]).rotation();
                    let d = self.leader[env].front().copied().unwrap_or([0.0; 3]);
                    for k in 0..3 {
                        o[LEADER_VELOCITY + k] =
                            r[(0, k)] * d[0] + r[(1, k)] * d[1] + r[(2, k)] * d[2];
                    }
                }
                for (k, x) in o.iter().enumerate() {
                    // Clip in f64, then round to f32 (NaN cannot occur: the state is finite).
                    out[base + k] = (x.clamp(f64::from(lo[k]), f64::from(hi[k]))) as f32;
                }
            }
        }
        out
    }

    fn outputs(
        &self,
        world: &World,
        action: Option<&[f64]>,
        learner: &LearnerOutputs,
    ) -> TaskOutputs {
        let (e, a, l) = (world.num_envs(), world.action_dim(), self.learned_len());
        let cfg = &world.scenario().config.metrics;
        let (dist, collision, outside) = (&learner.distance, &learner.collision, &learner.outside);
        let w = &self.config.weights;
        let mut out = TaskOutputs {
            slot_distance: dist.clone(),
            collision: collision.clone(),
            out_of_workspace: outside.clone(),
            diverged: world
                .envs()
                .iter()
                .map(|s| !matches!(s.status, Status::Running | Status::BeyondData))
                .collect(),
            time: (0..e).map(|i| world.time(i)).collect(),
            ..TaskOutputs::default()
        };
        let zeros = vec![0.0; e * l];
        if let Some(act) = action {
            let length = self.config.reward_length.unwrap_or(cfg.score_length);
            out.reward_formation = dist
                .iter()
                .map(|d| w.formation * (-(d / length).powi(2)).exp())
                .collect();
            out.reward_effort = (0..e * l)
                .map(|i| {
                    -w.effort * act[i * a..(i + 1) * a].iter().map(|x| x * x).sum::<f64>()
                        / a as f64
                })
                .collect();
            out.reward_smoothness = (0..e * l)
                .map(|i| {
                    let d: f64 = act[i * a..(i + 1) * a]
                        .iter()
                        .zip(&self.previous[i * a..(i + 1) * a])
                        .map(|(x, p)| (x - p) * (x - p))
                        .sum();
                    -w.smoothness * d / a as f64
                })
                .collect();
            out.reward_collision = (0..e * l)
                .map(|i| if collision[i / l] { -w.collision } else { 0.0 })
                .collect();
            out.reward = (0..e * l)
                .map(|i| {
                    out.reward_formation[i]
                        + out.reward_effort[i]
                        + out.reward_smoothness[i]
                        + out.reward_collision[i]
                })
                .collect();
        } else {
            out.reward_formation.clone_from(&zeros);
            out.reward_effort.clone_from(&zeros);
            out.reward_smoothness.clone_from(&zeros);
            out.reward_collision.clone_from(&zeros);
            out.reward = zeros;
        }
        out.terminated = (0..e)
            .map(|i| out.collision[i] || out.out_of_workspace[i] || out.diverged[i])
            .collect();
        out.truncated = (0..e)
            .map(|i| {
                action.is_some()
                    && (self.steps[i] >= self.config.max_episode_steps
                        || world.envs()[i].status == Status::BeyondData)
                    && !out.terminated[i]
            })
            .collect();
        out.expert = vec![0.0f32; e * l * a];
        if self.config.expert && self.config.residual.is_none() {
            let limit = world.scenario().actuator.bounds();
            for env in 0..e {
                for (li, &v) in self.config.learned.iter().enumerate() {
                    let ex = world
                        .expert_action(env, v)
                        .expect("a task's expert follows its learned vehicles");
                    for k in 0..a {
                        let x = (ex[k] / limit[k]).clamp(-1.0, 1.0);
                        out.expert[(env * l + li) * a + k] = x as f32;
                    }
                }
            }
        }
        out
    }
}

/// Whether the followers' slots ride on what they hear of the leader (a broadcast or the
/// acoustic link) rather than on its desired path.
fn heard_leader(world: &World) -> bool {
    world
        .scenario()
        .config
        .formation
        .as_ref()
        .is_some_and(|f| f.anchor != crate::formation::Anchor::LeaderPath)
}

/// The leader's inertial velocity in env `e`'s navigation solution.
fn leader_velocity(world: &World, e: usize) -> [f64; 3] {
    let m = &world.envs()[e].measured[0];
    let r = Attitude::new(m.eta[3], m.eta[4], m.eta[5]).rotation();
    let v = r * nalgebra::Vector3::new(m.nu[0], m.nu[1], m.nu[2]);
    [v.x, v.y, v.z]
}

/// The last line of defence: an env with any non-finite output (which the world's own checks
/// should have made impossible) gets zeros there and ends as diverged, so no NaN or infinity
/// ever reaches a learner.
fn sanitize(out: &mut TaskOutputs, learned: usize) {
    let e = out.time.len();
    if e == 0 {
        return;
    }
    let obs_dim = out.obs.len() / (e * learned).max(1);
    let act_dim = out.expert.len() / (e * learned).max(1);
    for env in 0..e {
        let mut bad = !out.time[env].is_finite();
        let rows = env * learned..(env + 1) * learned;
        for list in [
            &mut out.reward,
            &mut out.reward_formation,
            &mut out.reward_effort,
            &mut out.reward_smoothness,
            &mut out.reward_collision,
            &mut out.slot_distance,
        ] {
            for x in &mut list[rows.clone()] {
                if !x.is_finite() {
                    *x = 0.0;
                    bad = true;
                }
            }
        }
        for x in out.obs[rows.start * obs_dim..rows.end * obs_dim]
            .iter_mut()
            .chain(&mut out.expert[rows.start * act_dim..rows.end * act_dim])
        {
            if !x.is_finite() {
                *x = 0.0;
                bad = true;
            }
        }
        if !out.time[env].is_finite() {
            out.time[env] = 0.0;
        }
        if bad {
            out.diverged[env] = true;
            out.terminated[env] = true;
            out.truncated[env] = false;
        }
    }
}
