//! One control step of physics for a block of envs, in lanes.
//!
//! The (env, vehicle) pairs of the block's running envs are laid out env-major and cut into
//! groups of N lanes (so a single env's vehicles share a vector, and many envs fill every
//! lane); each group is stepped through the substeps with the scenario-wide model. After each
//! substep an env whose any vehicle failed (non-finite, pitch singularity) keeps its last good
//! state and is flagged; the others commit. Lanes are independent, so the result of a lane is
//! the same whatever the block, the grouping, N or the instruction set.

use super::flow::{clock, velocity};
use super::lanes::{L, M};
use super::vehicle::{LaneVehicle, Terms, derivative};
use crate::actuation::Actuator;
use crate::data::EnvState;
use crate::scenario::Scenario;
use crate::state::{Status, VehicleState};

/// The per-phase lane parameters of a scenario for lane width N: a group starting at a
/// flattened (env-major) index ≡ φ (mod V) has lane i flying vehicle (φ + i) mod V.
#[derive(Debug, Clone)]
pub struct LaneModel<const N: usize> {
    pub terms: Terms,
    pub phases: Vec<LaneVehicle<N>>,
}

impl<const N: usize> LaneModel<N> {
    pub fn new(sc: &Scenario) -> Self {
        let mut terms = Terms::of(&sc.models, sc.config.workspace.free_surface);
        terms.fin_control = sc.actuator.has_fins();
        let v = sc.num_vehicles();
        let phases = (0..v)
            .map(|phase| {
                let models = std::array::from_fn(|i| &sc.models[(phase + i) % v]);
                LaneVehicle::new(models, &terms)
            })
            .collect();
        Self { terms, phases }
    }
}

/// A group of N lanes through one control step.
#[derive(Debug, Clone)]
struct Group<const N: usize> {
    /// Block-local env index and vehicle of each lane; `None` for padding.
    lanes: [Option<(usize, usize)>; N],
    phase: usize,
    eta: [L<N>; 6],
    nu: [L<N>; 6],
    thrust: [L<N>; 3],
    tau: [L<N>; 6],
    fins: [L<N>; 4],
    cmd: [L<N>; 6],
    scale: L<N>,
    /// Each lane's last cell of a gridded flow (empty for the other flows).
    cells: Vec<crate::grid::CellCache>,
}

/// Actuator output per lane: the applied wrench and the new thrust state.
#[inline(always)]
fn actuate<const N: usize>(
    act: &Actuator,
    lag: (f64, f64),
    cmd: &[L<N>; 6],
    thrust: &mut [L<N>; 3],
) -> [L<N>; 6] {
    match act {
        Actuator::Wrench { limit } => {
            let mut tau = [L::ZERO; 6];
            for k in 0..6 {
                tau[k] = cmd[k].clamp(L::splat(-limit[k]), L::splat(limit[k]));
            }
            tau
        }
        Actuator::Thrusters { b, max, .. } => {
            let (decay, mean) = lag;
            let mut avg = [L::ZERO; 3];
            for k in 0..3 {
                let u = cmd[k].clamp(L::splat(-max), L::splat(*max));
                avg[k] = u + (thrust[k] - u) * mean;
                thrust[k] = u + (thrust[k] - u) * decay;
            }
            let mut tau = [L::ZERO; 6];
            for r in 0..6 {
                tau[r] = avg[0] * b[r][0] + avg[1] * b[r][1] + avg[2] * b[r][2];
            }
            tau
        }
        Actuator::PropellerFins {
            max_thrust,
            max_reverse,
            ..
        } => {
            let (decay, mean) = lag;
            let u = cmd[0].clamp(L::splat(-max_reverse), L::splat(*max_thrust));
            let avg = u + (thrust[0] - u) * mean;
            thrust[0] = u + (thrust[0] - u) * decay;
            let mut tau = [L::ZERO; 6];
            tau[0] = avg;
            tau
        }
    }
}

/// One physics step of every lane's fins (the scalar servo model lane by lane: the same bits
/// as the reference physics).
#[inline(always)]
fn move_fins<const N: usize>(act: &Actuator, cmd: &[L<N>; 6], fins: &mut [L<N>; 4], dt: f64) {
    if !act.has_fins() {
        return;
    }
    for i in 0..N {
        let mut f = [fins[0].0[i], fins[1].0[i], fins[2].0[i], fins[3].0[i]];
        let c = [
            cmd[0].0[i],
            cmd[1].0[i],
            cmd[2].0[i],
            cmd[3].0[i],
            cmd[4].0[i],
        ];
        act.move_fins(&c, &mut f, dt);
        for k in 0..4 {
            fins[k].0[i] = f[k];
        }
    }
}

/// Why lanes failed a substep: a singular stage, a non-finite result, a singular end.
#[derive(Debug, Clone, Copy)]
struct Failures<const N: usize> {
    stage_singular: M<N>,
    non_finite: M<N>,
    end_singular: M<N>,
}

impl<const N: usize> Failures<N> {
    fn any(&self, i: usize) -> bool {
        self.stage_singular.0[i] || self.non_finite.0[i] || self.end_singular.0[i]
    }
    /// The scalar model's order: a singular stage, then a non-finite result, then the end.
    fn status(&self, i: usize) -> Status {
        if self.stage_singular.0[i] {
            Status::PitchSingularity
        } else if self.non_finite.0[i] {
            Status::NonFinite
        } else {
            Status::PitchSingularity
        }
    }
}

#[inline(always)]
fn pos<const N: usize>(e: &[L<N>; 6]) -> [L<N>; 3] {
    [e[0], e[1], e[2]]
}

/// x + s d.
#[inline(always)]
fn add<const N: usize>(x: &[L<N>; 6], d: &[L<N>; 6], s: f64) -> [L<N>; 6] {
    let mut o = *x;
    for k in 0..6 {
        o[k] += d[k] * s;
    }
    o
}

/// A group's state before a substep: pose, velocity, thrust, wrench, fin deflections.
type Backup<const N: usize> = ([L<N>; 6], [L<N>; 6], [L<N>; 3], [L<N>; 6], [L<N>; 4]);

/// One RK4 substep of a group: the new state and the lanes that failed.
#[inline(always)]
#[allow(clippy::type_complexity)]
fn rk4<const N: usize>(
    sc: &Scenario,
    p: &LaneVehicle<N>,
    terms: &Terms,
    g: &mut Group<N>,
    tau: &[L<N>; 6],
    t: L<N>,
    dt: f64,
    gm: &[L<N>; 4],
    dist: &[[L<N>; 3]; 3],
) -> ([L<N>; 6], [L<N>; 6], Failures<N>) {
    let h = 0.5 * dt;
    let flow = &sc.flow;
    let clocks = [clock(flow, t), clock(flow, t + h), clock(flow, t + dt)];
    let (eta, nu) = (&g.eta, &g.nu);
    // The four stages as one loop (one copy of the model in the code, not four): stage k
    // starts from the state advanced by the previous stage's rates.
    let steps = [0.0, h, h, dt];
    let clock_of = [0usize, 1, 1, 2];
    let mut de = [[L::ZERO; 6]; 4];
    let mut dn = [[L::ZERO; 6]; 4];
    let mut singular = M([false; N]);
    let mut previous: Option<([L<N>; 3], [L<N>; 3])> = None;
    for k in 0..4 {
        let (eta_k, nu_k) = if k == 0 {
            (*eta, *nu)
        } else {
            (
                add(eta, &de[k - 1], steps[k]),
                add(nu, &dn[k - 1], steps[k]),
            )
        };
        // Stages 2 and 3 share their time: in a rasterised field, if every lane is still in
        // its raster cell the current is the same (bit for bit), so it is not evaluated again.
        let here = pos(&eta_k);
        let vc = match previous {
            Some((p2, v2)) if k == 2 && super::flow::same_cells(flow, &p2, &here) => v2,
            _ => velocity(flow, here, &clocks[clock_of[k]], gm, g.scale, &mut g.cells),
        };
        previous = Some((here, vc));
        let (e, n, s) = derivative(p, terms, &eta_k, &nu_k, tau, vc, dist[clock_of[k]], &g.fins);
        de[k] = e;
        dn[k] = n;
        singular = singular.or(s);
    }
    let [e1, e2, e3, e4] = de;
    let [n1, n2, n3, n4] = dn;
    let w = dt / 6.0;
    let mut new_eta = *eta;
    let mut new_nu = *nu;
    let mut finite = M([true; N]);
    for k in 0..6 {
        new_eta[k] += (e1[k] + e2[k] * 2.0 + e3[k] * 2.0 + e4[k]) * w;
        new_nu[k] += (n1[k] + n2[k] * 2.0 + n3[k] * 2.0 + n4[k]) * w;
        finite = finite.and(new_eta[k].finite()).and(new_nu[k].finite());
    }
    let (_, end_c) = super::math::sin_cos(new_eta[4]);
    let end_singular = end_c
        .abs()
        .lt(L::splat(crate::kinematics::PITCH_SINGULARITY_COS));
    let failures = Failures {
        stage_singular: singular,
        non_finite: finite.invert(),
        end_singular,
    };
    (new_eta, new_nu, failures)
}

/// The physics of one control step for the running envs of a block (their commands in
/// `EnvState::commands`, their disturbance series evaluated in `EnvState::dist_series`).
#[inline(always)]
pub fn physics<const N: usize>(
    sc: &Scenario,
    model: &LaneModel<N>,
    envs: &mut [EnvState],
    vehicles: &mut [VehicleState],
) {
    let nv = sc.num_vehicles();
    let na = sc.actuator.action_dim();
    let dt = sc.physics_dt();
    let lag = match &sc.actuator {
        Actuator::Thrusters { tau, .. } | Actuator::PropellerFins { tau, .. } => {
            crate::actuation::lag_factors(*tau, dt)
        }
        Actuator::Wrench { .. } => (0.0, 0.0),
    };
    // Lay out the running envs' vehicles, env-major, in groups of N.
    let running: Vec<usize> = (0..envs.len())
        .filter(|&e| envs[e].status == Status::Running)
        .collect();
    if running.is_empty() {
        return;
    }
    let total = running.len() * nv;
    let mut groups: Vec<Group<N>> = Vec::with_capacity(total.div_ceil(N));
    for start in (0..total).step_by(N) {
        let lanes: [Option<(usize, usize)>; N] = std::array::from_fn(|i| {
            let f = start + i;
            (f < total).then(|| (running[f / nv], f % nv))
        });
        // Padding lanes copy the group's first lane (finite, never committed).
        let src = |i: usize| lanes[i].unwrap_or(lanes[0].expect("a group has a real lane"));
        let field = |f: &dyn Fn(&VehicleState) -> f64| -> L<N> {
            let mut l = [0.0; N];
            for i in 0..N {
                let (e, v) = src(i);
                l[i] = f(&vehicles[e * nv + v]);
            }
            L(l)
        };
        let cmd: [L<N>; 6] = std::array::from_fn(|k| {
            let mut l = [0.0; N];
            if k < na {
                for i in 0..N {
                    let (e, v) = src(i);
                    l[i] = envs[e].commands[v * na + k];
                }
            }
            L(l)
        });
        let mut scale = [0.0; N];
        for i in 0..N {
            scale[i] = envs[src(i).0].episode.flow_scale;
        }
        groups.push(Group {
            lanes,
            phase: start % nv,
            eta: std::array::from_fn(|k| field(&|s| s.eta[k])),
            nu: std::array::from_fn(|k| field(&|s| s.nu[k])),
            thrust: std::array::from_fn(|k| field(&|s| s.thrust[k])),
            tau: std::array::from_fn(|k| field(&|s| s.tau[k])),
            fins: std::array::from_fn(|k| field(&|s| s.fins[k])),
            cmd,
            scale: L(scale),
            cells: if sc.flow.grid().is_some() {
                vec![crate::grid::CellCache::default(); N]
            } else {
                Vec::new()
            },
        });
    }
    let mut alive: Vec<bool> = vec![true; envs.len()];
    let mut failed_at: Vec<Option<(usize, Status)>> = vec![None; envs.len()];
    let steps0: Vec<u64> = envs.iter().map(|e| e.step).collect();
    let dist_len = sc.disturbance.as_ref().map(|_| 2 * sc.substeps + 1);
    // Each substep writes the new state into the groups and keeps the old one aside; the lanes
    // of an env that failed get their old state back (rare), the others keep the new.
    let mut backup: Vec<Backup<N>> = Vec::with_capacity(groups.len());
    let mut fails: Vec<(usize, Failures<N>)> = Vec::new();
    for s in 0..sc.substeps {
        backup.clear();
        fails.clear();
        for (gi, g) in groups.iter_mut().enumerate() {
            let p = &model.phases[g.phase];
            let lane = |i: usize| g.lanes[i].unwrap_or(g.lanes[0].expect("real lane"));
            let mut t = [0.0; N];
            let mut gm: [[f64; N]; 4] = [[0.0; N]; 4];
            let mut dist: [[[f64; N]; 3]; 3] = [[[0.0; N]; 3]; 3];
            for i in 0..N {
                let (e, v) = lane(i);
                t[i] = (steps0[e] + s as u64) as f64 * dt;
                for k in 0..4 {
                    gm[k][i] = envs[e].flow_state[k];
                }
                if let Some(len) = dist_len {
                    let series = &envs[e].dist_series[v * len * 3..(v + 1) * len * 3];
                    for (stage, half) in [(0usize, 2 * s), (1, 2 * s + 1), (2, 2 * s + 2)] {
                        for k in 0..3 {
                            dist[stage][k][i] = series[half * 3 + k];
                        }
                    }
                }
            }
            let gm: [L<N>; 4] = gm.map(L);
            let dist: [[L<N>; 3]; 3] = dist.map(|d| d.map(L));
            let mut thrust = g.thrust;
            let tau = actuate(&sc.actuator, lag, &g.cmd, &mut thrust);
            let old_fins = g.fins;
            move_fins(&sc.actuator, &g.cmd, &mut g.fins, dt);
            let (eta, nu, fail) = rk4(sc, p, &model.terms, g, &tau, L(t), dt, &gm, &dist);
            backup.push((g.eta, g.nu, g.thrust, g.tau, old_fins));
            g.eta = eta;
            g.nu = nu;
            g.thrust = thrust;
            g.tau = tau;
            if (0..N).any(|i| g.lanes[i].is_some() && fail.any(i)) {
                fails.push((gi, fail));
            }
        }
        // An env fails if any of its vehicles does; it keeps its last good state.
        for &(gi, fail) in &fails {
            let g = &groups[gi];
            for i in 0..N {
                if let Some((e, v)) = g.lanes[i] {
                    if alive[e] && fail.any(i) {
                        alive[e] = false;
                        failed_at[e] = Some((v, fail.status(i)));
                    }
                }
            }
        }
        let restore = running.iter().any(|&e| !alive[e]);
        if restore {
            for (g, old) in groups.iter_mut().zip(&backup) {
                let mut back = [false; N];
                for i in 0..N {
                    back[i] = g.lanes[i].is_some_and(|(e, _)| !alive[e]);
                }
                let back = M(back);
                for k in 0..6 {
                    g.eta[k] = back.select(old.0[k], g.eta[k]);
                    g.nu[k] = back.select(old.1[k], g.nu[k]);
                    g.tau[k] = back.select(old.3[k], g.tau[k]);
                }
                for k in 0..3 {
                    g.thrust[k] = back.select(old.2[k], g.thrust[k]);
                }
                for k in 0..4 {
                    g.fins[k] = back.select(old.4[k], g.fins[k]);
                }
            }
        }
        for &e in &running {
            if alive[e] {
                let env = &mut envs[e];
                env.step += 1;
                if sc.flow.is_stochastic() {
                    env.advance_current(&sc.flow, dt);
                }
            } else if let Some((v, status)) = failed_at[e].take() {
                envs[e].status = status;
                envs[e].failed_vehicle = Some(v);
            }
        }
        // Frozen envs stop here; later substeps neither change nor re-flag them.
        for &e in &running {
            if envs[e].status != Status::Running {
                alive[e] = false;
            }
        }
    }
    // Write the lanes back.
    for g in &groups {
        for i in 0..N {
            if let Some((e, v)) = g.lanes[i] {
                let st = &mut vehicles[e * nv + v];
                for k in 0..6 {
                    st.eta[k] = g.eta[k].0[i];
                    st.nu[k] = g.nu[k].0[i];
                    st.tau[k] = g.tau[k].0[i];
                }
                for k in 0..3 {
                    st.thrust[k] = g.thrust[k].0[i];
                }
                for k in 0..4 {
                    st.fins[k] = g.fins[k].0[i];
                }
            }
        }
    }
}
