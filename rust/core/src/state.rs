//! The plain state types every floor above shares: a vehicle's state, an env's health, an
//! episode's randomised parameters. No behaviour lives here.

use serde::{Deserialize, Serialize};

/// The state of one vehicle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct VehicleState {
    /// Pose η = [x y z φ θ ψ].
    pub eta: [f64; 6],
    /// Body velocity over ground ν = [u v w p q r].
    pub nu: [f64; 6],
    /// Thrust of each thruster (N), three-thruster mode.
    pub thrust: [f64; 3],
    /// Control wrench applied during the last physics step (after saturation / thrusters).
    pub tau: [f64; 6],
    /// Deflection of each tail fin (rad), propeller-and-fins mode.
    #[serde(default, skip_serializing_if = "all_zero")]
    pub fins: [f64; 4],
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn all_zero(x: &[f64; 4]) -> bool {
    x.iter().all(|v| *v == 0.0)
}

/// Health of an env. Anything but `Running` freezes the env until it is reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[repr(u8)]
pub enum Status {
    #[default]
    Running = 0,
    /// A state component would have become NaN, infinite or beyond ±1e7 (diverged).
    NonFinite = 1,
    /// Pitch reached the Euler-angle singularity (|θ| within 0.1° of 90°).
    PitchSingularity = 2,
    /// An internal error (a bug) while stepping this env: its vehicles hold their state from
    /// before the step; the other envs stepped normally (docs/robustness.md).
    Failed = 3,
    /// The next step would fly past the last record of the env's gridded current (`[flow]
    /// beyond = "error"`, the default): the env stops before it; its state is the last one
    /// inside the data.
    BeyondData = 4,
    /// A vehicle is nearest a land node of the env's gridded current (`[flow] land = "zero"` or
    /// `"free_slip"`): the env stops after the step that took it there.
    Aground = 5,
}

/// The randomised parameters of one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub flow_scale: f64,
    pub path_shift: [f64; 2],
    /// The controllers' model error, when randomised.
    pub model_error: Option<f64>,
    /// Per vehicle, the controllers' relative errors in [mass, added mass, damping, buoyancy]
    /// (`[randomize] parameter_error`; empty without it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parameter_errors: Vec<[f64; 4]>,
}

impl Default for Episode {
    fn default() -> Self {
        Self {
            flow_scale: 1.0,
            path_shift: [0.0; 2],
            model_error: None,
            parameter_errors: Vec::new(),
        }
    }
}
