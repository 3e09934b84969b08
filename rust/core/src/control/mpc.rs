//! The MPC shell over the adaptive SMC (eq. mpc_1), written out in docs/control.md.
//!
//! Each control step, after the SMC has computed its command ū:
//!
//! 1. **Prediction (constraint (a)).** The nominal model is rolled out over the horizon from
//!    the state now with ū held, the water along the predicted path from the flow forecast, and
//!    the SMC's estimate of the unmodelled force held constant. Along that path the slot errors
//!    ε̄_k, their rates and the sliding variable σ̄_k are those the SMC would compute there.
//! 2. **Linearisation per stage.** A correction δu to the commands moves the slot errors through
//!    the stage's input map G_k B (G_k = J_k M̂⁻¹ on the active slots) and its damping; the
//!    sensitivities of σ_k and ε_k to δU are built by forward recursion (condensing).
//! 3. **Cost.** Tracking of the desired error rate (σ_k → σ_0 e^{−kΔt/T}) + smoothness of
//!    successive commands (from the command applied last) + a small pull towards ū: a dense
//!    quadratic in δU.
//! 4. **Solve.** The unconstrained optimum by Cholesky; if it keeps every bound — actuator
//!    limits (b) and the slot-error bound (c) — it is the QP's solution. Otherwise the
//!    constrained QP is solved with clarabel (a persistent solver per thread, fed by data
//!    updates), the bound (c) softened by a penalised slack. A failed solve falls back to ū.

use std::cell::RefCell;
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, DVector};

use super::gains::{Forecasting, MpcConfig};
use super::guidance::{body_current, surface};
use super::smc::{AdaptiveSmc, SmcStep};
use super::{ControlInput, ControlOutput, Controller, ControllerState, Reference};
use crate::kinematics::Attitude;

/// Penalty (quadratic and linear) on the violation of the slot-error bound.
const SLACK_WEIGHT: f64 = 1e4;
/// Tolerance of the bound check on the unconstrained optimum (action and slot-error units).
const BOUND_TOL: f64 = 1e-9;

#[derive(Debug, Clone)]
pub struct MpcShell {
    pub smc: AdaptiveSmc,
    pub cfg: MpcConfig,
}

impl MpcShell {
    pub fn new(smc: AdaptiveSmc, cfg: MpcConfig) -> Self {
        Self { smc, cfg }
    }
}

/// The condensed problem: min ½ δUᵀ H δU + gᵀ δU subject to box bounds on ū + δU and
/// |ε̄ + E δU| ≤ bound on the position-like slots.
#[derive(Debug)]
pub struct Condensed {
    /// Decision variables (horizon × action_dim) and active slots.
    pub n: usize,
    pub ns: usize,
    pub h: DMatrix<f64>,
    pub g: DVector<f64>,
    /// ū repeated over the horizon, and the action limits per variable.
    pub u_bar: Vec<f64>,
    pub limit: Vec<f64>,
    /// Rows of the slot-error constraint: (sensitivity row, predicted error, bound).
    pub error_rows: Vec<(Vec<f64>, f64, f64)>,
}

/// The reference `ahead` seconds from now, extrapolated with its rate and acceleration.
fn reference_ahead(r: &Reference, ahead: f64) -> Reference {
    let mut out = *r;
    for i in 0..6 {
        out.eta[i] = r.eta[i] + r.eta_dot[i] * ahead + 0.5 * r.eta_ddot[i] * ahead * ahead;
        out.eta_dot[i] = r.eta_dot[i] + r.eta_ddot[i] * ahead;
    }
    out
}

/// (η̇, ν̇) of the nominal model under the wrench `tau` in the water `vc` (inertial).
fn nominal_derivative(
    input: &ControlInput<'_>,
    eta: &[f64; 6],
    nu: &[f64; 6],
    tau: &[f64; 6],
    vc: [f64; 3],
) -> ([f64; 6], [f64; 6]) {
    let att = Attitude::new(eta[3], eta[4], eta[5]);
    let nu_c1 = body_current(&att, vc);
    let nudot = input.model.acceleration(nu, &nu_c1, tau, &att, 1.0);
    let r = att.rotation();
    let mut d = [0.0; 6];
    for i in 0..3 {
        d[i] = r[(i, 0)] * nu[0] + r[(i, 1)] * nu[1] + r[(i, 2)] * nu[2];
    }
    let ct = att
        .ctheta
        .abs()
        .max(crate::kinematics::PITCH_SINGULARITY_COS)
        .copysign(att.ctheta);
    let (p, q, rr) = (nu[3], nu[4], nu[5]);
    d[3] = p + (att.sphi * q + att.cphi * rr) * att.stheta / ct;
    d[4] = att.cphi * q - att.sphi * rr;
    d[5] = (att.sphi * q + att.cphi * rr) / ct;
    (d, nudot)
}

/// One RK4 step of the nominal model over `dt` from (`eta`, `nu`) under the wrench `tau`, the
/// water at a stage `ahead` seconds from now given by `water(p, ahead)`, starting at `t0`.
fn rk4_nominal(
    input: &ControlInput<'_>,
    eta: &mut [f64; 6],
    nu: &mut [f64; 6],
    tau: &[f64; 6],
    dt: f64,
    t0: f64,
    water: &dyn Fn([f64; 3], f64) -> [f64; 3],
) {
    let pos = |e: &[f64; 6]| [e[0], e[1], e[2]];
    let add = |x: &[f64; 6], d: &[f64; 6], h: f64| {
        let mut o = *x;
        for i in 0..6 {
            o[i] += h * d[i];
        }
        o
    };
    let (e1, n1) = nominal_derivative(input, eta, nu, tau, water(pos(eta), t0));
    let (eta2, nu2) = (add(eta, &e1, 0.5 * dt), add(nu, &n1, 0.5 * dt));
    let (e2, n2) = nominal_derivative(input, &eta2, &nu2, tau, water(pos(&eta2), t0 + 0.5 * dt));
    let (eta3, nu3) = (add(eta, &e2, 0.5 * dt), add(nu, &n2, 0.5 * dt));
    let (e3, n3) = nominal_derivative(input, &eta3, &nu3, tau, water(pos(&eta3), t0 + 0.5 * dt));
    let (eta4, nu4) = (add(eta, &e3, dt), add(nu, &n3, dt));
    let (e4, n4) = nominal_derivative(input, &eta4, &nu4, tau, water(pos(&eta4), t0 + dt));
    for i in 0..6 {
        eta[i] += dt / 6.0 * (e1[i] + 2.0 * e2[i] + 2.0 * e3[i] + e4[i]);
        nu[i] += dt / 6.0 * (n1[i] + 2.0 * n2[i] + 2.0 * n3[i] + n4[i]);
    }
}

impl MpcShell {
    /// The water the MPC predicts with, `ahead` seconds from now at `p` (inertial).
    fn water<'a>(&'a self, input: &'a ControlInput<'a>) -> impl Fn([f64; 3], f64) -> [f64; 3] + 'a {
        move |p: [f64; 3], ahead: f64| -> [f64; 3] {
            match (&input.forecast, self.cfg.forecast) {
                (Some(f), Forecasting::Path) => f.velocity(p, ahead),
                // The current the vehicle measures now (its estimate, or the nowcast), held.
                (Some(f), Forecasting::Now) => input
                    .current
                    .unwrap_or_else(|| f.velocity([input.eta[0], input.eta[1], input.eta[2]], 0.0)),
                _ => [0.0; 3],
            }
        }
    }

    /// The residual force now: on the first step the SMC's own estimate (its adaptive term,
    /// taken relative to the water the MPC knows of); after that a first-order observer of the
    /// last step's prediction error, M̂ (ν − ν̂) / Δt, with gain `observer_gain` (0: the SMC's
    /// estimate every step).
    fn update_residual(
        &self,
        input: &ControlInput<'_>,
        step: &SmcStep,
        state: &mut ControllerState,
    ) {
        let water = self.water(input);
        let gain = self.cfg.observer_gain;
        match state.mpc_last {
            Some((mut eta, mut nu)) if gain > 0.0 => {
                let na = input.actuator.action_dim();
                let mut tau = super::guidance::command_wrench_input(input, &input.previous[..na]);
                for k in 0..6 {
                    tau[k] += state.mpc_residual[k];
                }
                rk4_nominal(input, &mut eta, &mut nu, &tau, input.dt, -input.dt, &water);
                let m = &input.model.m_total;
                for k in 0..6 {
                    let innovation: f64 = (0..6)
                        .map(|j| m[(k, j)] * (input.nu[j] - nu[j]))
                        .sum::<f64>()
                        / input.dt;
                    state.mpc_residual[k] += gain * innovation;
                }
            }
            _ => {
                // d̂ = −Jᵀ f̃ is relative to still water; with the water known the residual is
                // d̂ + ĥ(ν, ν_c) − ĥ(ν, 0).
                let att = Attitude::new(input.eta[3], input.eta[4], input.eta[5]);
                let vc = water([input.eta[0], input.eta[1], input.eta[2]], 0.0);
                let h_still = input.model.bias(input.nu, &att);
                let h_water = input
                    .model
                    .bias_in_current(input.nu, &body_current(&att, vc), &att);
                for k in 0..6 {
                    state.mpc_residual[k] = -step.adaptive[k] + h_water[k] - h_still[k];
                }
            }
        }
        state.mpc_last = Some((*input.eta, *input.nu));
    }

    /// Build the condensed QP for this step (the SMC step and the residual update taken).
    pub fn condense(
        &self,
        input: &ControlInput<'_>,
        step: &SmcStep,
        state: &ControllerState,
    ) -> Condensed {
        let cfg = &self.cfg;
        let lam = &self.smc.gains.surface;
        let guided = super::guidance::is_guided(input.actuator);
        let na = input.actuator.action_dim();
        let nh = cfg.horizon;
        let n = nh * na;
        let dt = input.dt;
        let s0 = &step.surface;
        let active: Vec<usize> = (0..6).filter(|&i| s0.active[i]).collect();
        let ns = active.len();
        let speed: Vec<bool> = active
            .iter()
            .map(|&i| super::guidance::is_speed_slot(guided, i))
            .collect();
        let lim = input.actuator.bounds();
        let u_smc = step.out.command;
        let tau_bar = super::guidance::command_wrench_input(input, &u_smc[..na]);
        let water = self.water(input);
        let mut tau = tau_bar;
        for k in 0..6 {
            tau[k] += state.mpc_residual[k];
        }
        // Roll out the nominal model (RK4 per control step) and read the SMC's quantities
        // along the way: σ̄_k, ε̄_k, and the stage's input map and damping.
        let mut eta = *input.eta;
        let mut nu = *input.nu;
        let mut memory = state.clone();
        let mut sigma_bar = vec![[0.0; 6]; nh + 1];
        let mut eps_bar = vec![[0.0; 6]; nh + 1];
        let mut gb = vec![vec![0.0; ns * na]; nh];
        let mut damp = vec![vec![0.0; ns]; nh];
        let stage_maps =
            |s: &super::guidance::Surface, nu: &[f64; 6], gb: &mut [f64], damp: &mut [f64]| {
                let minv = &input.model.m_inv;
                for (r, &i) in active.iter().enumerate() {
                    // Row i of G = from_body · M̂⁻¹.
                    let mut g = [0.0; 6];
                    for j in 0..6 {
                        g[j] = (0..6).map(|k| s.from_body[i][k] * minv[(k, j)]).sum();
                    }
                    for c in 0..na {
                        let mut e = [0.0; 6];
                        e[c] = 1.0;
                        let col = super::guidance::command_wrench_input(input, &e);
                        gb[r * na + c] = (0..6).map(|k| g[k] * col[k]).sum();
                    }
                    // The damping the slot's own rate feels: G D Gᵀ-like diagonal, with D the
                    // local slope of the diagonal damping (d_lin + 2 d_quad |ν|).
                    let p = &input.model.params;
                    let d: f64 = (0..6)
                        .map(|k| {
                            let slope =
                                p.linear_damping[k] + 2.0 * p.quadratic_damping[k] * nu[k].abs();
                            g[k] * slope * s.to_body[k][i]
                        })
                        .sum();
                    damp[r] = d.max(0.0);
                }
            };
        stage_maps(s0, input.nu, &mut gb[0], &mut damp[0]);
        let (sig0, _) = self.smc.sigma(s0, guided);
        sigma_bar[0] = sig0;
        eps_bar[0] = s0.eps;
        for k in 0..nh {
            let t0 = k as f64 * dt;
            rk4_nominal(input, &mut eta, &mut nu, &tau, dt, t0, &water);
            let reference = reference_ahead(input.reference, t0 + dt);
            // The guidance's measured current at the stage: the MPC's forecast there, or the
            // measurement held over the horizon.
            let current = match (input.current, self.cfg.forecast) {
                (Some(_), Forecasting::Path) => Some(water([eta[0], eta[1], eta[2]], t0 + dt)),
                (c, _) => c,
            };
            let stage = ControlInput {
                eta: &eta,
                nu: &nu,
                reference: &reference,
                forecast: None,
                current,
                ..*input
            };
            let s = surface(
                &stage,
                &self.smc.guidance,
                &mut memory,
                &self.smc.gains.integral_limit,
            );
            let (sig, _) = self.smc.sigma(&s, guided);
            sigma_bar[k + 1] = sig;
            eps_bar[k + 1] = s.eps;
            if k + 1 < nh {
                stage_maps(&s, &nu, &mut gb[k + 1], &mut damp[k + 1]);
            }
        }
        // Sensitivities of the slot states (ε, rate, integral per slot) to δU, stage by stage.
        let nx = 3 * ns;
        let mut sens = vec![0.0; nx * n];
        let mut h = DMatrix::<f64>::zeros(n, n);
        let mut g = DVector::<f64>::zeros(n);
        let wt = cfg.tracking_weight;
        let mut error_rows = Vec::new();
        let mut row = vec![0.0; n];
        for k in 0..nh {
            // Transition k → k+1 of every column.
            for col in 0..n {
                let (blk, c) = (col / na, col % na);
                for r in 0..ns {
                    let base = 3 * r * n + col;
                    let (de, dr, di) = (sens[base], sens[base + n], sens[base + 2 * n]);
                    let b = if blk == k { gb[k][r * na + c] } else { 0.0 };
                    if speed[r] {
                        let a = b - damp[k][r] * de;
                        let de2 = de + dt * a;
                        sens[base] = de2;
                        sens[base + 2 * n] = di + dt * de2;
                    } else {
                        let a = b - damp[k][r] * dr;
                        let de2 = de + dt * dr + 0.5 * dt * dt * a;
                        sens[base] = de2;
                        sens[base + n] = dr + dt * a;
                        sens[base + 2 * n] = di + dt * de2;
                    }
                }
            }
            let decay = (-((k + 1) as f64) * dt / cfg.decay_time).exp();
            for (r, &i) in active.iter().enumerate() {
                let base = 3 * r * n;
                // δσ row of slot r at stage k + 1.
                for col in 0..n {
                    let (de, dr, di) = (
                        sens[base + col],
                        sens[base + n + col],
                        sens[base + 2 * n + col],
                    );
                    row[col] = if speed[r] {
                        de + lam[i] * di
                    } else {
                        dr + 2.0 * lam[i] * de + lam[i] * lam[i] * di
                    };
                }
                let resid = sigma_bar[k + 1][i] - sigma_bar[0][i] * decay;
                for a in 0..n {
                    if row[a] == 0.0 {
                        continue;
                    }
                    g[a] += wt * row[a] * resid;
                    for b in a..n {
                        h[(a, b)] += wt * row[a] * row[b];
                    }
                }
                if !speed[r] {
                    let bound = cfg.error_max[i].max(1.05 * eps_bar[0][i].abs());
                    error_rows.push((sens[base..base + n].to_vec(), eps_bar[k + 1][i], bound));
                }
            }
        }
        // Smoothness Σ‖u_k − u_{k−1}‖² from the command applied last, and a pull towards ū,
        // both per unit of the limit².
        let (ws, wr) = (cfg.smoothness_weight, cfg.reference_weight);
        for k in 0..nh {
            for c in 0..na {
                let a = k * na + c;
                let scale = 1.0 / (lim[c] * lim[c]).max(1e-12);
                h[(a, a)] += (wr + if k + 1 < nh { 2.0 * ws } else { ws }) * scale;
                if k + 1 < nh {
                    h[(a, a + na)] -= ws * scale;
                }
                if k == 0 {
                    g[a] += ws * scale * (u_smc[c] - input.previous[c]);
                }
            }
        }
        for a in 0..n {
            for b in 0..a {
                h[(a, b)] = h[(b, a)];
            }
        }
        Condensed {
            n,
            ns,
            h,
            g,
            u_bar: (0..n).map(|a| u_smc[a % na]).collect(),
            limit: (0..n).map(|a| lim[a % na]).collect(),
            error_rows,
        }
    }
}

impl Condensed {
    /// The unconstrained optimum δU* = −H⁻¹ g.
    pub fn unconstrained(&self) -> Option<DVector<f64>> {
        let chol = self.h.clone().cholesky()?;
        Some(-chol.solve(&self.g))
    }

    /// Does δU keep every bound?
    pub fn feasible(&self, du: &DVector<f64>) -> bool {
        let box_ok =
            (0..self.n).all(|a| (self.u_bar[a] + du[a]).abs() <= self.limit[a] + BOUND_TOL);
        box_ok
            && self.error_rows.iter().all(|(row, e, bound)| {
                let x = e + row.iter().zip(du.iter()).map(|(r, d)| r * d).sum::<f64>();
                x.abs() <= bound + BOUND_TOL
            })
    }

    /// The constrained QP with clarabel: variables δU and one slack per error row group.
    pub fn constrained(&self, max_iter: u32) -> Option<DVector<f64>> {
        let n = self.n;
        let m_err = self.error_rows.len();
        let nv = n + m_err;
        // P (upper triangle, dense in δU, diagonal in the slacks), column by column.
        let (mut colptr, mut rowval, mut nzval) = (vec![0usize], Vec::new(), Vec::new());
        for j in 0..nv {
            if j < n {
                for i in 0..=j {
                    rowval.push(i);
                    nzval.push(self.h[(i, j)]);
                }
            } else {
                rowval.push(j);
                nzval.push(2.0 * SLACK_WEIGHT);
            }
            colptr.push(rowval.len());
        }
        let p = CscMatrix::new(nv, nv, colptr, rowval, nzval);
        let mut q: Vec<f64> = self.g.iter().copied().collect();
        q.extend(std::iter::repeat_n(SLACK_WEIGHT, m_err));
        // Rows: box (2n), error (2 m_err), slack ≥ 0 (m_err); A x + s = b, s ≥ 0.
        let rows = 2 * n + 3 * m_err;
        let mut cols: Vec<Vec<(usize, f64)>> = vec![Vec::new(); nv];
        let mut b = vec![0.0; rows];
        for a in 0..n {
            cols[a].push((2 * a, 1.0));
            cols[a].push((2 * a + 1, -1.0));
            b[2 * a] = self.limit[a] - self.u_bar[a];
            b[2 * a + 1] = self.limit[a] + self.u_bar[a];
        }
        for (e, (row, pred, bound)) in self.error_rows.iter().enumerate() {
            let (r0, r1) = (2 * n + 2 * e, 2 * n + 2 * e + 1);
            for (a, &v) in row.iter().enumerate() {
                if v != 0.0 {
                    cols[a].push((r0, v));
                    cols[a].push((r1, -v));
                }
            }
            cols[n + e].push((r0, -1.0));
            cols[n + e].push((r1, -1.0));
            cols[n + e].push((2 * n + 2 * m_err + e, -1.0));
            b[r0] = bound - pred;
            b[r1] = bound + pred;
        }
        let (mut colptr, mut rowval, mut nzval) = (vec![0usize], Vec::new(), Vec::new());
        for col in &mut cols {
            col.sort_by_key(|&(r, _)| r);
            for &(r, v) in col.iter() {
                rowval.push(r);
                nzval.push(v);
            }
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(rows, nv, colptr, rowval, nzval);
        let cones = [SupportedConeT::NonnegativeConeT(rows)];
        let x = solve_persistent(&p, &q, &a, &b, &cones, max_iter)?;
        Some(DVector::from_iterator(n, x[..n].iter().copied()))
    }
}

/// A solver's problem shape and settings: variables, constraint rows, nonzeros of A, iterations.
type SolverKey = (usize, usize, usize, u32);

thread_local! {
    /// One clarabel solver per thread and problem shape, refilled by data updates.
    static SOLVERS: RefCell<Vec<(SolverKey, DefaultSolver<f64>)>> =
        const { RefCell::new(Vec::new()) };
}

fn settings(max_iter: u32) -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        max_iter,
        // Commands in newtons: 1e-8 relative accuracy is far below what matters.
        tol_gap_abs: 1e-8,
        tol_gap_rel: 1e-8,
        tol_feas: 1e-8,
        presolve_enable: false,
        // The scaling is computed once, from the first problem, when the solver is built; with
        // it off a reused solver is a pure function of the data it was given, so results do
        // not depend on what a thread solved before (determinism across thread counts).
        equilibrate_enable: false,
        input_sparse_dropzeros: false,
        ..DefaultSettings::default()
    }
}

/// Solve with this thread's solver for the shape, built on first use, then data-updated.
fn solve_persistent(
    p: &CscMatrix<f64>,
    q: &[f64],
    a: &CscMatrix<f64>,
    b: &[f64],
    cones: &[SupportedConeT<f64>],
    max_iter: u32,
) -> Option<Vec<f64>> {
    // The shape, and the settings the solver was built with.
    let key = (p.n, a.m, a.nzval.len(), max_iter);
    SOLVERS.with(|cell| {
        let mut solvers = cell.borrow_mut();
        let pos = solvers.iter().position(|(k, _)| *k == key);
        let solver = if let Some(i) = pos {
            let s = &mut solvers[i].1;
            let ok = s.update_P(&p.nzval).is_ok()
                && s.update_q(&q.to_vec()).is_ok()
                && s.update_A(&a.nzval).is_ok()
                && s.update_b(&b.to_vec()).is_ok();
            if !ok {
                solvers.remove(i);
                return None;
            }
            s
        } else {
            let s = DefaultSolver::new(p, q, a, b, cones, settings(max_iter)).ok()?;
            if solvers.len() >= 8 {
                solvers.remove(0);
            }
            solvers.push((key, s));
            &mut solvers.last_mut().expect("just pushed").1
        };
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = solver.solution.x.clone();
                x.iter().all(|v| v.is_finite()).then_some(x)
            }
            st => {
                if std::env::var("SHOAL_MPC_DEBUG").is_ok() {
                    eprintln!(
                        "clarabel status {st:?} after {} iterations",
                        solver.info.iterations
                    );
                }
                None
            }
        }
    })
}

/// Build a fresh solver for the problem and solve it (for tests: the persistent one must
/// give the same bits).
pub fn solve_fresh(c: &Condensed, max_iter: u32) -> Option<DVector<f64>> {
    SOLVERS.with(|cell| cell.borrow_mut().clear());
    c.constrained(max_iter)
}

impl Controller for MpcShell {
    fn command(&self, input: &ControlInput<'_>, state: &mut ControllerState) -> ControlOutput {
        let t0 = Instant::now();
        let step = self.smc.step(input, state);
        let mut out = step.out;
        out.mpc_attempted = true;
        let na = input.actuator.action_dim();
        self.update_residual(input, &step, state);
        let qp = self.condense(input, &step, state);
        let solution = match qp.unconstrained() {
            Some(du) if qp.feasible(&du) => Some(du),
            _ => {
                out.mpc_constrained = true;
                qp.constrained(self.cfg.max_iterations)
            }
        };
        if let Some(du) = solution {
            out.mpc_solved = true;
            for c in 0..na {
                out.command[c] = (qp.u_bar[c] + du[c]).clamp(-qp.limit[c], qp.limit[c]);
            }
        }
        out.mpc_micros = t0.elapsed().as_secs_f64() * 1e6;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{ControllerKind, Forecast};
    use crate::{Scenario, World};

    /// Fly the paper's followers with the MPC and collect (condensed QP) problems of follower 1
    /// along the way, every `every` control steps.
    fn problems(preset: &str, steps: usize, every: usize) -> Vec<Condensed> {
        let sc = Scenario::load(preset).unwrap();
        let mut w = World::new(sc, 1, None).unwrap();
        for v in 1..w.num_vehicles() {
            w.set_controller(v, ControllerKind::AdaptiveSmcMpc).unwrap();
        }
        w.reset(&[0]).unwrap();
        let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
        let mut out = Vec::new();
        for k in 0..steps {
            w.step(&zeros).unwrap();
            if k % every != 0 {
                continue;
            }
            let sc = w.scenario();
            let env = &w.envs()[0];
            let na = sc.actuator.action_dim();
            let input = ControlInput {
                model: &sc.nominal[1],
                actuator: &sc.actuator,
                eta: &env.measured[1].eta,
                nu: &env.measured[1].nu,
                reference: &env.refs[1],
                dt: sc.control_dt(),
                previous: &env.previous[na..2 * na],
                forecast: Some(Forecast {
                    flow: &sc.flow,
                    time: w.time(0),
                    flow_state: env.flow_state,
                    scale: 1.0,
                    time_error: 0.0,
                }),
                current: None,
            };
            let shell = &sc.controllers.adaptive_mpc;
            let mut memory = env.ctrl[1].clone();
            let step = shell.smc.step(&input, &mut memory);
            shell.update_residual(&input, &step, &mut memory);
            out.push(shell.condense(&input, &step, &memory));
        }
        out
    }

    #[test]
    fn dense_solve_is_the_qp_solution_when_no_bound_binds() {
        let (mut checked, mut binding) = (0, 0);
        for preset in ["paper", "current_step", "paper_wrench"] {
            for qp in problems(preset, 400, 7) {
                let dense = qp.unconstrained().expect("H is positive definite");
                let exact = qp.constrained(100).expect("the QP solves");
                let worst = (0..qp.n)
                    .map(|a| (dense[a] - exact[a]).abs() / qp.limit[a])
                    .fold(0.0, f64::max);
                if qp.feasible(&dense) {
                    assert!(worst <= 1e-6, "{preset}: {worst:e} of the limit");
                    checked += 1;
                } else {
                    // A bound binds: the QP's answer keeps it, the unconstrained one does not.
                    assert!(qp.feasible(&exact) || !qp.error_rows.is_empty());
                    for a in 0..qp.n {
                        assert!((qp.u_bar[a] + exact[a]).abs() <= qp.limit[a] + 1e-6);
                    }
                    binding += 1;
                }
            }
        }
        assert!(checked > 100, "{checked} unconstrained cases");
        assert!(
            binding > 0,
            "the start-up transient saturates the thrusters"
        );
    }

    #[test]
    fn a_reused_solver_gives_the_bits_of_a_fresh_one() {
        let qps = problems("paper", 120, 3);
        for (i, qp) in qps.iter().enumerate() {
            let fresh = solve_fresh(qp, 100).unwrap();
            // Solve another problem of the same shape on this thread's solver, then this one.
            let other = &qps[(i + 1) % qps.len()];
            other.constrained(100).unwrap();
            let reused = qp.constrained(100).unwrap();
            assert_eq!(
                fresh.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                reused.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                "problem {i}"
            );
        }
    }
}
