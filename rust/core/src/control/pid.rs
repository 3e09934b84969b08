//! PID baseline: per DOF on the tracking error, restoring forces fed forward, no other model.

use super::gains::{GuidanceConfig, PidGains};
use super::guidance::surface;
use super::{ControlInput, ControlOutput, Controller, ControllerState};

#[derive(Debug, Clone)]
pub struct Pid {
    pub gains: PidGains,
    pub guidance: GuidanceConfig,
    pub integral_limit: [f64; 6],
}

impl Pid {
    pub fn new(gains: PidGains, guidance: GuidanceConfig, integral_limit: [f64; 6]) -> Self {
        Self {
            gains,
            guidance,
            integral_limit,
        }
    }
}

impl Controller for Pid {
    fn command(&self, input: &ControlInput<'_>, state: &mut ControllerState) -> ControlOutput {
        let s = surface(input, &self.guidance, state, &self.integral_limit);
        let g = &self.gains;
        let mut f = [0.0; 6];
        for i in 0..6 {
            if s.active[i] {
                f[i] = -(g.kp[i] * s.eps[i] + g.ki[i] * s.integral[i] + g.kd[i] * s.eps_dot[i]);
            }
        }
        let corr = s.wrench(&f);
        let restoring = input.model.restoring(&s.att);
        let mut tau = [0.0; 6];
        for i in 0..6 {
            tau[i] = restoring[i] + corr[i];
        }
        ControlOutput {
            command: super::guidance::allocate_input(input, &tau),
            sigma: s.eps,
            u2: f,
            ..ControlOutput::default()
        }
    }
}
