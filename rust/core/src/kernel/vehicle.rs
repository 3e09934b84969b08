//! The vehicle model of `vehicle.rs`, written for lanes: the same equations (docs/model.md),
//! every lane a vehicle with its own parameters, every model term the scenario uses computed
//! for every lane (a lane whose vehicle lacks a term gets zero coefficients), so a lane's
//! arithmetic never depends on which vehicles share its vector.

use super::lanes::{L, M};
use super::math::{acos, sin_cos};
use crate::kinematics::PITCH_SINGULARITY_COS;
use crate::vehicle::VehicleModel;

/// Which optional model terms a scenario's vehicles use (the union over its vehicles), and the
/// entries of M⁻¹ that are not zero in any of them.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::struct_excessive_bools)]
pub struct Terms {
    pub fins: usize,
    pub strips: usize,
    pub hull_lift: bool,
    pub fade: bool,
    pub quad_couplings: bool,
    /// Some vehicle drops the Munk terms.
    pub munk_off: bool,
    pub free_surface: bool,
    /// The fins are deflected (propeller-and-fins actuation).
    pub fin_control: bool,
    /// Non-zero pattern of M⁻¹ (row-major) and of the rigid-body inertia about the origin.
    pub m_inv_nz: [[bool; 6]; 6],
    pub inertia_nz: [[bool; 3]; 3],
}

impl Terms {
    pub fn of(models: &[VehicleModel], free_surface: bool) -> Self {
        let mut t = Self {
            fins: 0,
            strips: 0,
            hull_lift: false,
            fade: false,
            quad_couplings: false,
            munk_off: false,
            free_surface,
            fin_control: false,
            m_inv_nz: [[false; 6]; 6],
            inertia_nz: [[false; 3]; 3],
        };
        for m in models {
            let f = m.fast();
            t.fins = t.fins.max(f.fins.len());
            t.strips = t.strips.max(f.crossflow.as_ref().map_or(0, |c| c.2.len()));
            t.hull_lift |= f.hull.is_some();
            t.fade |= f.fade > 0.0;
            let q = f.quad_couple;
            t.quad_couplings |= [q.y_rr, q.z_qq, q.m_ww, q.n_vv].iter().any(|x| *x != 0.0);
            t.munk_off |= !f.munk;
            for i in 0..6 {
                for j in 0..6 {
                    t.m_inv_nz[i][j] |= f.m_inv[i][j] != 0.0;
                }
            }
            for i in 0..3 {
                for j in 0..3 {
                    t.inertia_nz[i][j] |= f.inertia[i][j] != 0.0;
                }
            }
        }
        t
    }
}

/// Per-lane vehicle parameters.
#[derive(Debug, Clone)]
pub struct LaneVehicle<const N: usize> {
    pub mass: L<N>,
    pub r_g: [L<N>; 3],
    pub inertia: [[L<N>; 3]; 3],
    pub added: [L<N>; 6],
    pub m_inv: [[L<N>; 6]; 6],
    pub d_diag: [L<N>; 6],
    pub d_couple: [L<N>; 4],
    pub d_quad: [L<N>; 6],
    pub quad_couple: [L<N>; 4],
    pub fade: L<N>,
    /// ½ρS, C_Lα, C_D0, 1/(π e AR); zero for lanes without hull lift.
    pub hull: [L<N>; 4],
    /// ½ρ T C_d and strip length per lane; strip centres per strip.
    pub crossflow_k: L<N>,
    pub crossflow_dx: L<N>,
    pub strips: Vec<L<N>>,
    /// Fins: position, unit normal, lift constant (zero for missing fins).
    pub fin_pos: Vec<[L<N>; 3]>,
    pub fin_normal: Vec<[L<N>; 3]>,
    pub fin_lift: Vec<L<N>>,
    /// Lanes that keep the Munk terms.
    pub munk: M<N>,
    pub weight: L<N>,
    pub buoyancy: L<N>,
    pub r_b: [L<N>; 3],
    pub radius: L<N>,
}

impl<const N: usize> LaneVehicle<N> {
    /// Lane i flies `models[i]`.
    pub fn new(models: [&VehicleModel; N], terms: &Terms) -> Self {
        let s = |f: &dyn Fn(&VehicleModel) -> f64| {
            let mut l = [0.0; N];
            for i in 0..N {
                l[i] = f(models[i]);
            }
            L(l)
        };
        let arr3 = |f: &dyn Fn(&VehicleModel, usize) -> f64| -> [L<N>; 3] {
            std::array::from_fn(|k| s(&|m| f(m, k)))
        };
        let arr6 = |f: &dyn Fn(&VehicleModel, usize) -> f64| -> [L<N>; 6] {
            std::array::from_fn(|k| s(&|m| f(m, k)))
        };
        let mut munk = [true; N];
        for i in 0..N {
            munk[i] = models[i].fast().munk;
        }
        Self {
            mass: s(&|m| m.mass),
            r_g: arr3(&|m, k| m.fast().r_g[k]),
            inertia: std::array::from_fn(|i| {
                std::array::from_fn(|j| s(&|m| m.fast().inertia[i][j]))
            }),
            added: arr6(&|m, k| m.fast().added[k]),
            m_inv: std::array::from_fn(|i| std::array::from_fn(|j| s(&|m| m.fast().m_inv[i][j]))),
            d_diag: arr6(&|m, k| m.fast().d_diag[k]),
            d_couple: std::array::from_fn(|k| s(&|m| m.fast().d_couple[k])),
            d_quad: arr6(&|m, k| m.fast().d_quad[k]),
            quad_couple: {
                let q = |m: &VehicleModel| m.fast().quad_couple;
                [
                    s(&|m| q(m).y_rr),
                    s(&|m| q(m).z_qq),
                    s(&|m| q(m).m_ww),
                    s(&|m| q(m).n_vv),
                ]
            },
            fade: s(&|m| m.fast().fade),
            hull: std::array::from_fn(|k| s(&|m| m.fast().hull.map_or(0.0, |h| h[k]))),
            crossflow_k: s(&|m| m.fast().crossflow.as_ref().map_or(0.0, |c| c.0)),
            crossflow_dx: s(&|m| m.fast().crossflow.as_ref().map_or(0.0, |c| c.1)),
            strips: (0..terms.strips)
                .map(|j| {
                    s(&|m| {
                        m.fast()
                            .crossflow
                            .as_ref()
                            .and_then(|c| c.2.get(j).copied())
                            .unwrap_or(0.0)
                    })
                })
                .collect(),
            fin_pos: (0..terms.fins)
                .map(|j| arr3(&|m, k| m.fast().fins.get(j).map_or(0.0, |f| f.position[k])))
                .collect(),
            fin_normal: (0..terms.fins)
                .map(|j| arr3(&|m, k| m.fast().fins.get(j).map_or(0.0, |f| f.normal[k])))
                .collect(),
            fin_lift: (0..terms.fins)
                .map(|j| s(&|m| m.fast().fins.get(j).map_or(0.0, |f| f.lift_constant)))
                .collect(),
            munk: M(munk),
            weight: s(&|m| m.weight),
            buoyancy: s(&|m| m.buoyancy),
            r_b: arr3(&|m, k| m.r_b[k]),
            radius: s(&|m| 0.5 * m.params.diameter),
        }
    }
}

/// Rᵀ x.
#[inline(always)]
fn transpose_times<const N: usize>(r: &[[L<N>; 3]; 3], x: [L<N>; 3]) -> [L<N>; 3] {
    [
        r[0][0] * x[0] + r[1][0] * x[1] + r[2][0] * x[2],
        r[0][1] * x[0] + r[1][1] * x[1] + r[2][1] * x[2],
        r[0][2] * x[0] + r[1][2] * x[1] + r[2][2] * x[2],
    ]
}

#[inline(always)]
fn cross<const N: usize>(a: [L<N>; 3], b: [L<N>; 3]) -> [L<N>; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Sines and cosines of the Euler angles, and the rotation body → inertial.
#[derive(Debug, Clone, Copy)]
pub struct LaneAttitude<const N: usize> {
    pub sphi: L<N>,
    pub cphi: L<N>,
    pub sth: L<N>,
    pub cth: L<N>,
    pub r: [[L<N>; 3]; 3],
}

impl<const N: usize> LaneAttitude<N> {
    #[inline(always)]
    pub fn new(phi: L<N>, theta: L<N>, psi: L<N>) -> Self {
        let (sphi, cphi) = sin_cos(phi);
        let (sth, cth) = sin_cos(theta);
        let (spsi, cpsi) = sin_cos(psi);
        let r = [
            [
                cpsi * cth,
                -spsi * cphi + cpsi * sth * sphi,
                spsi * sphi + cpsi * cphi * sth,
            ],
            [
                spsi * cth,
                cpsi * cphi + sphi * sth * spsi,
                -cpsi * sphi + sth * spsi * cphi,
            ],
            [-sth, cth * sphi, cth * cphi],
        ];
        Self {
            sphi,
            cphi,
            sth,
            cth,
            r,
        }
    }

    /// Lanes at the pitch singularity (|cos θ| below the threshold).
    #[inline(always)]
    pub fn singular(&self) -> M<N> {
        self.cth.abs().lt(L::splat(PITCH_SINGULARITY_COS))
    }
}

/// Fraction of the hull under the surface (see `VehicleModel::submerged_fraction`).
#[inline(always)]
fn submerged<const N: usize>(z: L<N>, radius: L<N>) -> L<N> {
    let deep = z.ge(radius);
    let dry = z.le(-radius);
    if deep.all() {
        return L::ONE;
    }
    let c = (-z / radius).clamp(L::splat(-1.0), L::ONE);
    let frac = (acos(c) - c * (L::ONE - c * c).sqrt()) * (1.0 / std::f64::consts::PI);
    deep.select(L::ONE, dry.select(L::ZERO, frac))
}

/// (η̇, ν̇) of every lane for pose `eta`, body velocity `nu`, control wrench `tau`, inertial
/// water velocity `vc` and inertial disturbance force `dist`; and the lanes whose attitude is
/// singular.
#[inline(always)]
pub fn derivative<const N: usize>(
    p: &LaneVehicle<N>,
    terms: &Terms,
    eta: &[L<N>; 6],
    nu: &[L<N>; 6],
    tau: &[L<N>; 6],
    vc: [L<N>; 3],
    dist: [L<N>; 3],
    fins: &[L<N>; 4],
) -> ([L<N>; 6], [L<N>; 6], M<N>) {
    let att = LaneAttitude::new(eta[3], eta[4], eta[5]);
    let r = &att.r;
    // ν_c1 = Rᵀ v_c; the disturbance in body axes likewise.
    let nu_c1 = transpose_times(r, vc);
    let d_body = transpose_times(r, dist);
    let m = p.mass;
    let v = [nu[0], nu[1], nu[2]];
    let w = [nu[3], nu[4], nu[5]];
    let vr = [v[0] - nu_c1[0], v[1] - nu_c1[1], v[2] - nu_c1[2]];
    // C_RB(ν) ν
    let wxv = cross(w, v);
    let wxwxr = cross(w, cross(w, p.r_g));
    let rxwxv = cross(p.r_g, wxv);
    let i = &p.inertia;
    let inz = &terms.inertia_nz;
    let mut iw = [L::ZERO; 3];
    for a in 0..3 {
        let mut acc = L::ZERO;
        for b in 0..3 {
            if inz[a][b] {
                acc += i[a][b] * w[b];
            }
        }
        iw[a] = acc;
    }
    let wxiw = cross(w, iw);
    // C_A(ν_r) ν_r, optionally without the Munk entries.
    let ad = &p.added;
    let a1 = [ad[0] * vr[0], ad[1] * vr[1], ad[2] * vr[2]];
    let a2 = [ad[3] * w[0], ad[4] * w[1], ad[5] * w[2]];
    let mut wxa1 = cross(w, a1);
    let mut vrxa1 = cross(vr, a1);
    if terms.munk_off {
        let keep = p.munk;
        let reduced = [L::ZERO, -w[0] * a1[2], w[0] * a1[1]];
        for k in 0..3 {
            wxa1[k] = keep.select(wxa1[k], reduced[k]);
        }
        vrxa1[1] = keep.select(vrxa1[1], L::ZERO);
        vrxa1[2] = keep.select(vrxa1[2], L::ZERO);
    }
    let wxa2 = cross(w, a2);
    // M_A ν̇_c with ν̇_c = −ω × ν_c1.
    let nuc_dot = cross(nu_c1, w);
    // Damping.
    let nur = [vr[0], vr[1], vr[2], w[0], w[1], w[2]];
    let mut damp = [L::ZERO; 6];
    for k in 0..6 {
        damp[k] = p.d_diag[k] * nur[k] + p.d_quad[k] * nur[k].abs() * nur[k];
    }
    if terms.fade {
        let ur = (vr[0] * vr[0] + vr[1] * vr[1] + vr[2] * vr[2]).sqrt();
        let fade = super::math::exp(-p.fade * ur);
        let keep = L::ONE - fade;
        damp[0] -= keep * p.d_diag[0] * nur[0];
        damp[1] -= keep * p.d_diag[1] * nur[1];
    }
    damp[1] += p.d_couple[0] * nur[5];
    damp[2] += p.d_couple[1] * nur[4];
    damp[4] += p.d_couple[2] * nur[2];
    damp[5] += p.d_couple[3] * nur[1];
    if terms.quad_couplings {
        let qc = &p.quad_couple;
        damp[1] -= qc[0] * nur[5].abs() * nur[5];
        damp[2] -= qc[1] * nur[4].abs() * nur[4];
        damp[4] -= qc[2] * nur[2].abs() * nur[2];
        damp[5] -= qc[3] * nur[1].abs() * nur[1];
    }
    if terms.hull_lift {
        let [half_rho_s, cla, cd0, induced] = p.hull;
        let h = (vr[0] * vr[0] + vr[2] * vr[2]).sqrt();
        let flowing = h.gt(L::ZERO);
        let hs = flowing.select(h, L::ONE);
        let u2 = vr[0] * vr[0] + vr[1] * vr[1] + vr[2] * vr[2];
        let (cu, cw) = (vr[0] / hs, vr[2] / hs);
        let cl = cla * cw * cu.abs();
        let drag = half_rho_s * (cd0 + cl * cl * induced) * u2;
        let lift = half_rho_s * cl * u2;
        let sign = vr[0].lt(L::ZERO).select(L::splat(-1.0), L::ONE);
        damp[0] += flowing.select(drag * cu - lift * cw * sign, L::ZERO);
        damp[2] += flowing.select(drag * cw + lift * cu.abs(), L::ZERO);
    }
    for &x in &p.strips {
        let vl = vr[1] + x * w[2];
        let df = p.crossflow_k * vl.abs() * vl * p.crossflow_dx;
        damp[1] += df;
        damp[5] += x * df;
    }
    for f in 0..p.fin_lift.len() {
        let pos = p.fin_pos[f];
        let n = p.fin_normal[f];
        let vf = cross(w, pos);
        let vf = [vr[0] + vf[0], vr[1] + vf[1], vr[2] + vf[2]];
        let mut wn = vf[0] * n[0] + vf[1] * n[1] + vf[2] * n[2];
        if terms.fin_control && f < fins.len() {
            wn -= fins[f] * vf[0];
        }
        let mag = p.fin_lift[f] * vf[0].abs() * wn;
        let force = [mag * n[0], mag * n[1], mag * n[2]];
        let moment = cross(pos, force);
        for k in 0..3 {
            damp[k] += force[k];
            damp[k + 3] += moment[k];
        }
    }
    // Restoring forces with the free surface.
    let b = if terms.free_surface {
        p.buoyancy * submerged(eta[2], p.radius)
    } else {
        p.buoyancy
    };
    let wt = p.weight;
    let (sphi, cphi, sth, cth) = (att.sphi, att.cphi, att.sth, att.cth);
    let wb = wt - b;
    let xm = p.r_g[0] * wt - p.r_b[0] * b;
    let ym = p.r_g[1] * wt - p.r_b[1] * b;
    let zm = p.r_g[2] * wt - p.r_b[2] * b;
    let g = [
        wb * sth,
        -wb * cth * sphi,
        -wb * cth * cphi,
        -ym * cth * cphi + zm * cth * sphi,
        zm * sth + xm * cth * cphi,
        -xm * cth * sphi - ym * sth,
    ];
    let mut rhs = [L::ZERO; 6];
    for k in 0..3 {
        let t = tau[k] + d_body[k];
        rhs[k] = t - damp[k] - g[k] - m * (wxv[k] + wxwxr[k]) - wxa1[k] + ad[k] * nuc_dot[k];
        rhs[k + 3] =
            tau[k + 3] - damp[k + 3] - g[k + 3] - m * rxwxv[k] - wxiw[k] - vrxa1[k] - wxa2[k];
    }
    let nz = &terms.m_inv_nz;
    let mut nudot = [L::ZERO; 6];
    for a in 0..6 {
        let mut acc = L::ZERO;
        for c in 0..6 {
            if nz[a][c] {
                acc += p.m_inv[a][c] * rhs[c];
            }
        }
        nudot[a] = acc;
    }
    // Kinematics: ṗ = R ν₁, Θ̇ = T(Θ) ω.
    let singular = att.singular();
    let ct = singular.select(L::ONE, cth);
    let tt = sth / ct;
    let (pq, qq, rq) = (w[0], w[1], w[2]);
    let s_q_r = sphi * qq + cphi * rq;
    let deta = [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
        pq + s_q_r * tt,
        cphi * qq - sphi * rq,
        s_q_r / ct,
    ];
    (deta, nudot, singular)
}
