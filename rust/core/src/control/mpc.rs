//! The MPC shell over the adaptive SMC (eq. mpc_1): a receding-horizon QP over the actuator
//! commands, solved with clarabel, falling back to the SMC command when the solve fails.
//!
//! Prediction model (constraint (a)): the sliding variable of the active DOFs obeys
//! σ_{k+1} = σ_k + Δt · G (B u_k − τ_ff), G = (J or I) M̂⁻¹, with τ_ff the SMC's equivalent
//! control plus its adaptive disturbance estimate, frozen over the horizon. Cost: tracking of
//! the desired error-rate trajectory σ_d,k = σ_0 e^{−kΔt/T} + smoothness of successive
//! commands (from the command applied last) + a small pull towards the SMC command. Bounds:
//! the actuator limits (b) and |σ_k| ≤ max(σ_max, |σ_0|) (c), softened by one slack per DOF
//! with a heavy penalty so that the QP stays feasible when the actuators cannot keep σ inside.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

use super::smc::AdaptiveSmc;
use super::{ControlInput, ControlOutput, Controller, ControllerState, MpcConfig};
use crate::actuation::Actuator;

/// Penalty (quadratic and linear) on the violation of the σ bound.
const SLACK_WEIGHT: f64 = 1e3;

#[derive(Debug, Clone)]
pub struct MpcShell {
    pub smc: AdaptiveSmc,
    pub cfg: MpcConfig,
}

/// A QP in clarabel's form: min ½xᵀPx + qᵀx s.t. A x + s = b, s ∈ {0}^n_eq × ℝ₊^n_ineq.
#[derive(Debug, Default)]
struct Qp {
    n: usize,
    p: Vec<(usize, usize, f64)>,
    q: Vec<f64>,
    eq: Vec<(Vec<(usize, f64)>, f64)>,
    ineq: Vec<(Vec<(usize, f64)>, f64)>,
}

impl Qp {
    fn new(n: usize) -> Self {
        Self {
            n,
            q: vec![0.0; n],
            ..Self::default()
        }
    }
    /// Add w (x_i − a)².
    fn square(&mut self, i: usize, a: f64, w: f64) {
        self.p.push((i, i, 2.0 * w));
        self.q[i] -= 2.0 * w * a;
    }
    /// Add w (x_j − x_i)².
    fn diff(&mut self, i: usize, j: usize, w: f64) {
        self.p.push((i, i, 2.0 * w));
        self.p.push((j, j, 2.0 * w));
        self.p.push((i.min(j), i.max(j), -2.0 * w));
    }
    fn solve(&self, max_iter: u32) -> Option<Vec<f64>> {
        let (pi, pj, pv) = self
            .p
            .iter()
            .fold((vec![], vec![], vec![]), |mut acc, &(i, j, v)| {
                acc.0.push(i);
                acc.1.push(j);
                acc.2.push(v);
                acc
            });
        let p = CscMatrix::new_from_triplets(self.n, self.n, pi, pj, pv);
        let m = self.eq.len() + self.ineq.len();
        let (mut ai, mut aj, mut av, mut b) = (vec![], vec![], vec![], Vec::with_capacity(m));
        for (row, (coeffs, rhs)) in self.eq.iter().chain(&self.ineq).enumerate() {
            for &(j, v) in coeffs {
                ai.push(row);
                aj.push(j);
                av.push(v);
            }
            b.push(*rhs);
        }
        let a = CscMatrix::new_from_triplets(m, self.n, ai, aj, av);
        let cones = [
            SupportedConeT::ZeroConeT(self.eq.len()),
            SupportedConeT::NonnegativeConeT(self.ineq.len()),
        ];
        let settings = DefaultSettings {
            verbose: false,
            max_iter,
            // Commands in newtons: 1e-6 relative accuracy is far below what matters.
            tol_gap_abs: 1e-6,
            tol_gap_rel: 1e-6,
            tol_feas: 1e-6,
            presolve_enable: false,
            ..DefaultSettings::default()
        };
        let mut solver = DefaultSolver::new(&p, &self.q, &a, &b, &cones, settings).ok()?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => Some(solver.solution.x.clone()),
            _ => None,
        }
    }
}

impl MpcShell {
    pub fn new(smc: AdaptiveSmc, cfg: MpcConfig) -> Self {
        Self { smc, cfg }
    }
}

fn limits(actuator: &Actuator) -> Vec<f64> {
    actuator.bounds()
}

impl Controller for MpcShell {
    fn command(&self, input: &ControlInput<'_>, state: &mut ControllerState) -> ControlOutput {
        let step = self.smc.step(input, state);
        let mut out = step.out;
        out.mpc_attempted = true;
        let cfg = &self.cfg;
        let s = &step.surface;
        let na = input.actuator.action_dim();
        let lim = limits(input.actuator);
        let active: Vec<usize> = (0..6).filter(|&i| s.active[i]).collect();
        let ns = active.len();
        let n = cfg.horizon;
        let dt = input.dt;
        // G = from_body · M̂⁻¹ on the active rows; A_σ = G B; c = G τ_ff.
        let minv = &input.model.m_inv;
        let mut g = vec![[0.0; 6]; ns];
        for (r, &i) in active.iter().enumerate() {
            for j in 0..6 {
                g[r][j] = (0..6).map(|k| s.from_body[i][k] * minv[(k, j)]).sum();
            }
        }
        let mut a_sigma = vec![vec![0.0; na]; ns];
        for (r, row) in g.iter().enumerate() {
            for j in 0..na {
                let mut e = [0.0; 6];
                e[j] = 1.0;
                let col = super::command_wrench(input.actuator, &e);
                a_sigma[r][j] = (0..6).map(|k| row[k] * col[k]).sum();
            }
        }
        let c: Vec<f64> = g
            .iter()
            .map(|row| (0..6).map(|k| row[k] * step.feed_forward[k]).sum())
            .collect();
        let sigma0: Vec<f64> = active.iter().map(|&i| out.sigma[i]).collect();
        let u_var = |k: usize, j: usize| k * na + j;
        let s_var = |k: usize, i: usize| n * na + (k - 1) * ns + i; // k = 1..=n
        // One slack per DOF softens the σ bound (c), so the QP is always feasible.
        let xi_var = |i: usize| n * (na + ns) + i;
        let mut qp = Qp::new(n * (na + ns) + ns);
        for i in 0..ns {
            qp.square(xi_var(i), 0.0, SLACK_WEIGHT);
            qp.q[xi_var(i)] += SLACK_WEIGHT;
            qp.ineq.push((vec![(xi_var(i), -1.0)], 0.0));
        }
        for k in 1..=n {
            let decay = (-(k as f64) * dt / cfg.decay_time).exp();
            for i in 0..ns {
                qp.square(s_var(k, i), sigma0[i] * decay, cfg.tracking_weight);
            }
        }
        for k in 0..n {
            for j in 0..na {
                let scale = 1.0 / (lim[j] * lim[j]).max(1e-12);
                if k == 0 {
                    qp.square(
                        u_var(0, j),
                        input.previous[j],
                        cfg.smoothness_weight * scale,
                    );
                } else {
                    qp.diff(u_var(k - 1, j), u_var(k, j), cfg.smoothness_weight * scale);
                }
                qp.square(u_var(k, j), out.command[j], cfg.reference_weight * scale);
                qp.ineq.push((vec![(u_var(k, j), 1.0)], lim[j]));
                qp.ineq.push((vec![(u_var(k, j), -1.0)], lim[j]));
            }
        }
        for k in 1..=n {
            for (r, &i) in active.iter().enumerate() {
                let mut coeffs = vec![(s_var(k, r), 1.0)];
                if k >= 2 {
                    coeffs.push((s_var(k - 1, r), -1.0));
                }
                for j in 0..na {
                    coeffs.push((u_var(k - 1, j), -dt * a_sigma[r][j]));
                }
                let rhs = -dt * c[r] + if k == 1 { sigma0[r] } else { 0.0 };
                qp.eq.push((coeffs, rhs));
                let bound = cfg.sigma_max[i].max(1.05 * sigma0[r].abs());
                qp.ineq
                    .push((vec![(s_var(k, r), 1.0), (xi_var(r), -1.0)], bound));
                qp.ineq
                    .push((vec![(s_var(k, r), -1.0), (xi_var(r), -1.0)], bound));
            }
        }
        let t0 = Instant::now();
        let solution = qp.solve(cfg.max_iterations);
        out.mpc_micros = t0.elapsed().as_secs_f64() * 1e6;
        if let Some(x) = solution {
            if x.iter().all(|v| v.is_finite()) {
                out.mpc_solved = true;
                for j in 0..na {
                    out.command[j] = x[u_var(0, j)].clamp(-lim[j], lim[j]);
                }
            }
        }
        out
    }
}
