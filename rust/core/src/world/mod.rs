//! The batch world: `num_envs × vehicles` in flat contiguous arrays, stepped in one call,
//! in parallel above a size threshold. Each env is stepped start to end by one thread with its
//! own RNG stream, so the result never depends on the batch size or the thread count.

mod phases;
mod snapshot;

pub use snapshot::SavedWorld;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use rayon::prelude::*;

use crate::control::{ControlOutput, ControllerKind, ControllerState, Reference};
use crate::data::{EnvState, Fault, episode_nominal};
use crate::error::{ScenarioError, SimulationError};
use crate::formation::Anchor;
use crate::kernel::dispatch::{Kernel, LaneModels};
use crate::limits;
use crate::metrics::EnvMetrics;
use crate::scenario::Scenario;
use crate::state::{Episode, Status, VehicleState};
use phases::{
    bookkeeping_phase, control_phase, expert_command, guarded, leader_belief, observe,
    observe_expert, observe_state,
};
use rand::RngExt;

/// Below this many vehicle physics steps per call the batch is stepped on the calling thread.
pub const PARALLEL_MIN_WORK: usize = 512;

/// What one follower believes of the formation ([`World::believed_formation`]): the leader's
/// position and inertial velocity, and every follower's slot position (follower f at
/// `slots[f]`, vehicle f + 1), all inertial.
#[derive(Debug, Clone, PartialEq)]
pub struct BelievedFormation {
    pub leader_position: [f64; 3],
    pub leader_velocity: [f64; 3],
    pub slots: Vec<[f64; 3]>,
}

/// A batch of independent envs sharing one scenario.
#[derive(Debug)]
pub struct World {
    scenario: Scenario,
    num_envs: usize,
    vehicles: Vec<VehicleState>,
    envs: Vec<EnvState>,
    pool: Option<Arc<rayon::ThreadPool>>,
    /// The process that built `pool`: a child forked after the pool ran has none of its threads
    /// and builds its own (see [`fork_safe_pool`]).
    pool_pid: u32,
    threads: Option<usize>,
    is_reset: bool,
    /// The physics path (resolved: never `Auto`) and the lane parameters it uses.
    kernel: Kernel,
    lanes: Arc<LaneModels>,
}

/// Envs per block of the lane kernel: a block is stepped by one thread, its vehicles in lanes.
pub const BLOCK_ENVS: usize = 32;

impl World {
    /// A world of `num_envs` envs. `threads`: a private pool of that many threads, or the
    /// global rayon pool when `None`. The world must be `reset` before it is stepped.
    pub fn new(
        scenario: Scenario,
        num_envs: usize,
        threads: Option<usize>,
    ) -> Result<Self, SimulationError> {
        if num_envs == 0 {
            return Err(SimulationError::Invalid("num_envs must be ≥ 1".into()));
        }
        let n = scenario.num_vehicles();
        let slots = num_envs
            .checked_mul(n)
            .filter(|&s| s <= limits::MAX_VEHICLE_SLOTS);
        let Some(slots) = slots else {
            return Err(SimulationError::Invalid(format!(
                "num_envs = {num_envs} × {n} vehicles is more than the limit of {} vehicle \
                 slots per world (shoal.limits.MAX_VEHICLE_SLOTS)",
                limits::MAX_VEHICLE_SLOTS
            )));
        };
        let work = slots.saturating_mul(scenario.substeps);
        if work > limits::MAX_STEP_WORK {
            return Err(SimulationError::Invalid(format!(
                "num_envs = {num_envs} × {n} vehicles × {} substeps is {work} vehicle physics \
                 steps per call, more than the limit of {} (shoal.limits.MAX_STEP_WORK): use \
                 fewer envs or a larger physics_dt",
                scenario.substeps,
                limits::MAX_STEP_WORK
            )));
        }
        // Rust aborts when an allocation fails; probe the world's whole size first, so a world
        // the system cannot hold is a MemoryError. (A system that runs out of memory later,
        // mid-run, still aborts the process.)
        let probe = slots.saturating_mul(limits::BYTES_PER_SLOT);
        let mut reserve: Vec<u8> = Vec::new();
        reserve.try_reserve_exact(probe).map_err(|_| {
            SimulationError::Memory(format!(
                "a world of {num_envs} envs × {n} vehicles (about {} MB)",
                probe >> 20
            ))
        })?;
        drop(reserve);
        if threads.is_some_and(|t| t > limits::MAX_THREADS) {
            return Err(SimulationError::Invalid(format!(
                "threads = {} is more than the limit of {}",
                threads.unwrap_or(0),
                limits::MAX_THREADS
            )));
        }
        let mut vehicles = Vec::new();
        vehicles
            .try_reserve_exact(slots)
            .map_err(|_| SimulationError::Memory(format!("{slots} vehicle states")))?;
        vehicles.resize(slots, VehicleState::default());
        let mut envs = Vec::new();
        envs.try_reserve_exact(num_envs)
            .map_err(|_| SimulationError::Memory(format!("{num_envs} env states")))?;
        let pool = match threads {
            None => None,
            Some(0) => return Err(SimulationError::Invalid("threads must be ≥ 1".into())),
            Some(n) => Some(Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| SimulationError::Invalid(format!("thread pool: {e}")))?,
            )),
        };
        let lanes = Arc::new(LaneModels::new(&scenario));
        let mut world = Self {
            vehicles,
            envs,
            scenario,
            num_envs,
            pool,
            pool_pid: std::process::id(),
            threads,
            is_reset: false,
            kernel: Kernel::Auto.resolve(),
            lanes,
        };
        for e in 0..num_envs {
            let env = world.fresh_env(e as u64, e);
            world.envs.push(env);
        }
        Ok(world)
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The physics path in use.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Choose the physics path (`Auto`: the best this CPU has). Every lane path gives the same
    /// bits; `Reference` is the scalar specification.
    pub fn set_kernel(&mut self, kernel: Kernel) -> Result<(), SimulationError> {
        if !kernel.available() {
            return Err(SimulationError::Invalid(format!(
                "kernel {:?}: this CPU does not have the instructions",
                kernel.name()
            )));
        }
        self.kernel = kernel.resolve();
        Ok(())
    }
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }
    pub fn num_vehicles(&self) -> usize {
        self.scenario.num_vehicles()
    }
    pub fn action_dim(&self) -> usize {
        self.scenario.actuator.action_dim()
    }
    pub fn threads(&self) -> Option<usize> {
        self.threads
    }
    pub fn is_reset(&self) -> bool {
        self.is_reset
    }
    /// All vehicle states, env-major: index `env * num_vehicles + vehicle`.
    pub fn vehicles(&self) -> &[VehicleState] {
        &self.vehicles
    }
    pub fn envs(&self) -> &[EnvState] {
        &self.envs
    }
    /// Simulation time of env `e` (s).
    pub fn time(&self, e: usize) -> f64 {
        self.envs[e].step as f64 * self.scenario.physics_dt()
    }

    /// Build env `e`'s initial state from `seed` and write its vehicles' initial states.
    fn fresh_env(&mut self, seed: u64, e: usize) -> EnvState {
        let sc = &self.scenario;
        let n = sc.num_vehicles();
        let mut rng = crate::rng::stream(seed, crate::rng::Purpose::Plant);
        let mut disturbance = Vec::new();
        if let Some(d) = &sc.disturbance {
            for _ in 0..n {
                d.draw(&mut rng, &mut disturbance);
            }
        }
        let flow_state = sc.flow.gm_initial(&mut rng);
        let mut episode = Episode::default();
        let mut offsets = vec![[0.0; 3]; n];
        let mut headings = vec![0.0; n];
        if let Some(r) = &sc.config.randomize {
            let mut uniform = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
            if let Some([lo, hi]) = r.flow_speed {
                episode.flow_scale = uniform(lo, hi);
            }
            if let Some([lo, hi]) = r.disturbance {
                let s = uniform(lo, hi);
                for (k, x) in disturbance.iter_mut().enumerate() {
                    if k % 3 == 0 {
                        *x *= s; // amplitudes
                    }
                }
            }
            if let Some([lo, hi]) = r.model_error {
                episode.model_error = Some(uniform(lo, hi));
            }
            let p = r.path_shift;
            episode.path_shift = [uniform(-p, p), uniform(-p, p)];
            for off in offsets.iter_mut().skip(1) {
                let o = r.start_offset;
                *off = [uniform(-o, o), uniform(-o, o), uniform(-o, o)];
            }
            // Draws of the ocean tier's randomisation, after the others (so they shift none).
            if let Some(pe) = &r.parameter_error {
                let b = [pe.mass, pe.added_mass, pe.damping, pe.buoyancy];
                episode.parameter_errors = (0..n)
                    .map(|_| std::array::from_fn(|k| uniform(-b[k], b[k])))
                    .collect();
            }
            if let Some([lo, hi]) = r.start_distance {
                for off in offsets.iter_mut().skip(1) {
                    // A distance in [lo, hi], an azimuth anywhere, an elevation within ±30°.
                    let d = uniform(lo, hi);
                    let az = uniform(-std::f64::consts::PI, std::f64::consts::PI);
                    let el = uniform(-std::f64::consts::FRAC_PI_6, std::f64::consts::FRAC_PI_6);
                    off[0] += d * el.cos() * az.cos();
                    off[1] += d * el.cos() * az.sin();
                    off[2] += d * el.sin();
                }
            }
            if r.start_heading > 0.0 {
                let h = r.start_heading;
                for head in headings.iter_mut().skip(1) {
                    *head = uniform(-h, h);
                }
            }
        }
        let (lo, hi) = (sc.config.workspace.min, sc.config.workspace.max);
        for (i, spec) in sc.config.vehicles.iter().enumerate() {
            let mut eta = [0.0; 6];
            for k in 0..3 {
                let shift = if k < 2 { episode.path_shift[k] } else { 0.0 };
                eta[k] = (spec.position[k] + shift + offsets[i][k]).clamp(lo[k], hi[k]);
            }
            eta[3..].copy_from_slice(&spec.attitude);
            eta[5] = crate::control::guidance::wrap(eta[5] + headings[i]);
            self.vehicles[e * n + i] = VehicleState {
                eta,
                nu: spec.body_velocity,
                thrust: [0.0; 3],
                tau: [0.0; 6],
                fins: [0.0; 4],
            };
        }
        let na = sc.actuator.action_dim();
        let mut sensor_rng = crate::rng::stream(seed, crate::rng::Purpose::Sensors);
        let mpc = &sc.config.controller.mpc;
        let forecast_error = (0..n)
            .map(|_| {
                if mpc.forecast_gain_error > 0.0 || mpc.forecast_time_error > 0.0 {
                    let z = crate::rng::normal3(&mut sensor_rng);
                    [
                        mpc.forecast_gain_error * z[0],
                        mpc.forecast_time_error * z[1],
                    ]
                } else {
                    [0.0; 2]
                }
            })
            .collect();
        let nav = match &sc.config.navigation {
            Some(c) => self.vehicles[e * n..(e + 1) * n]
                .iter()
                .map(|v| c.start([v.eta[0], v.eta[1], v.eta[2]], &mut sensor_rng))
                .collect(),
            None => Vec::new(),
        };
        let acoustic = if let Some(a) = &sc.config.acoustic {
            // The followers start knowing the leader's planned start (the mission plan).
            let start = phases::leader_frame(&self.vehicles[e * n], 0.0, true);
            vec![crate::acoustic::AcousticLink::new(start, a); n - 1]
        } else {
            Vec::new()
        };
        let mut env = EnvState {
            acoustic,
            nav,
            sensed_step: None,
            true_refs: Vec::new(),
            forecast_error,
            seed,
            step: 0,
            status: Status::Running,
            failed_vehicle: None,
            rng,
            sensor_rng,
            measured: vec![VehicleState::default(); n],
            leader_log: VecDeque::new(),
            flow_state,
            disturbance,
            ctrl: vec![ControllerState::default(); n],
            shadow: vec![ControllerState::default(); n],
            shadow_next: vec![ControllerState::default(); n],
            expert: vec![0.0; n * na],
            refs: vec![Reference::default(); n],
            previous: vec![0.0; n * na],
            metrics: EnvMetrics::new(sc.offsets.len()),
            nominal: episode_nominal(sc, &episode),
            episode,
            diag: vec![ControlOutput::default(); n],
            expert_diag: vec![ControlOutput::default(); n],
            expert_fresh: vec![false; n],
            mpc_micros: VecDeque::new(),
            scratch: vec![VehicleState::default(); n],
            commands: vec![0.0; n * na],
            dist_series: Vec::new(),
            fault: None,
        };
        observe(sc, &mut env, &self.vehicles[e * n..(e + 1) * n]);
        env
    }

    /// Reset every env; env `e` gets `seeds[e]`.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<(), SimulationError> {
        if seeds.len() != self.num_envs {
            return Err(SimulationError::Invalid(format!(
                "reset: expected {} seeds (one per env), got {}",
                self.num_envs,
                seeds.len()
            )));
        }
        for (e, &s) in seeds.iter().enumerate() {
            self.envs[e] = self.fresh_env(s, e);
        }
        self.is_reset = true;
        Ok(())
    }

    /// Reset env `e` alone with `seed` (the others are untouched).
    pub fn reset_env(&mut self, e: usize, seed: u64) -> Result<(), SimulationError> {
        if e >= self.num_envs {
            return Err(SimulationError::EnvIndex {
                index: e,
                num_envs: self.num_envs,
            });
        }
        if !self.is_reset {
            return Err(SimulationError::NotReset("reset_envs"));
        }
        self.envs[e] = self.fresh_env(seed, e);
        Ok(())
    }

    /// Overwrite one vehicle's pose and velocity (tests, custom starts).
    pub fn set_vehicle_state(
        &mut self,
        e: usize,
        v: usize,
        eta: [f64; 6],
        nu: [f64; 6],
    ) -> Result<(), SimulationError> {
        if e >= self.num_envs || v >= self.num_vehicles() {
            return Err(SimulationError::Invalid(format!(
                "no vehicle ({e}, {v}) in a world of {} envs × {} vehicles",
                self.num_envs,
                self.num_vehicles()
            )));
        }
        if eta[..3]
            .iter()
            .any(|x| !limits::within(*x, 10.0 * limits::MAX_MAGNITUDE))
            || eta[3..].iter().any(|x| !limits::within(*x, 1e3))
            || nu[..3]
                .iter()
                .any(|x| !limits::within(*x, limits::MAX_SPEED))
            || nu[3..]
                .iter()
                .any(|x| !limits::within(*x, limits::MAX_RATE))
        {
            return Err(SimulationError::Invalid(format!(
                "state must be finite, positions within ±{:e} m, angles within ±1000 rad, \
                 velocities within ±{} m/s and ±{} rad/s",
                10.0 * limits::MAX_MAGNITUDE,
                limits::MAX_SPEED,
                limits::MAX_RATE
            )));
        }
        if eta[4].abs() >= 89.9f64.to_radians() {
            return Err(SimulationError::Invalid(
                "pitch must be within ±89.9° (Euler angles are singular at ±90°)".into(),
            ));
        }
        let n = self.num_vehicles();
        let before = self.vehicles[e * n..(e + 1) * n].to_vec();
        self.vehicles[e * n + v].eta = eta;
        self.vehicles[e * n + v].nu = nu;
        // What the controllers, the slots and the expert see follows the new state now, so the
        // next step flies from it (the measurement is taken again; the metrics are not).
        let sc = &self.scenario;
        let env = &mut self.envs[e];
        let anchored = sc
            .config
            .formation
            .as_ref()
            .is_some_and(|f| f.anchor == Anchor::LeaderState);
        if anchored {
            env.leader_log.pop_back();
        }
        let t = env.step as f64 * sc.physics_dt();
        observe_state(
            sc,
            env,
            &self.vehicles[e * n..(e + 1) * n],
            t,
            Some(&before),
        );
        Ok(())
    }

    /// Make env `e`'s next step panic in `phase` (tests of the step's guards).
    #[doc(hidden)]
    pub fn inject_fault(&mut self, e: usize, phase: Fault) -> Result<(), SimulationError> {
        if e >= self.num_envs {
            return Err(SimulationError::EnvIndex {
                index: e,
                num_envs: self.num_envs,
            });
        }
        self.envs[e].fault = Some(phase);
        Ok(())
    }

    /// Fly vehicle `v` with `kind` from now on (its controller memory restarts).
    pub fn set_controller(
        &mut self,
        v: usize,
        kind: ControllerKind,
    ) -> Result<(), SimulationError> {
        if v >= self.num_vehicles() {
            return Err(SimulationError::Invalid(format!(
                "vehicle index {v} out of range (num_vehicles = {})",
                self.num_vehicles()
            )));
        }
        let followed = self.scenario.follows_expert(v);
        self.scenario.set_controller(v, kind);
        for env in &mut self.envs {
            env.ctrl[v] = ControllerState::default();
        }
        self.expert_changed(v, followed);
        Ok(())
    }

    /// Ask the expert to follow vehicle `v` (or stop, with `on` false), so that its expert
    /// action can be read. It follows from now: a vehicle it did not follow starts from a
    /// fresh memory, as a controller switched in does; ask before `reset` for an expert that has
    /// flown the whole episode beside the vehicle. The vehicles the adaptive SMC flies are
    /// always followed (it is their controller).
    pub fn follow_expert(&mut self, v: usize, on: bool) -> Result<(), SimulationError> {
        if v >= self.num_vehicles() {
            return Err(SimulationError::Invalid(format!(
                "vehicle index {v} out of range (num_vehicles = {})",
                self.num_vehicles()
            )));
        }
        let followed = self.scenario.follows_expert(v);
        self.scenario.expert[v] = on;
        self.expert_changed(v, followed);
        Ok(())
    }

    /// Whether the expert follows vehicle `v` (its expert action can be read).
    pub fn follows_expert(&self, v: usize) -> bool {
        self.scenario.follows_expert(v)
    }

    /// After vehicle `v`'s controller or the expert's request changed: an expert that starts
    /// following starts from a fresh memory, and its command now is worked out (the vehicle
    /// may fly it from the next step).
    fn expert_changed(&mut self, v: usize, followed: bool) {
        if !self.scenario.follows_expert(v) {
            for env in &mut self.envs {
                env.expert_fresh[v] = false;
            }
            return;
        }
        let sc = &self.scenario;
        for env in &mut self.envs {
            if !followed {
                env.shadow[v] = ControllerState::default();
                env.shadow_next[v] = ControllerState::default();
            }
            if self.is_reset && env.status == Status::Running {
                phases::expert_step(sc, env, v);
            }
        }
    }

    /// The formation as follower `v` (a vehicle index ≥ 1) of env `e` reckons it now, on its
    /// belief of the leader (`None` when the slots ride on the leader's desired path, which
    /// every follower knows exactly).
    pub fn believed_formation(&self, e: usize, v: usize) -> Option<BelievedFormation> {
        let env = &self.envs[e];
        let t = env.step as f64 * self.scenario.physics_dt();
        let ((position, velocity, psi, rate), acc) =
            leader_belief(&self.scenario, env, v.checked_sub(1)?, t)?;
        let slots = self
            .scenario
            .offsets
            .iter()
            .map(|o| crate::formation::slot(o, position, velocity, acc, psi, rate).0)
            .collect();
        Some(BelievedFormation {
            leader_position: position,
            leader_velocity: velocity,
            slots,
        })
    }

    /// The memory of the adaptive SMC that follows vehicle `v` of env `e` (its expert), as
    /// it stands after computing the command for the current state: ∫ε and f̃ include this
    /// step's update.
    pub fn expert_memory(&self, e: usize, v: usize) -> &ControllerState {
        &self.envs[e].shadow_next[v]
    }

    /// The adaptive SMC's command for each vehicle's current state (env-major,
    /// `num_envs × vehicles × action_dim`), available without stepping. An error when the
    /// expert does not follow every vehicle (`follow_expert`).
    pub fn expert_actions(&self) -> Result<Vec<f64>, SimulationError> {
        let (n, na) = (self.num_vehicles(), self.action_dim());
        let mut out = Vec::with_capacity(self.num_envs * n * na);
        for e in 0..self.num_envs {
            for v in 0..n {
                out.extend_from_slice(&self.expert_action(e, v)?[..na]);
            }
        }
        Ok(out)
    }

    /// The adaptive SMC's command for vehicle `v` of env `e` now (the first `action_dim`
    /// values hold it); an error when the expert does not follow the vehicle.
    pub fn expert_action(&self, e: usize, v: usize) -> Result<[f64; 6], SimulationError> {
        let Some(c) = expert_command(&self.scenario, &self.envs[e], v) else {
            return Err(SimulationError::Invalid(format!(
                "the expert does not follow vehicle {v} ({:?}): ask for it before reset \
                 (World(..., expert=True) or follow_expert), or read a vehicle the adaptive \
                 SMC flies",
                self.scenario.config.vehicles[v].name
            )));
        };
        // A frozen env's expert may be undefined: it reads as no command.
        Ok(c.map(|x| if x.is_finite() { x } else { 0.0 }))
    }

    /// Env `e`'s metrics since reset as JSON: per-follower summaries (named `follower_i`,
    /// in vehicle order after the leader), separation, collisions, MPC statistics.
    pub fn metrics_json(&self, e: usize) -> String {
        let env = &self.envs[e];
        let m = &env.metrics;
        let t = self.time(e);
        let dt = self.scenario.control_dt();
        let followers: serde_json::Map<String, serde_json::Value> = m
            .followers
            .iter()
            .enumerate()
            .map(|(f, s)| {
                (
                    self.scenario.config.vehicles[f + 1].name.clone(),
                    serde_json::to_value(s.summary(t, dt)).expect("summary serialises"),
                )
            })
            .collect();
        let mut micros: Vec<f64> = env.mpc_micros.iter().copied().collect();
        micros.sort_by(f64::total_cmp);
        let median = if micros.is_empty() {
            None
        } else {
            Some(micros[micros.len() / 2])
        };
        serde_json::json!({
            "time": t,
            "followers": followers,
            "min_separation": if m.min_separation == f64::MAX { None } else { Some(m.min_separation) },
            "collision_steps": m.collision_steps,
            "mpc_solves": m.mpc_solves,
            "mpc_fallbacks": m.mpc_fallbacks,
            "mpc_constrained": m.mpc_constrained,
            "mpc_median_solve_us": median,
        })
        .to_string()
    }

    /// Water velocity (inertial, m/s) that env `e` sees at `p` and time `t`.
    pub fn flow_velocity(&self, e: usize, p: [f64; 3], t: f64) -> [f64; 3] {
        let s = self.envs[e].episode.flow_scale;
        let v = self.scenario.flow.velocity(p, t, &self.envs[e].flow_state);
        [v[0] * s, v[1] * s, v[2] * s]
    }

    /// Disturbance force (inertial, N) on vehicle `v` of env `e` at time `t`.
    pub fn disturbance_force(&self, e: usize, v: usize, t: f64) -> [f64; 3] {
        match &self.scenario.disturbance {
            None => [0.0; 3],
            Some(d) => {
                let len = 9 * d.components;
                d.force(&self.envs[e].disturbance[v * len..(v + 1) * len], t)
            }
        }
    }

    /// One control step for every env: `actions` is `num_envs × vehicles × action_dim`
    /// (env-major), held for `substeps` physics steps.
    pub fn step(&mut self, actions: &[f64]) -> Result<(), SimulationError> {
        if !self.is_reset {
            return Err(SimulationError::NotReset("step"));
        }
        let n = self.num_vehicles();
        let na = self.action_dim();
        let expected = self.num_envs * n * na;
        if actions.len() != expected {
            return Err(SimulationError::ActionLength {
                expected,
                got: actions.len(),
                per_vehicle: na,
            });
        }
        if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
            return Err(SimulationError::NonFiniteAction {
                env: i / (n * na),
                vehicle: (i / na) % n,
                index: i % na,
                value: actions[i],
            });
        }
        let Self {
            scenario,
            vehicles,
            envs,
            pool,
            pool_pid,
            threads,
            num_envs,
            kernel,
            lanes,
            ..
        } = self;
        let sc: &Scenario = scenario;
        let (kernel, lanes) = (*kernel, &**lanes);
        // Each phase runs under a guard: a panic (a bug) fails only the envs it touched, whose
        // vehicles keep their state from before the step; the rest of the batch steps.
        let block = |envs: &mut [EnvState], vs: &mut [VehicleState], acts: &[f64]| {
            let mut any = false;
            for (e, env) in envs.iter_mut().enumerate() {
                let a = &acts[e * n * na..(e + 1) * n * na];
                any |= guarded(env, |env| control_phase(sc, env, a)).unwrap_or(false);
            }
            if !any {
                return;
            }
            let before = vs.to_vec();
            let physics = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                assert!(
                    !envs.iter().any(|e| e.fault == Some(Fault::Physics)),
                    "injected fault in the physics (test)"
                );
                crate::kernel::dispatch::run(kernel, sc, lanes, envs, vs);
            }));
            if physics.is_err() {
                vs.copy_from_slice(&before);
                for env in envs.iter_mut() {
                    env.fault = None;
                    if env.status == Status::Running {
                        env.status = Status::Failed;
                    }
                }
                return;
            }
            for (e, env) in envs.iter_mut().enumerate() {
                let v = &vs[e * n..(e + 1) * n];
                if guarded(env, |env| bookkeeping_phase(sc, env, v)).is_none() {
                    vs[e * n..(e + 1) * n].copy_from_slice(&before[e * n..(e + 1) * n]);
                }
            }
        };
        let work = *num_envs * n * sc.substeps;
        if *num_envs > BLOCK_ENVS && work >= PARALLEL_MIN_WORK {
            // Resolved before any env is touched: an error here leaves the step undone.
            let pool = fork_safe_pool(pool, pool_pid, *threads)?;
            let mut run = || {
                vehicles
                    .par_chunks_mut(n * BLOCK_ENVS)
                    .zip(envs.par_chunks_mut(BLOCK_ENVS))
                    .zip(actions.par_chunks(n * na * BLOCK_ENVS))
                    .for_each(|((vs, es), acts)| block(es, vs, acts));
            };
            match pool {
                Some(p) => p.install(run),
                None => run(),
            }
        } else {
            for ((vs, es), acts) in vehicles
                .chunks_mut(n * BLOCK_ENVS)
                .zip(envs.chunks_mut(BLOCK_ENVS))
                .zip(actions.chunks(n * na * BLOCK_ENVS))
            {
                block(es, vs, acts);
            }
        }
        Ok(())
    }

    /// Rebuild a world from a scenario and its saved state (checked first).
    pub fn from_saved(
        scenario: Scenario,
        saved: SavedWorld,
        threads: Option<usize>,
    ) -> Result<Self, ScenarioError> {
        snapshot::validate(&saved, &scenario)?;
        let n = scenario.num_vehicles();
        let mut world = Self::new(scenario, saved.num_envs, threads)
            .map_err(|e| ScenarioError::invalid("state", e.to_string()))?;
        world.vehicles = saved.vehicles;
        world.envs = saved.envs;
        world.scenario.expert = saved.expert.unwrap_or_else(|| vec![true; n]);
        let na = world.action_dim();
        for env in &mut world.envs {
            env.scratch = vec![VehicleState::default(); n];
            env.commands = vec![0.0; n * na];
            env.diag = vec![ControlOutput::default(); n];
            env.expert_diag = vec![ControlOutput::default(); n];
            env.expert_fresh = vec![false; n];
            env.nominal = episode_nominal(&world.scenario, &env.episode);
            // Recompute the expert's diagnostics (its committed state is in the snapshot).
            if env.status == Status::Running {
                observe_expert(&world.scenario, env);
            }
        }
        world.is_reset = saved.is_reset;
        Ok(world)
    }
}

/// The process whose global rayon pool a world has stepped in (0: none yet).
static GLOBAL_POOL_PID: AtomicU32 = AtomicU32::new(0);
/// A forked child's stand-in for the global pool, and the process that built it.
static CHILD_POOL: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>> = Mutex::new(None);

/// The pool to step in, safe after `fork`: a forked child inherits a pool's state but none of
/// its threads, so work sent to it would wait forever. A private pool built by another process
/// is rebuilt here (the stale one is leaked: dropping it would signal threads that do not
/// exist, through locks that a parent thread may have held at the fork); the global pool of a
/// parent that used it is replaced by a pool of this process. `None`: the global pool, safe in
/// this process. Which threads step which envs never changes the results.
fn fork_safe_pool(
    pool: &mut Option<Arc<rayon::ThreadPool>>,
    pool_pid: &mut u32,
    threads: Option<usize>,
) -> Result<Option<Arc<rayon::ThreadPool>>, SimulationError> {
    let pid = std::process::id();
    if let Some(p) = pool {
        if *pool_pid != pid {
            let fresh = build_pool(threads)?;
            std::mem::forget(std::mem::replace(p, fresh));
            *pool_pid = pid;
        }
        return Ok(Some(Arc::clone(p)));
    }
    match GLOBAL_POOL_PID.compare_exchange(0, pid, Ordering::AcqRel, Ordering::Acquire) {
        Ok(_) => return Ok(None),
        Err(owner) if owner == pid => return Ok(None),
        Err(_) => {}
    }
    let mut slot = CHILD_POOL.lock().unwrap_or_else(PoisonError::into_inner);
    match slot.as_ref() {
        Some((owner, p)) if *owner == pid => Ok(Some(Arc::clone(p))),
        _ => {
            let fresh = build_pool(None)?;
            if let Some(stale) = slot.replace((pid, Arc::clone(&fresh))) {
                std::mem::forget(stale);
            }
            Ok(Some(fresh))
        }
    }
}

/// A pool of `threads` threads (rayon's default count when `None`).
fn build_pool(threads: Option<usize>) -> Result<Arc<rayon::ThreadPool>, SimulationError> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        builder = builder.num_threads(n);
    }
    builder
        .build()
        .map(Arc::new)
        .map_err(|e| SimulationError::Invalid(format!("thread pool: {e}")))
}

impl Drop for World {
    /// A private pool built by another process (this one is a forked child) is leaked, not
    /// dropped: see [`fork_safe_pool`].
    fn drop(&mut self) {
        if self.pool_pid != std::process::id() {
            if let Some(p) = self.pool.take() {
                std::mem::forget(p);
            }
        }
    }
}
