//! The analytic controllers behind one [`Controller`] trait: the paper's adaptive
//! super-twisting SMC ([`smc::AdaptiveSmc`]), the MPC shell over it ([`mpc::MpcShell`]), the
//! traditional first-order SMC baseline ([`smc::TraditionalSmc`]) and a PID baseline
//! ([`pid::Pid`]). All act in the scenario's action space (a body wrench, or the three thrusters
//! through a guidance rule), so their commands and a learned policy's are comparable.
//!
//! The control law is written out in docs/control.md.

pub mod gains;
pub mod guidance;
pub mod mpc;
pub mod pid;
pub mod set;
pub mod smc;

use serde::{Deserialize, Serialize};

use crate::actuation::Actuator;
use crate::vehicle::VehicleModel;

pub use gains::{
    ControllerConfig, CurrentSource, Forecasting, GuidanceConfig, MpcConfig, PidGains, SmcGains,
    TraditionalGains,
};

/// Which controller flies a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    AdaptiveSmc,
    AdaptiveSmcMpc,
    TraditionalSmc,
    Pid,
    /// Commands come from outside (`World::step`'s actions): a learned policy.
    External,
}

impl ControllerKind {
    /// Every kind: the analytic controllers in the paper's order, then `External`.
    pub const ALL: [Self; 5] = [
        Self::AdaptiveSmc,
        Self::AdaptiveSmcMpc,
        Self::TraditionalSmc,
        Self::Pid,
        Self::External,
    ];

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::AdaptiveSmc => "adaptive_smc",
            Self::AdaptiveSmcMpc => "adaptive_smc_mpc",
            Self::TraditionalSmc => "traditional_smc",
            Self::Pid => "pid",
            Self::External => "external",
        }
    }
}

/// Desired motion of one vehicle in inertial generalised coordinates η = [x y z φ θ ψ].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    pub eta: [f64; 6],
    pub eta_dot: [f64; 6],
    pub eta_ddot: [f64; 6],
}

/// What a controller sees at one control step.
#[derive(Debug)]
pub struct ControlInput<'a> {
    /// The controller's nominal model (differs from the plant by the scenario's model error).
    pub model: &'a VehicleModel,
    pub actuator: &'a Actuator,
    pub eta: &'a [f64; 6],
    pub nu: &'a [f64; 6],
    pub reference: &'a Reference,
    /// Control step (s).
    pub dt: f64,
    /// The command applied over the previous control step (action space).
    pub previous: &'a [f64],
    /// What the vehicle knows of the water ahead (the MPC's flow forecast); `None` when the
    /// caller gives none (still water is assumed then).
    pub forecast: Option<Forecast<'a>>,
    /// The water velocity (inertial) the vehicle measures where it is now (a DVL's bottom
    /// track against its water track), for guidance that flies through the water
    /// (`[controller.guidance] current = "measured"`); `None` when not measured.
    pub current: Option<[f64; 3]>,
}

/// A flow forecast: the scenario's current field as the env will have it, with this vehicle's
/// forecast error (a gain and a timing error drawn at reset).
#[derive(Debug, Clone, Copy)]
pub struct Forecast<'a> {
    pub flow: &'a crate::flow::Flow,
    /// Time now (s).
    pub time: f64,
    /// The env's flow state (`EnvState::flow_state`: the Gauss–Markov current or a gridded
    /// field's window), held over the horizon.
    pub flow_state: crate::flow::FlowState,
    /// Velocity scale: the episode's flow scale times (1 + gain error).
    pub scale: f64,
    /// Timing error (s): the forecast is the field at t + this.
    pub time_error: f64,
}

impl Forecast<'_> {
    /// Forecast water velocity (inertial) at position `p`, `ahead` seconds from now.
    pub fn velocity(&self, p: [f64; 3], ahead: f64) -> [f64; 3] {
        let v = self
            .flow
            .velocity(p, self.time + ahead + self.time_error, &self.flow_state);
        [v[0] * self.scale, v[1] * self.scale, v[2] * self.scale]
    }
}

/// Controller memory for one vehicle (serialisable, so worlds pickle).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ControllerState {
    /// ∫ε dt per DOF (clamped: anti-windup).
    pub integral: [f64; 6],
    /// Adaptive estimate f̃_est per DOF (eq. 21).
    pub f_est: [f64; 6],
    /// The MPC's estimate of the force its nominal model and forecast miss (body wrench),
    /// and the state it last saw (for the next step's one-step prediction error).
    #[serde(default)]
    pub mpc_residual: [f64; 6],
    #[serde(default)]
    pub mpc_last: Option<([f64; 6], [f64; 6])>,
    /// ∫ depth error dt of the torpedo guidance's depth-through-pitch loop.
    #[serde(default)]
    pub depth_integral: f64,
    /// The propeller-and-fins guidance's low-passed angle (rad) between the heading and the
    /// velocity: over ground (the crab angle) or through the water (the sideslip).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub crab: f64,
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// What a controller did at one step, for figures and metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControlOutput {
    /// The command in the action space (first `action_dim` entries used).
    pub command: [f64; 6],
    /// Sliding variable σ per DOF.
    pub sigma: [f64; 6],
    /// Super-twisting term u1 per DOF (generalised force).
    pub u1: [f64; 6],
    /// Adaptive / switching term u2 per DOF (generalised force).
    pub u2: [f64; 6],
    /// Whether an MPC solve was attempted, succeeded, and how long it took (µs).
    pub mpc_attempted: bool,
    pub mpc_solved: bool,
    /// Whether a bound was active at the unconstrained optimum, so the constrained QP was
    /// solved (clarabel) instead of the condensed dense solve.
    pub mpc_constrained: bool,
    pub mpc_micros: f64,
}

/// One controller law.
pub trait Controller: std::fmt::Debug + Send + Sync {
    /// The command for the current state; updates the controller's memory.
    fn command(&self, input: &ControlInput<'_>, state: &mut ControllerState) -> ControlOutput;
}

#[cfg(test)]
mod tests {
    use super::guidance::{allocate, wrap};
    use super::*;
    use crate::scenario::Scenario;

    #[test]
    fn force_allocation_round_trips_through_the_translational_rows() {
        let sc = Scenario::load("paper").unwrap();
        let a = &sc.actuator;
        let Actuator::Thrusters { max, .. } = a else {
            panic!("the paper preset flies thrusters")
        };
        let mut r = 0.37f64;
        let mut inside = 0;
        for _ in 0..2000 {
            r = (r * 9.13 + 0.21).fract();
            let s = (r * 7.7).fract();
            let z = (r * 3.3).fract();
            let force = [120.0 * (r - 0.5), 120.0 * (s - 0.5), 120.0 * (z - 0.5)];
            let tau = [force[0], force[1], force[2], 0.3, -0.2, 0.1];
            let u = allocate(a, &tau);
            assert!(u[..3].iter().all(|x| x.abs() <= max + 1e-12), "{u:?}");
            let w = a.thrust_to_wrench(&[u[0], u[1], u[2]]);
            let fits = u[..3].iter().all(|x| x.abs() < max - 1e-9);
            if fits {
                // Inside the limits the commanded body force comes out exactly.
                for k in 0..3 {
                    assert!((w[k] - force[k]).abs() < 1e-9, "{force:?} -> {w:?}");
                }
                inside += 1;
            } else {
                // Saturated: the horizontal force keeps its direction.
                let cross = w[0] * force[1] - w[1] * force[0];
                assert!(cross.abs() < 1e-9 * (1.0 + force[0].hypot(force[1]).powi(2)));
                assert!(w[0] * force[0] + w[1] * force[1] >= 0.0);
            }
            // Roll is never actuated; yaw and pitch are what the allocation produces.
            assert_eq!(w[3], 0.0);
        }
        assert!(inside > 300, "{inside}");
    }

    #[test]
    fn wrap_is_in_range() {
        for k in -100..100 {
            let a = f64::from(k) * 0.37;
            let w = wrap(a);
            assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }
}
