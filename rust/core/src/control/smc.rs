//! Sliding-mode laws: the paper's adaptive super-twisting SMC (eq. 11–21) and the traditional
//! first-order SMC it is compared with (Fig. 12).

use super::gains::{GuidanceConfig, SmcGains, TraditionalGains};
use super::guidance::{Surface, allocate, surface};
use super::{ControlInput, ControlOutput, Controller, ControllerState};

/// u1 of eq. 12: −λ |σ|^ρ sign σ, with |σ| saturated at σ₀.
pub fn super_twisting(lambda: f64, sigma: f64, rho: f64, sigma0: f64) -> f64 {
    -lambda * sigma.abs().min(sigma0).powf(rho) * sigma.signum() * f64::from(u8::from(sigma != 0.0))
}

/// One step of the adaptive law: d/dt f̃ = −Γσ (eq. 21) plus the super-twisting integral
/// −W sign σ (eq. 13, W normalised by the bound f_max), bounded as eq. 13 bounds u2: beyond
/// f_max the estimate decays, d/dt f̃ = −f̃.
pub fn adapt(f_est: f64, sigma: f64, gamma: f64, w: f64, f_max: f64, dt: f64) -> f64 {
    if f_est.abs() > f_max {
        f_est - f_est * dt.min(1.0)
    } else {
        let sign = if sigma == 0.0 { 0.0 } else { sigma.signum() };
        f_est - (gamma * sigma + w * f_max * sign) * dt
    }
}

/// The adaptive super-twisting SMC: τ = τ_eq + Jᵀ(u1 + u2), u1 from eq. 12, u2 = f̃ − Kσ
/// (eq. 20, the Ĉ_e σ term folded into K), τ_eq the nominal-model equivalent control (eq. 19).
#[derive(Debug, Clone)]
pub struct AdaptiveSmc {
    pub gains: SmcGains,
    pub guidance: GuidanceConfig,
}

/// The pieces of an adaptive SMC step the MPC shell reuses.
#[derive(Debug, Clone)]
pub struct SmcStep {
    pub out: ControlOutput,
    pub surface: Surface,
    /// τ_eq + Jᵀ f̃: the wrench the law believes holds σ̇ = 0.
    pub feed_forward: [f64; 6],
    /// Jᵀ f̃ alone: minus the law's estimate of the unmodelled force on the vehicle.
    pub adaptive: [f64; 6],
}

impl AdaptiveSmc {
    pub fn new(gains: SmcGains, guidance: GuidanceConfig) -> Self {
        Self { gains, guidance }
    }

    /// σ (eq. 15) and the reference slot accelerations (eq. 16: ë_r = ë_d − 2Λė − Λ²e).
    pub fn sigma(&self, s: &Surface, guided: bool) -> ([f64; 6], [f64; 6]) {
        let lam = &self.gains.surface;
        let mut sigma = [0.0; 6];
        let mut acc = [0.0; 6];
        for i in 0..6 {
            if !s.active[i] {
                continue;
            }
            if super::guidance::is_speed_slot(guided, i) {
                // Surge / heave speed: first-order surface on the speed error with its integral.
                sigma[i] = s.eps[i] + lam[i] * s.integral[i];
                acc[i] = s.ddot_d[i] - lam[i] * s.eps[i];
            } else {
                sigma[i] = s.eps_dot[i] + 2.0 * lam[i] * s.eps[i] + lam[i] * lam[i] * s.integral[i];
                acc[i] = s.ddot_d[i] - 2.0 * lam[i] * s.eps_dot[i] - lam[i] * lam[i] * s.eps[i];
            }
        }
        (sigma, acc)
    }

    /// What one step does to the law's memory (the integral and the adaptive estimate), without
    /// the command: the same memory `step` leaves, at a fraction of its cost.
    pub fn advance(&self, input: &ControlInput<'_>, state: &mut ControllerState) {
        let g = &self.gains;
        let guided = super::guidance::is_guided(input.actuator);
        let s = surface(input, &self.guidance, state, &g.integral_limit);
        let (sigma, _) = self.sigma(&s, guided);
        for i in 0..6 {
            state.f_est[i] = if s.active[i] {
                adapt(
                    state.f_est[i],
                    sigma[i],
                    g.gamma[i],
                    g.w,
                    g.f_max[i],
                    input.dt,
                )
            } else {
                0.0
            };
        }
    }

    /// One step, with the intermediate quantities.
    pub fn step(&self, input: &ControlInput<'_>, state: &mut ControllerState) -> SmcStep {
        let g = &self.gains;
        let guided = super::guidance::is_guided(input.actuator);
        let s = surface(input, &self.guidance, state, &g.integral_limit);
        let (sigma, acc) = self.sigma(&s, guided);
        let tau_eq = s.equivalent(input.model, input.nu, &acc);
        let mut u1 = [0.0; 6];
        let mut u2 = [0.0; 6];
        for i in 0..6 {
            if !s.active[i] {
                state.f_est[i] = 0.0;
                continue;
            }
            u1[i] = super_twisting(g.lambda[i], sigma[i], g.rho, g.sigma0);
            state.f_est[i] = adapt(
                state.f_est[i],
                sigma[i],
                g.gamma[i],
                g.w,
                g.f_max[i],
                input.dt,
            );
            u2[i] = state.f_est[i] - g.k[i] * sigma[i];
        }
        let mut f = [0.0; 6];
        for i in 0..6 {
            f[i] = u1[i] + u2[i];
        }
        let corr = s.wrench(&f);
        let adaptive = s.wrench(&state.f_est);
        let mut tau = [0.0; 6];
        let mut feed_forward = [0.0; 6];
        for i in 0..6 {
            tau[i] = tau_eq[i] + corr[i];
            feed_forward[i] = tau_eq[i] + adaptive[i];
        }
        SmcStep {
            out: ControlOutput {
                command: allocate(input.actuator, &tau),
                sigma,
                u1,
                u2,
                ..ControlOutput::default()
            },
            surface: s,
            feed_forward,
            adaptive,
        }
    }
}

impl Controller for AdaptiveSmc {
    fn command(&self, input: &ControlInput<'_>, state: &mut ControllerState) -> ControlOutput {
        self.step(input, state).out
    }
}

/// The traditional SMC of the paper's comparison: first-order surface σ = ε̇ + Λε, the same
/// equivalent control, and a discontinuous switching term −K_s sign σ; no adaptation.
#[derive(Debug, Clone)]
pub struct TraditionalSmc {
    pub gains: TraditionalGains,
    pub guidance: GuidanceConfig,
}

impl TraditionalSmc {
    pub fn new(gains: TraditionalGains, guidance: GuidanceConfig) -> Self {
        Self { gains, guidance }
    }
}

impl Controller for TraditionalSmc {
    fn command(&self, input: &ControlInput<'_>, state: &mut ControllerState) -> ControlOutput {
        let guided = super::guidance::is_guided(input.actuator);
        // No integral term: a zero integral limit keeps it at zero.
        let s = surface(input, &self.guidance, state, &[0.0; 6]);
        let lam = &self.gains.surface;
        let mut sigma = [0.0; 6];
        let mut acc = [0.0; 6];
        let mut u2 = [0.0; 6];
        for i in 0..6 {
            if !s.active[i] {
                continue;
            }
            if super::guidance::is_speed_slot(guided, i) {
                sigma[i] = s.eps[i];
                acc[i] = s.ddot_d[i];
            } else {
                sigma[i] = s.eps_dot[i] + lam[i] * s.eps[i];
                acc[i] = s.ddot_d[i] - lam[i] * s.eps_dot[i];
            }
            u2[i] =
                -self.gains.switching[i] * sigma[i].signum() * f64::from(u8::from(sigma[i] != 0.0));
        }
        let tau_eq = s.equivalent(input.model, input.nu, &acc);
        let corr = s.wrench(&u2);
        let mut tau = [0.0; 6];
        for i in 0..6 {
            tau[i] = tau_eq[i] + corr[i];
        }
        ControlOutput {
            command: allocate(input.actuator, &tau),
            sigma,
            u2,
            ..ControlOutput::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn super_twisting_saturates_and_opposes_sigma() {
        let (lam, rho, s0) = (10.0, 0.36, 0.1);
        assert_eq!(super_twisting(lam, 0.0, rho, s0), 0.0);
        assert!(super_twisting(lam, 0.05, rho, s0) < 0.0);
        assert!(super_twisting(lam, -0.05, rho, s0) > 0.0);
        let sat = -lam * 0.1f64.powf(rho);
        assert_eq!(super_twisting(lam, 0.1, rho, s0), sat);
        assert_eq!(super_twisting(lam, 7.0, rho, s0), sat);
        assert_eq!(super_twisting(lam, -7.0, rho, s0), -sat);
        // Continuous, with the |σ|^ρ shape inside the saturation.
        let a = super_twisting(lam, 0.01, rho, s0);
        assert!((a + lam * 0.01f64.powf(rho)).abs() < 1e-12);
    }

    #[test]
    fn adaptive_law_integrates_minus_gamma_sigma_and_is_bounded() {
        // Sign: a positive σ (too fast / too far) drives f̃ down.
        assert!(adapt(0.0, 0.2, 50.0, 0.3, 60.0, 0.05) < 0.0);
        assert!(adapt(0.0, -0.2, 50.0, 0.3, 60.0, 0.05) > 0.0);
        assert!((adapt(1.0, 0.2, 50.0, 0.0, 60.0, 0.05) - (1.0 - 0.5)).abs() < 1e-12);
        // The super-twisting part: −W f_max sign σ per second.
        assert!((adapt(1.0, 1e-9, 0.0, 0.3, 60.0, 0.05) - (1.0 - 0.9)).abs() < 1e-12);
        // Beyond the bound it decays towards zero whatever σ says.
        let f = adapt(70.0, -1.0, 50.0, 0.3, 60.0, 0.05);
        assert!(f < 70.0 && f > 60.0);
    }
}
