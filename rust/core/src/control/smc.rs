//! Sliding-mode laws: the paper's adaptive super-twisting SMC (eq. 11–21) and the traditional
//! first-order SMC it is compared with (Fig. 12).

use super::gains::{Discretization, GuidanceConfig, SmcGains, TraditionalGains};
use super::guidance::{Surface, surface};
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

/// The x ≥ 0 with α x + β x^ρ = c (α > 0, β ≥ 0, c ≥ 0). With t = x^ρ, α t^{1/ρ} + β t − c is
/// convex and increasing in t, so Newton's method from above converges monotonically.
fn solve_power(alpha: f64, beta: f64, rho: f64, c: f64) -> f64 {
    if c <= 0.0 {
        return 0.0;
    }
    if beta <= 0.0 {
        return c / alpha;
    }
    let p = 1.0 / rho;
    let mut t = (c / beta).min((c / alpha).powf(rho));
    for _ in 0..40 {
        let tp = t.powf(p - 1.0);
        let h = alpha * tp * t + beta * t - c;
        let next = t - h / (alpha * p * tp + beta);
        if next.is_nan() || next >= t || next <= 0.0 {
            break;
        }
        t = next;
    }
    t.powf(p)
}

/// One slot of the implicitly discretised law (docs/control.md, "Discretisation"): the sign and
/// power terms of u1 and of the adaptive law are evaluated at σ⁺, the σ this step reaches
/// under the nominal response σ⁺ = σ + a·(u − f̃) (a = dt · nominal ∂σ̇/∂u × the response
/// margin; −f̃ is the law's estimate of the unmodelled force), with sign σ⁺ set-valued at zero
/// and, within the boundary layer |σ⁺| < `sign_layer`, linear. Returns (σ⁺, u1, the next f̃);
/// the command is u1 + f̃⁺ − Kσ⁺.
pub fn implicit_slot(
    sigma: f64,
    f_est: f64,
    a: f64,
    g: &SmcGains,
    i: usize,
    dt: f64,
) -> (f64, f64, f64) {
    // The adaptive law's parts over this step: f̃⁺ = f0 − dt(Γ' σ⁺ + W' s(σ⁺)).
    let (f0, gamma, w) = if f_est.abs() > g.f_max[i] {
        (f_est - f_est * dt.min(1.0), 0.0, 0.0)
    } else {
        (f_est, g.gamma[i], g.w * g.f_max[i])
    };
    // σ⁺ (1 + a(K + dtΓ')) + aλ |σ⁺|^ρ_sat sign σ⁺ + a dt W' s(σ⁺) = σ + a(f0 − f̃) =: z, with
    // s the sign, linear inside the layer φ: s(x) = sat(x / φ).
    let alpha = 1.0 + a * (g.k[i] + dt * gamma);
    let beta = a * g.lambda[i];
    let relay = a * dt * w;
    let phi = g.sign_layer;
    let z = sigma + a * (f0 - f_est);
    let target = z.abs();
    let (s0, rho) = (g.sigma0, g.rho);
    // The left-hand side in |σ⁺| = x is increasing and piecewise: solve it on the piece that
    // holds the target (breakpoints at φ and σ₀).
    let lhs = |x: f64| {
        alpha * x
            + beta * x.min(s0).powf(rho)
            + relay * if phi > 0.0 { (x / phi).min(1.0) } else { 1.0 }
    };
    let x = if phi <= 0.0 && target <= relay {
        0.0
    } else {
        let (lo_b, hi_b) = (phi.min(s0), phi.max(s0));
        let piece = |lo: f64| {
            // On the piece starting at `lo`: the layer term is linear below φ, the power term
            // constant above σ₀.
            let in_layer = phi > 0.0 && lo < phi;
            let in_power = lo < s0;
            let lin = alpha + if in_layer { relay / phi } else { 0.0 };
            let pw = if in_power { beta } else { 0.0 };
            let c = target
                - if in_layer { 0.0 } else { relay }
                - if in_power { 0.0 } else { beta * s0.powf(rho) };
            solve_power(lin, pw, rho, c)
        };
        if target <= lhs(lo_b) {
            piece(0.0)
        } else if target <= lhs(hi_b) {
            piece(lo_b)
        } else {
            piece(hi_b)
        }
    };
    let y = x.copysign(z);
    let sign = if x > 0.0 {
        if phi > 0.0 {
            (x / phi).min(1.0).copysign(z)
        } else {
            z.signum()
        }
    } else if relay > 0.0 && phi <= 0.0 {
        // σ⁺ = 0 is reachable: sign σ⁺ is the value in [−1, 1] that gets there.
        z / relay
    } else {
        0.0
    };
    let u1 = -g.lambda[i] * x.min(s0).powf(rho).copysign(z) * f64::from(u8::from(x > 0.0));
    let f_next = f0 - dt * (gamma * y + w * sign);
    (y, u1, f_next)
}

/// The nominal response of each slot's σ to a slot force over one control step, ∂σ⁺/∂u =
/// dt · (J M̂⁻¹ Jᵀ)_ii, times the response margin.
fn responses(s: &Surface, input: &ControlInput<'_>, margin: f64) -> [f64; 6] {
    let m = &input.model.m_inv;
    let mut a = [0.0; 6];
    for (i, ai) in a.iter_mut().enumerate() {
        if !s.active[i] {
            continue;
        }
        let mut acc = 0.0;
        for j in 0..6 {
            let mut mj = 0.0;
            for k in 0..6 {
                mj += m[(j, k)] * s.to_body[k][i];
            }
            acc += s.from_body[i][j] * mj;
        }
        *ai = input.dt * acc.max(1e-9) * margin;
    }
    a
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
        if g.discretization == Discretization::Implicit {
            let a = responses(&s, input, g.response_margin);
            for i in 0..6 {
                state.f_est[i] = if s.active[i] {
                    implicit_slot(sigma[i], state.f_est[i], a[i], g, i, input.dt).2
                } else {
                    0.0
                };
            }
            return;
        }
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
        let implicit = g.discretization == Discretization::Implicit;
        let a = if implicit {
            responses(&s, input, g.response_margin)
        } else {
            [0.0; 6]
        };
        for i in 0..6 {
            if !s.active[i] {
                state.f_est[i] = 0.0;
                continue;
            }
            if implicit {
                let (y, v1, f_next) = implicit_slot(sigma[i], state.f_est[i], a[i], g, i, input.dt);
                u1[i] = v1;
                state.f_est[i] = f_next;
                u2[i] = f_next - g.k[i] * y;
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
                command: super::guidance::allocate_input(input, &tau),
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
            command: super::guidance::allocate_input(input, &tau),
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

    /// The implicit equation `implicit_slot` solves, as its residual.
    fn implicit_residual(sigma: f64, f_est: f64, a: f64, g: &SmcGains, dt: f64) -> (f64, f64) {
        let (y, u1, f_next) = implicit_slot(sigma, f_est, a, g, 0, dt);
        // σ⁺ = σ + a(u − f̃) with u = u1 + f̃⁺ − Kσ⁺.
        let u = u1 + f_next - g.k[0] * y;
        (y, y - (sigma + a * (u - f_est)))
    }

    #[test]
    fn implicit_step_reaches_the_sigma_it_predicts() {
        let dt = 0.1;
        for layer in [0.0, 0.01, 0.2] {
            let g = SmcGains {
                sign_layer: layer,
                ..SmcGains::default()
            };
            for &a in &[1e-4, 0.0025, 0.05] {
                for k in 0..200 {
                    let sigma = (f64::from(k) - 100.0) * 1e-3 * (1.0 + f64::from(k % 7));
                    let f_est = f64::from(k % 13) * 9.0 - 54.0;
                    let (y, r) = implicit_residual(sigma, f_est, a, &g, dt);
                    assert!(
                        r.abs() < 1e-12,
                        "layer {layer} a {a} σ {sigma}: residual {r}"
                    );
                    // σ⁺ never crosses zero: the step does not overshoot.
                    assert!(y * sigma >= 0.0 && y.abs() <= sigma.abs() + 1e-15);
                }
            }
        }
    }

    #[test]
    fn implicit_step_lands_on_zero_inside_the_relay_band() {
        // With the set-valued sign, a σ the relay alone can cancel in one step gives σ⁺ = 0 and
        // f̃ moves by exactly what cancels it.
        let g = SmcGains {
            sign_layer: 0.0,
            ..SmcGains::default()
        };
        let (a, dt) = (0.0025, 0.1);
        let band = a * dt * g.w * g.f_max[0];
        let (y, u1, f_next) = implicit_slot(0.5 * band, 3.0, a, &g, 0, dt);
        assert_eq!(y, 0.0);
        assert_eq!(u1, 0.0);
        assert!((f_next - (3.0 - 0.5 * band / a)).abs() < 1e-12);
        // Just outside it, σ⁺ keeps σ's sign and the relay acts at its full rate.
        let (y, _, f_next) = implicit_slot(2.0 * band, 3.0, a, &g, 0, dt);
        assert!(y > 0.0);
        assert!((f_next - (3.0 - dt * (g.gamma[0] * y + g.w * g.f_max[0]))).abs() < 1e-12);
    }

    #[test]
    fn implicit_step_decays_an_estimate_beyond_its_bound() {
        let g = SmcGains::default();
        let (_, _, f_next) = implicit_slot(0.0, 70.0, 0.0025, &g, 0, 0.1);
        assert!((f_next - 63.0).abs() < 1e-12);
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
