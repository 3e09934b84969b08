//! The per-env mutable data (MuJoCo's `mjData` to the scenario's `mjModel`): clocks, RNG
//! streams, the flow's and the disturbance's state, controller memories, references, metrics.
//! Everything here changes during an episode; the compiled [`Scenario`] does not.

use std::collections::VecDeque;

use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use crate::control::{ControlOutput, ControllerState, Reference};
use crate::formation::Broadcast;
use crate::metrics::EnvMetrics;
use crate::scenario::Scenario;
use crate::state::{Episode, Status, VehicleState};
use crate::vehicle::VehicleModel;

/// Nominal models of a scenario's vehicles for a given model error.
pub(crate) fn nominal_models(sc: &Scenario, error: f64) -> Vec<VehicleModel> {
    let mut cfg = sc.config.controller.clone();
    cfg.model_error = error;
    sc.models
        .iter()
        .map(|m| VehicleModel::new(cfg.nominal_params(&m.params), "nominal").expect("valid"))
        .collect()
}

/// Nominal models of a scenario's vehicles with per-vehicle errors in [mass, added mass,
/// damping, buoyancy] (`[randomize] parameter_error`).
pub(crate) fn nominal_models_per_parameter(
    sc: &Scenario,
    errors: &[[f64; 4]],
) -> Vec<VehicleModel> {
    sc.models
        .iter()
        .zip(errors)
        .map(|(m, e)| {
            VehicleModel::new(
                crate::control::gains::nominal_params_per_parameter(&m.params, *e),
                "nominal",
            )
            .expect("valid")
        })
        .collect()
}

/// The nominal models an episode's randomisation asks for (`None`: the scenario's own).
pub(crate) fn episode_nominal(sc: &Scenario, episode: &Episode) -> Option<Vec<VehicleModel>> {
    if episode.parameter_errors.is_empty() {
        episode.model_error.map(|err| nominal_models(sc, err))
    } else {
        Some(nominal_models_per_parameter(sc, &episode.parameter_errors))
    }
}

/// Per-env bookkeeping: clock, RNG stream, flow and disturbance state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EnvState {
    pub seed: u64,
    /// Physics steps taken since reset.
    pub step: u64,
    pub status: Status,
    /// Which vehicle failed, when `status` is not `Running`.
    pub failed_vehicle: Option<usize>,
    pub(crate) rng: Pcg64,
    /// Sensor and communication noise stream.
    pub(crate) sensor_rng: Pcg64,
    /// Each vehicle's navigation solution this control step: what its controllers and a
    /// learned policy see (the true state plus `[sensors]` noise).
    pub measured: Vec<VehicleState>,
    /// The leader's broadcasts, oldest first, as long as the communication delay (one entry
    /// without a delay): what the followers' slots are built from with `anchor = "leader_state"`.
    pub leader_log: VecDeque<Broadcast>,
    /// Each follower's acoustic link to the leader (with `anchor = "acoustic"`; else empty).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub acoustic: Vec<crate::acoustic::AcousticLink>,
    /// Each vehicle's navigation filter (with `[navigation]`; else empty).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nav: Vec<crate::navigation::NavState>,
    /// The physics step at which the navigation and the acoustic link last advanced (a second
    /// observation at the same time, after `set_vehicle_state`, does not advance them again).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensed_step: Option<u64>,
    /// Each vehicle's true reference (its slot on the leader as it really is), when it differs
    /// from `refs`, what the vehicle believes (an anchor on the leader's state): the metrics,
    /// rewards and `references()` use it. Empty when the two agree (`anchor = "leader_path"`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub true_refs: Vec<Reference>,
    /// The flow's state: the Gauss–Markov current (inertial, m/s), or a gridded field's
    /// window ([`crate::flow::FlowState`]). Saved as `gm` (its name when only the Gauss–Markov
    /// current had a state), so saved states and pickles read as before.
    #[serde(rename = "gm", with = "crate::flow::flow_state_serde")]
    pub flow_state: crate::flow::FlowState,
    /// Disturbance series of every vehicle (amplitude, angular frequency, phase triples).
    pub(crate) disturbance: Vec<f64>,
    /// Memory of each vehicle's own controller (unused for external and adaptive-SMC ones).
    pub ctrl: Vec<ControllerState>,
    /// Memory of the adaptive SMC that follows every vehicle (its expert), committed.
    pub shadow: Vec<ControllerState>,
    pub(crate) shadow_next: Vec<ControllerState>,
    /// The adaptive SMC's command for the current state, per vehicle (V × action_dim).
    pub expert: Vec<f64>,
    /// Each vehicle's reference now.
    pub refs: Vec<Reference>,
    /// The command applied over the last control step (V × action_dim).
    pub previous: Vec<f64>,
    pub metrics: EnvMetrics,
    /// This episode's randomisation (identity without a `[randomize]` section).
    pub episode: Episode,
    /// Each vehicle's MPC forecast error: (gain error, timing error in s), drawn at reset.
    pub forecast_error: Vec<[f64; 2]>,
    /// Nominal models for a randomised model error (rebuilt, not pickled).
    #[serde(skip)]
    pub(crate) nominal: Option<Vec<VehicleModel>>,
    /// Controller outputs of the last control step, per vehicle (not pickled).
    #[serde(skip)]
    pub diag: Vec<ControlOutput>,
    #[serde(skip)]
    pub(crate) expert_diag: Vec<ControlOutput>,
    /// Whether `expert[v]` holds vehicle v's expert command now (else it is computed on read).
    #[serde(skip)]
    pub(crate) expert_fresh: Vec<bool>,
    /// The latest MPC solve times (µs), at most `limits::MPC_TIMING_WINDOW` (not pickled).
    #[serde(skip)]
    pub mpc_micros: VecDeque<f64>,
    #[serde(skip)]
    pub(crate) scratch: Vec<VehicleState>,
    #[serde(skip)]
    pub(crate) commands: Vec<f64>,
    /// The disturbance of every vehicle at the half physics steps of the current control step
    /// (vehicle × (2 substeps + 1) × 3), by the recurrence of `DisturbanceConfig::series`.
    #[serde(skip)]
    pub(crate) dist_series: Vec<f64>,
    /// A fault to inject at the next step (tests of the step's guards).
    #[serde(skip)]
    pub(crate) fault: Option<Fault>,
}

impl EnvState {
    /// Each vehicle's true reference (see `true_refs`).
    pub fn true_references(&self) -> &[Reference] {
        if self.true_refs.is_empty() {
            &self.refs
        } else {
            &self.true_refs
        }
    }

    /// Advance the Gauss–Markov current by one physics step (from the plant stream).
    pub(crate) fn advance_current(&mut self, flow: &crate::flow::Flow, dt: f64) {
        flow.gm_advance(&mut self.flow_state, dt, &mut self.rng);
    }
}

/// A fault injected into an env's next step, to test the step's guards.
#[doc(hidden)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// A panic while computing the commands.
    Control,
    /// A panic in the physics of the env's block.
    Physics,
    /// A panic in the bookkeeping after the physics.
    Bookkeeping,
}
