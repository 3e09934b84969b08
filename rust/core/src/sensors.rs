//! What the controllers see: each vehicle's navigation solution, the true state plus seeded
//! white noise drawn once per control step (`[sensors]`), and the leader's broadcast pose as
//! the followers receive it, late and noisy (`[formation]` `comm_*`).

use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::limits::check_std;
use crate::rng::normal3;
use crate::state::VehicleState;

/// The `[sensors]` section: standard deviations of the navigation noise, per axis.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Position (m, inertial x y z).
    #[serde(default)]
    pub position_noise: f64,
    /// Euler angles (rad).
    #[serde(default)]
    pub attitude_noise: f64,
    /// Body linear velocity u v w (m/s).
    #[serde(default)]
    pub velocity_noise: f64,
    /// Body angular rates p q r (rad/s).
    #[serde(default)]
    pub angular_rate_noise: f64,
}

impl SensorConfig {
    pub fn validate(&self) -> Result<(), ScenarioError> {
        check_std("sensors.position_noise", self.position_noise, 100.0)?;
        check_std("sensors.attitude_noise", self.attitude_noise, 1.0)?;
        check_std("sensors.velocity_noise", self.velocity_noise, 10.0)?;
        check_std("sensors.angular_rate_noise", self.angular_rate_noise, 10.0)
    }

    /// True when every noise level is zero (the measurement is the true state).
    pub fn is_exact(&self) -> bool {
        *self == Self::default()
    }

    /// The navigation solution of every vehicle: `truth` plus noise from `rng` (the draws per
    /// vehicle: position, attitude, linear velocity, angular rate, three normals each).
    pub fn measure(&self, truth: &[VehicleState], rng: &mut Pcg64, out: &mut [VehicleState]) {
        out.copy_from_slice(truth);
        if self.is_exact() {
            return;
        }
        for m in out.iter_mut() {
            let sd = [
                self.position_noise,
                self.attitude_noise,
                self.velocity_noise,
                self.angular_rate_noise,
            ];
            for (block, s) in sd.iter().enumerate() {
                let n = normal3(rng);
                let x = if block < 2 {
                    &mut m.eta[3 * block..3 * block + 3]
                } else {
                    &mut m.nu[3 * (block - 2)..3 * (block - 2) + 3]
                };
                for k in 0..3 {
                    x[k] += s * n[k];
                }
            }
        }
    }
}
