//! The 6-DOF Fossen vehicle model: rigid-body and added mass, Coriolis–centripetal terms,
//! linear and quadratic damping with couplings, restoring forces, on the velocity relative to
//! the water (see docs/model.md).

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::kinematics::{Attitude, skew};

/// Hydrodynamic coupling derivatives of the linear damping (Fossen/SNAME names).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DampingCouplings {
    /// Y_r: sway force per yaw rate (N·s).
    #[serde(default)]
    pub y_r: f64,
    /// Z_q: heave force per pitch rate (N·s).
    #[serde(default)]
    pub z_q: f64,
    /// M_w: pitch moment per heave velocity (N·s).
    #[serde(default)]
    pub m_w: f64,
    /// N_v: yaw moment per sway velocity (N·s).
    #[serde(default)]
    pub n_v: f64,
}

/// Quadratic damping couplings as hydrodynamic derivatives (force = derivative · |x| x), e.g.
/// Y_r|r| is the sway force per r|r|.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadraticCouplings {
    #[serde(default)]
    pub y_rr: f64,
    #[serde(default)]
    pub z_qq: f64,
    #[serde(default)]
    pub m_ww: f64,
    #[serde(default)]
    pub n_vv: f64,
}

/// Hull lift and drag in the vertical plane, the hull read as a low-aspect-ratio wing
/// (Fossen 2021, §8; the Python Vehicle Simulator's `forceLiftDrag`): with α = atan2(w_r, |u_r|)
/// and U_r the speed through the water, C_L = C_Lα sin α cos α, C_D = C_D0 + C_L²/(π e AR),
/// lift ½ρ S C_L U_r² normal to the flow and drag ½ρ S C_D U_r² against it, applied at the body
/// origin (no moment).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HullLift {
    /// Planform area S (m²).
    pub area: f64,
    /// Span b (m); AR = b²/S and C_Lα = π AR / (1 + √(1 + (AR/2)²)).
    pub span: f64,
    /// Zero-lift drag coefficient C_D0 (on S).
    pub cd0: f64,
    /// Oswald efficiency e of the induced drag.
    pub oswald: f64,
}

/// Cross-flow drag in sway and yaw by strip theory (Fossen 2021, §6.7; the Python Vehicle
/// Simulator's `crossFlowDrag`): Y = −Σ ½ρ T C_d |v_r + x r| (v_r + x r) dx, N = Σ x dY over
/// `strips` equal strips of the hull length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CrossFlowDrag {
    /// 2-D drag coefficient of a hull section.
    pub cd: f64,
    /// Section height (draft) T (m).
    pub draft: f64,
    #[serde(default = "d_strips")]
    pub strips: usize,
}

fn d_strips() -> usize {
    20
}

fn d_density() -> f64 {
    1026.0
}

/// A fixed fin: lift F = −c |u_a| w_n n at `position`, from the local flow velocity relative
/// to the water (axial component u_a, component w_n along the normal n). Small-angle lift at
/// zero deflection; it always opposes the flow through the fin, so it only dissipates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fin {
    /// Position in body axes (m), each component finite (within ±1e6 m).
    pub position: [f64; 3],
    /// Unit normal: the direction of the lift it produces (normalised on load; not zero).
    pub normal: [f64; 3],
    /// ½ ρ S C_Lα (N per rad per (m/s)²), finite and ≥ 0.
    pub lift_constant: f64,
}

/// A vehicle as data: everything the plant needs, in SI units, body axes about the body origin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Free-text name of the model ("LAUV", "REMUS 100").
    #[serde(default)]
    pub name: String,
    /// Where the numbers come from.
    #[serde(default)]
    pub source: String,
    /// Hull length (m), used for collision radii and drawing.
    pub length: f64,
    /// Hull diameter (m).
    pub diameter: f64,
    /// Rigid-body mass m (kg).
    pub mass: f64,
    /// Weight W (N).
    pub weight: f64,
    /// Buoyancy B (N).
    pub buoyancy: f64,
    /// Centre of gravity r_g in body axes (m).
    pub center_of_gravity: [f64; 3],
    /// Centre of buoyancy r_b in body axes (m).
    #[serde(default)]
    pub center_of_buoyancy: [f64; 3],
    /// Rigid-body moments of inertia about the body origin [Ixx, Iyy, Izz] (kg·m²).
    pub inertia: [f64; 3],
    /// Products of inertia [Ixy, Ixz, Iyz] (kg·m²).
    #[serde(default)]
    pub inertia_products: [f64; 3],
    /// Added mass diagonal [X_u̇, Y_v̇, Z_ẇ, K_ṗ, M_q̇, N_ṙ] as positive masses/inertias.
    pub added_mass: [f64; 6],
    /// Linear damping diagonal (positive = dissipative), N·s/m and N·m·s.
    pub linear_damping: [f64; 6],
    /// Linear damping couplings as hydrodynamic derivatives.
    #[serde(default)]
    pub linear_damping_couplings: DampingCouplings,
    /// Quadratic damping diagonal (≥ 0): force −d |ν_r| ν_r.
    pub quadratic_damping: [f64; 6],
    /// Fixed fins (lifting surfaces), e.g. the LAUV's four tail fins.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fins: Vec<Fin>,
    /// Quadratic damping couplings (derivatives), e.g. UUV Simulator's LAUV Y_r|r| = 0.3.
    #[serde(default, skip_serializing_if = "is_zero_quad")]
    pub quadratic_damping_couplings: QuadraticCouplings,
    /// Surge and sway linear damping fade with speed: × exp(−fade · U_r), fade in s/m (Fossen's
    /// REMUS model: 3, "linear damping vanishes at high speed"); 0 for constant damping.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub linear_damping_fade: f64,
    /// Hull lift and drag in the vertical plane (replaces surge quadratic drag when given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hull_lift: Option<HullLift>,
    /// Strip-theory cross-flow drag in sway and yaw.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crossflow_drag: Option<CrossFlowDrag>,
    /// Water density ρ (kg/m³) for the hull-lift and cross-flow terms.
    #[serde(default = "d_density")]
    pub density: f64,
    /// Keep the added-mass Coriolis terms that make the Munk moment (Z_ẇ − X_u̇)uw,
    /// (X_u̇ − Y_v̇)uv and their u·q, u·r force partners. Fossen's MSS / Python Vehicle
    /// Simulator models drop these eight entries of C_A (skew-symmetry is kept).
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub munk_moment: bool,
}

fn yes() -> bool {
    true
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_true(b: &bool) -> bool {
    *b
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_zero_quad(q: &QuadraticCouplings) -> bool {
    *q == QuadraticCouplings::default()
}

/// A validated vehicle with its mass matrix factorised.
#[derive(Debug, Clone)]
pub struct VehicleModel {
    pub params: VehicleParams,
    pub mass: f64,
    pub r_g: Vector3<f64>,
    pub r_b: Vector3<f64>,
    pub inertia: Matrix3<f64>,
    pub added_mass: Vector6<f64>,
    pub m_total: Matrix6<f64>,
    pub m_inv: Matrix6<f64>,
    pub d_lin: Matrix6<f64>,
    pub d_quad: Vector6<f64>,
    pub weight: f64,
    pub buoyancy: f64,
    /// Flat copies for the step loop.
    fast: Fast,
}

/// Plain-array copies of the constant matrices, for the hot paths (this file's scalar model
/// and the lane kernel).
#[derive(Debug, Clone)]
pub(crate) struct Fast {
    pub(crate) m_inv: [[f64; 6]; 6],
    pub(crate) inertia: [[f64; 3]; 3],
    pub(crate) r_g: [f64; 3],
    pub(crate) added: [f64; 6],
    pub(crate) d_diag: [f64; 6],
    /// D_lin[v,r], D_lin[w,q], D_lin[q,w], D_lin[r,v].
    pub(crate) d_couple: [f64; 4],
    pub(crate) d_quad: [f64; 6],
    /// Fins with unit normals.
    pub(crate) fins: Vec<Fin>,
    pub(crate) munk: bool,
    pub(crate) quad_couple: QuadraticCouplings,
    pub(crate) fade: f64,
    /// ½ρS, C_Lα, C_D0 and 1/(π e AR) of the hull lift.
    pub(crate) hull: Option<[f64; 4]>,
    /// ½ρ T C_d, strip length dx and the strip centres x_k.
    pub(crate) crossflow: Option<(f64, f64, Vec<f64>)>,
    /// Half the hull diameter (free surface).
    pub(crate) radius: f64,
}

#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn check_finite(field: &str, values: &[f64]) -> Result<(), ScenarioError> {
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(ScenarioError::invalid(
            field,
            format!("must be finite, got {v}"),
        ));
    }
    Ok(())
}

impl VehicleModel {
    /// Validate the data and build the model. `field` prefixes field names in errors.
    pub fn new(params: VehicleParams, field: &str) -> Result<Self, ScenarioError> {
        let f = |name: &str| format!("{field}.{name}");
        check_finite(&f("mass"), &[params.mass])?;
        check_finite(&f("weight"), &[params.weight])?;
        check_finite(&f("buoyancy"), &[params.buoyancy])?;
        check_finite(&f("length"), &[params.length, params.diameter])?;
        check_finite(&f("center_of_gravity"), &params.center_of_gravity)?;
        check_finite(&f("center_of_buoyancy"), &params.center_of_buoyancy)?;
        check_finite(&f("inertia"), &params.inertia)?;
        check_finite(&f("inertia_products"), &params.inertia_products)?;
        check_finite(&f("added_mass"), &params.added_mass)?;
        check_finite(&f("linear_damping"), &params.linear_damping)?;
        check_finite(&f("quadratic_damping"), &params.quadratic_damping)?;
        let c = params.linear_damping_couplings;
        check_finite(
            &f("linear_damping_couplings"),
            &[c.y_r, c.z_q, c.m_w, c.n_v],
        )?;
        if params.mass <= 0.0 {
            return Err(ScenarioError::invalid(
                f("mass"),
                format!("must be > 0 kg, got {}", params.mass),
            ));
        }
        if params.weight <= 0.0 {
            return Err(ScenarioError::invalid(
                f("weight"),
                format!("must be > 0 N, got {}", params.weight),
            ));
        }
        if params.buoyancy < 0.0 {
            return Err(ScenarioError::invalid(
                f("buoyancy"),
                format!("must be ≥ 0 N, got {}", params.buoyancy),
            ));
        }
        if params.length <= 0.0 || params.diameter <= 0.0 {
            return Err(ScenarioError::invalid(
                f("length"),
                "length and diameter must be > 0 m",
            ));
        }
        if let Some(i) = params.inertia.iter().position(|&v| v <= 0.0) {
            return Err(ScenarioError::invalid(
                f("inertia"),
                format!(
                    "moment of inertia [{i}] must be > 0, got {}",
                    params.inertia[i]
                ),
            ));
        }
        if let Some(i) = params.quadratic_damping.iter().position(|&v| v < 0.0) {
            return Err(ScenarioError::invalid(
                f("quadratic_damping"),
                format!(
                    "entry [{i}] must be ≥ 0 (dissipative), got {}",
                    params.quadratic_damping[i]
                ),
            ));
        }
        let m = params.mass;
        let r_g = Vector3::from(params.center_of_gravity);
        let r_b = Vector3::from(params.center_of_buoyancy);
        let [ixx, iyy, izz] = params.inertia;
        let [ixy, ixz, iyz] = params.inertia_products;
        let inertia = Matrix3::new(ixx, -ixy, -ixz, -ixy, iyy, -iyz, -ixz, -iyz, izz);
        let added_mass = Vector6::from(params.added_mass);
        let mut m_rb = Matrix6::zeros();
        let s_rg = skew(&r_g);
        m_rb.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() * m));
        m_rb.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-m * s_rg));
        m_rb.fixed_view_mut::<3, 3>(3, 0).copy_from(&(m * s_rg));
        m_rb.fixed_view_mut::<3, 3>(3, 3).copy_from(&inertia);
        let m_total = m_rb + Matrix6::from_diagonal(&added_mass);
        let Some(chol) = m_total.cholesky() else {
            return Err(ScenarioError::invalid(
                f("added_mass"),
                "the mass matrix M = M_RB + M_A is not positive definite \
                 (check mass, inertia, centre of gravity and added mass)",
            ));
        };
        let m_inv = chol.inverse();
        let mut d_lin = Matrix6::from_diagonal(&Vector6::from(params.linear_damping));
        d_lin[(1, 5)] = -c.y_r;
        d_lin[(2, 4)] = -c.z_q;
        d_lin[(4, 2)] = -c.m_w;
        d_lin[(5, 1)] = -c.n_v;
        let sym = (d_lin + d_lin.transpose()) * 0.5;
        let min_eig = sym.symmetric_eigenvalues().min();
        if min_eig < -1e-12 {
            return Err(ScenarioError::invalid(
                f("linear_damping"),
                format!(
                    "the linear damping (diagonal plus couplings) is not dissipative: \
                     its symmetric part has eigenvalue {min_eig:.4} < 0"
                ),
            ));
        }
        let mut fins = Vec::with_capacity(params.fins.len());
        for (i, fin) in params.fins.iter().enumerate() {
            let ff = format!("{field}.fins[{i}]");
            check_finite(&format!("{ff}.position"), &fin.position)?;
            check_finite(&format!("{ff}.normal"), &fin.normal)?;
            let len = fin.normal.iter().map(|x| x * x).sum::<f64>().sqrt();
            if len < 1e-9 {
                return Err(ScenarioError::invalid(
                    format!("{ff}.normal"),
                    "must not be zero",
                ));
            }
            if !(fin.lift_constant.is_finite() && fin.lift_constant >= 0.0) {
                return Err(ScenarioError::invalid(
                    format!("{ff}.lift_constant"),
                    format!("must be finite and ≥ 0, got {}", fin.lift_constant),
                ));
            }
            fins.push(Fin {
                normal: fin.normal.map(|x| x / len),
                ..*fin
            });
        }
        let q = params.quadratic_damping_couplings;
        check_finite(
            &f("quadratic_damping_couplings"),
            &[q.y_rr, q.z_qq, q.m_ww, q.n_vv],
        )?;
        if !(params.linear_damping_fade.is_finite() && params.linear_damping_fade >= 0.0) {
            return Err(ScenarioError::invalid(
                f("linear_damping_fade"),
                format!(
                    "must be finite and ≥ 0 s/m, got {}",
                    params.linear_damping_fade
                ),
            ));
        }
        if !(params.density.is_finite() && params.density > 0.0) {
            return Err(ScenarioError::invalid(
                f("density"),
                format!("must be finite and > 0 kg/m³, got {}", params.density),
            ));
        }
        let rho = params.density;
        let hull = match params.hull_lift {
            None => None,
            Some(h) => {
                for (name, v) in [("area", h.area), ("span", h.span), ("oswald", h.oswald)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(ScenarioError::invalid(
                            f(&format!("hull_lift.{name}")),
                            format!("must be finite and > 0, got {v}"),
                        ));
                    }
                }
                if !(h.cd0.is_finite() && h.cd0 >= 0.0) {
                    return Err(ScenarioError::invalid(
                        f("hull_lift.cd0"),
                        format!("must be finite and ≥ 0, got {}", h.cd0),
                    ));
                }
                let ar = h.span * h.span / h.area;
                let cla = std::f64::consts::PI * ar / (1.0 + (1.0 + 0.25 * ar * ar).sqrt());
                Some([
                    0.5 * rho * h.area,
                    cla,
                    h.cd0,
                    1.0 / (std::f64::consts::PI * h.oswald * ar),
                ])
            }
        };
        let crossflow = match params.crossflow_drag {
            None => None,
            Some(c) => {
                if !(c.cd.is_finite() && c.cd >= 0.0 && c.draft.is_finite() && c.draft > 0.0) {
                    return Err(ScenarioError::invalid(
                        f("crossflow_drag"),
                        "cd must be finite and ≥ 0, draft finite and > 0 m",
                    ));
                }
                if c.strips == 0 || c.strips > 1000 {
                    return Err(ScenarioError::invalid(
                        f("crossflow_drag.strips"),
                        format!("must be in 1..=1000, got {}", c.strips),
                    ));
                }
                let dx = params.length / c.strips as f64;
                let xs = (0..c.strips)
                    .map(|k| -0.5 * params.length + (k as f64 + 0.5) * dx)
                    .collect();
                Some((0.5 * rho * c.draft * c.cd, dx, xs))
            }
        };
        let mut fast = Fast {
            quad_couple: q,
            fade: params.linear_damping_fade,
            hull,
            crossflow,
            radius: 0.5 * params.diameter,
            munk: params.munk_moment,
            fins,
            m_inv: [[0.0; 6]; 6],
            inertia: [[0.0; 3]; 3],
            r_g: params.center_of_gravity,
            added: params.added_mass,
            d_diag: params.linear_damping,
            d_couple: [d_lin[(1, 5)], d_lin[(2, 4)], d_lin[(4, 2)], d_lin[(5, 1)]],
            d_quad: params.quadratic_damping,
        };
        for i in 0..6 {
            for j in 0..6 {
                fast.m_inv[i][j] = m_inv[(i, j)];
            }
        }
        for i in 0..3 {
            for j in 0..3 {
                fast.inertia[i][j] = inertia[(i, j)];
            }
        }
        Ok(Self {
            fast,
            mass: m,
            r_g,
            r_b,
            inertia,
            added_mass,
            m_total,
            m_inv,
            d_lin,
            d_quad: Vector6::from(params.quadratic_damping),
            weight: params.weight,
            buoyancy: params.buoyancy,
            params,
        })
    }

    /// The hot-path copies of the model's constants.
    pub(crate) fn fast(&self) -> &Fast {
        &self.fast
    }

    /// Kinetic energy ½ νᵀ M ν (rigid body plus added mass).
    pub fn kinetic_energy(&self, nu: &Vector6<f64>) -> f64 {
        0.5 * nu.dot(&(self.m_total * nu))
    }

    /// C_RB(ν) as a matrix (Fossen's linear-velocity-independent parametrisation).
    pub fn coriolis_rigid_body(&self, nu: &Vector6<f64>) -> Matrix6<f64> {
        let w = Vector3::new(nu[3], nu[4], nu[5]);
        let m = self.mass;
        let sw = skew(&w);
        let srg = skew(&self.r_g);
        let mut c = Matrix6::zeros();
        c.fixed_view_mut::<3, 3>(0, 0).copy_from(&(m * sw));
        c.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-m * sw * srg));
        c.fixed_view_mut::<3, 3>(3, 0).copy_from(&(m * srg * sw));
        c.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(-skew(&(self.inertia * w))));
        c
    }

    /// C_A(ν_r) as a matrix, for the diagonal added mass.
    pub fn coriolis_added_mass(&self, nu_r: &Vector6<f64>) -> Matrix6<f64> {
        let a = &self.added_mass;
        let a1 = Vector3::new(a[0] * nu_r[0], a[1] * nu_r[1], a[2] * nu_r[2]);
        let a2 = Vector3::new(a[3] * nu_r[3], a[4] * nu_r[4], a[5] * nu_r[5]);
        let s1 = skew(&a1);
        let mut c = Matrix6::zeros();
        c.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-s1));
        c.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-s1));
        c.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-skew(&a2)));
        if !self.params.munk_moment {
            for (i, j) in [(0, 4), (0, 5), (1, 5), (2, 4)] {
                c[(i, j)] = 0.0;
                c[(j, i)] = 0.0;
            }
        }
        c
    }

    /// Restoring forces and moments g(η), fully submerged.
    pub fn restoring(&self, att: &Attitude) -> Vector6<f64> {
        self.restoring_at(att, 1.0)
    }

    /// Fraction of the hull's volume under the free surface z = 0 for the body origin at
    /// depth `z`: the hull read as a horizontal cylinder of the vehicle's diameter, so the
    /// fraction is the circular segment below the surface (1 from z ≥ D/2, 0 from z ≤ −D/2,
    /// continuously differentiable in between).
    pub fn submerged_fraction(&self, z: f64) -> f64 {
        let r = self.fast.radius;
        if z >= r {
            return 1.0;
        }
        if z <= -r {
            return 0.0;
        }
        let c = -z / r;
        (c.acos() - c * (1.0 - c * c).sqrt()) / std::f64::consts::PI
    }

    /// Restoring forces and moments with the buoyancy scaled by `submerged` (0..1).
    pub fn restoring_at(&self, att: &Attitude, submerged: f64) -> Vector6<f64> {
        let (w, b) = (self.weight, self.buoyancy * submerged);
        let (rg, rb) = (&self.r_g, &self.r_b);
        let (sphi, cphi, sth, cth) = (att.sphi, att.cphi, att.stheta, att.ctheta);
        let wb = w - b;
        let xm = rg.x * w - rb.x * b;
        let ym = rg.y * w - rb.y * b;
        let zm = rg.z * w - rb.z * b;
        Vector6::new(
            wb * sth,
            -wb * cth * sphi,
            -wb * cth * cphi,
            -ym * cth * cphi + zm * cth * sphi,
            zm * sth + xm * cth * cphi,
            -xm * cth * sphi - ym * sth,
        )
    }

    /// Body acceleration ν̇ for body velocity `nu`, water velocity in body axes `nu_c1`
    /// (linear part), the applied wrench `tau` (control plus disturbance), attitude and the
    /// hull's submerged fraction.
    #[inline]
    pub fn acceleration(
        &self,
        nu: &[f64; 6],
        nu_c1: &[f64; 3],
        tau: &[f64; 6],
        att: &Attitude,
        submerged: f64,
    ) -> [f64; 6] {
        self.acceleration_with_fins(nu, nu_c1, tau, att, submerged, None)
    }

    /// [`VehicleModel::acceleration`] with the fins deflected by `fins` (rad, in the order of
    /// the vehicle's `[[fins]]`; `None`: undeflected). A deflection δ adds δ·u_a to the fin's
    /// angle of attack: its lift is c |u_a| (δ u_a − w_n) along its normal.
    #[inline]
    pub fn acceleration_with_fins(
        &self,
        nu: &[f64; 6],
        nu_c1: &[f64; 3],
        tau: &[f64; 6],
        att: &Attitude,
        submerged: f64,
        fins: Option<&[f64; 4]>,
    ) -> [f64; 6] {
        let rhs = self.rhs(nu, nu_c1, tau, att, submerged, fins);
        let mut out = [0.0; 6];
        for (o, row) in out.iter_mut().zip(&self.fast.m_inv) {
            *o = row[0] * rhs[0]
                + row[1] * rhs[1]
                + row[2] * rhs[2]
                + row[3] * rhs[3]
                + row[4] * rhs[4]
                + row[5] * rhs[5];
        }
        out
    }

    /// The bias forces ĥ(ν, η) = C_RB(ν)ν + C_A(ν)ν + D(ν)ν + g(η) in still water, so that
    /// M ν̇ + ĥ = τ (inverse dynamics for controllers).
    pub fn bias(&self, nu: &[f64; 6], att: &Attitude) -> [f64; 6] {
        self.rhs(nu, &[0.0; 3], &[0.0; 6], att, 1.0, None)
            .map(|x| -x)
    }

    /// [`VehicleModel::bias`] in a current: `nu_c1` is the water velocity in body axes.
    pub fn bias_in_current(&self, nu: &[f64; 6], nu_c1: &[f64; 3], att: &Attitude) -> [f64; 6] {
        self.rhs(nu, nu_c1, &[0.0; 6], att, 1.0, None).map(|x| -x)
    }

    /// Right-hand side τ + M_A ν̇_c − C_RB ν − C_A ν_r − D ν_r − g. Written out in scalars:
    /// this is the innermost loop of the simulator.
    #[inline]
    fn rhs(
        &self,
        nu: &[f64; 6],
        nu_c1: &[f64; 3],
        tau: &[f64; 6],
        att: &Attitude,
        submerged: f64,
        deflection: Option<&[f64; 4]>,
    ) -> [f64; 6] {
        let f = &self.fast;
        let m = self.mass;
        let v = [nu[0], nu[1], nu[2]];
        let w = [nu[3], nu[4], nu[5]];
        let vr = [v[0] - nu_c1[0], v[1] - nu_c1[1], v[2] - nu_c1[2]];
        // C_RB(ν) ν = [m ω×v + m ω×(ω×r_g) ; m r_g×(ω×v) + ω×(I_o ω)]
        let wxv = cross(w, v);
        let wxwxr = cross(w, cross(w, f.r_g));
        let rxwxv = cross(f.r_g, wxv);
        let i = &f.inertia;
        let iw = [
            i[0][0] * w[0] + i[0][1] * w[1] + i[0][2] * w[2],
            i[1][0] * w[0] + i[1][1] * w[1] + i[1][2] * w[2],
            i[2][0] * w[0] + i[2][1] * w[1] + i[2][2] * w[2],
        ];
        let wxiw = cross(w, iw);
        // C_A(ν_r) ν_r = [ω × a₁ ; v_r × a₁ + ω × a₂] with a₁ = A₁₁ v_r, a₂ = A₂₂ ω.
        let a = &f.added;
        let a1 = [a[0] * vr[0], a[1] * vr[1], a[2] * vr[2]];
        let a2 = [a[3] * w[0], a[4] * w[1], a[5] * w[2]];
        let mut wxa1 = cross(w, a1);
        let mut vrxa1 = cross(vr, a1);
        if !f.munk {
            // Drop C_A[0,4], C_A[0,5], C_A[1,5], C_A[2,4] and their transposes.
            wxa1 = [0.0, -w[0] * a1[2], w[0] * a1[1]];
            vrxa1[1] = 0.0;
            vrxa1[2] = 0.0;
        }
        let wxa2 = cross(w, a2);
        // M_A ν̇_c with ν̇_c = −ω × ν_c1 (locally constant current).
        let nuc_dot = cross(*nu_c1, w);
        // D(ν_r) ν_r: diagonal, four couplings, quadratic.
        let nur = [vr[0], vr[1], vr[2], w[0], w[1], w[2]];
        let mut damp = [0.0; 6];
        for k in 0..6 {
            damp[k] = f.d_diag[k] * nur[k] + f.d_quad[k] * nur[k].abs() * nur[k];
        }
        if f.fade > 0.0 {
            let ur = (vr[0] * vr[0] + vr[1] * vr[1] + vr[2] * vr[2]).sqrt();
            let fade = (-f.fade * ur).exp();
            damp[0] -= (1.0 - fade) * f.d_diag[0] * nur[0];
            damp[1] -= (1.0 - fade) * f.d_diag[1] * nur[1];
        }
        damp[1] += f.d_couple[0] * nur[5];
        damp[2] += f.d_couple[1] * nur[4];
        damp[4] += f.d_couple[2] * nur[2];
        damp[5] += f.d_couple[3] * nur[1];
        let qc = &f.quad_couple;
        damp[1] -= qc.y_rr * nur[5].abs() * nur[5];
        damp[2] -= qc.z_qq * nur[4].abs() * nur[4];
        damp[4] -= qc.m_ww * nur[2].abs() * nur[2];
        damp[5] -= qc.n_vv * nur[1].abs() * nur[1];
        if let Some([half_rho_s, cla, cd0, induced]) = f.hull {
            let h = vr[0].hypot(vr[2]);
            if h > 0.0 {
                let u2 = vr[0] * vr[0] + vr[1] * vr[1] + vr[2] * vr[2];
                // C_Lα sin α cos α: C_Lα α for small α, and no lift in pure cross-flow.
                let cl = cla * (vr[2] / h) * (vr[0].abs() / h);
                let drag = half_rho_s * (cd0 + cl * cl * induced) * u2;
                let lift = half_rho_s * cl * u2;
                // Drag against the (u_r, w_r) flow, lift normal to it (towards −w_r for α > 0).
                let (cu, cw) = (vr[0] / h, vr[2] / h);
                let sign = if vr[0] < 0.0 { -1.0 } else { 1.0 };
                damp[0] += drag * cu - lift * cw * sign;
                damp[2] += drag * cw + lift * cu.abs();
            }
        }
        if let Some((k, dx, xs)) = &f.crossflow {
            for &x in xs {
                let vl = vr[1] + x * w[2];
                let df = k * vl.abs() * vl * dx;
                damp[1] += df;
                damp[5] += x * df;
            }
        }
        // Fin lift, as a resistance: damp += −F (force and moment r × F).
        for (j, fin) in f.fins.iter().enumerate() {
            let vf = cross(w, fin.position);
            let vf = [vr[0] + vf[0], vr[1] + vf[1], vr[2] + vf[2]];
            let mut wn = vf[0] * fin.normal[0] + vf[1] * fin.normal[1] + vf[2] * fin.normal[2];
            if let Some(d) = deflection {
                wn -= d.get(j).copied().unwrap_or(0.0) * vf[0];
            }
            let mag = fin.lift_constant * vf[0].abs() * wn;
            let force = [
                mag * fin.normal[0],
                mag * fin.normal[1],
                mag * fin.normal[2],
            ];
            let moment = cross(fin.position, force);
            for k in 0..3 {
                damp[k] += force[k];
                damp[k + 3] += moment[k];
            }
        }
        let g = self.restoring_array(att, submerged);
        let mut rhs = [0.0; 6];
        for k in 0..3 {
            rhs[k] =
                tau[k] - damp[k] - g[k] - m * (wxv[k] + wxwxr[k]) - wxa1[k] + a[k] * nuc_dot[k];
            rhs[k + 3] =
                tau[k + 3] - damp[k + 3] - g[k + 3] - m * rxwxv[k] - wxiw[k] - vrxa1[k] - wxa2[k];
        }
        rhs
    }

    #[inline]
    fn restoring_array(&self, att: &Attitude, submerged: f64) -> [f64; 6] {
        self.restoring_at(att, submerged).into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::vehicle_preset;
    use approx::assert_relative_eq;

    fn lauv() -> VehicleModel {
        VehicleModel::new(vehicle_preset("lauv").unwrap(), "lauv").unwrap()
    }

    #[test]
    fn a_deflected_fin_lifts_as_the_thin_wing_formula_says() {
        // Straight and level at u = 1.3 m/s through still water: the only change a deflection
        // δ of fin j makes is its lift c u² δ along its normal, at its position (the
        // independent formula: ½ ρ S C_Lα u² δ, c = ½ ρ S C_Lα = 9.8688 for the LAUV's fins).
        let m = lauv();
        let att = Attitude::new(0.0, 0.0, 0.0);
        let nu = [1.3, 0.0, 0.0, 0.0, 0.0, 0.0];
        let rest = m.acceleration_with_fins(&nu, &[0.0; 3], &[0.0; 6], &att, 1.0, None);
        for j in 0..4 {
            let mut d = [0.0; 4];
            d[j] = 0.2;
            let moved = m.acceleration_with_fins(&nu, &[0.0; 3], &[0.0; 6], &att, 1.0, Some(&d));
            // M (ν̇_δ − ν̇_0) is the fin's wrench.
            let dv = Vector6::from_fn(|i, _| moved[i] - rest[i]);
            let wrench = m.m_total * dv;
            let fin = &m.params.fins[j];
            let n = Vector3::from(fin.normal).normalize();
            let f = 9.8688 * 1.3 * 1.3 * 0.2 * n;
            let r = Vector3::from(fin.position);
            let mo = r.cross(&f);
            for k in 0..3 {
                assert!(
                    (wrench[k] - f[k]).abs() < 1e-9,
                    "fin {j} force {k}: {wrench}"
                );
                assert!(
                    (wrench[k + 3] - mo[k]).abs() < 1e-9,
                    "fin {j} moment {k}: {wrench}"
                );
            }
        }
        // In a current, the lift follows the water-relative speed: 1.3 m/s through water moving
        // with the vehicle at 0.5 m/s is 0.8 m/s.
        let mut d = [0.0; 4];
        d[0] = 0.2;
        let nu_c = [0.5, 0.0, 0.0];
        let a = m.acceleration_with_fins(&nu, &nu_c, &[0.0; 6], &att, 1.0, Some(&d));
        let b = m.acceleration_with_fins(&nu, &nu_c, &[0.0; 6], &att, 1.0, None);
        let wrench = m.m_total * Vector6::from_fn(|i, _| a[i] - b[i]);
        let n = Vector3::from(m.params.fins[0].normal).normalize();
        let f = 9.8688 * 0.8 * 0.8 * 0.2 * n;
        assert!((wrench[1] - f[1]).abs() < 1e-9 && (wrench[2] - f[2]).abs() < 1e-9);
    }

    #[test]
    fn coriolis_matrices_are_skew_symmetric() {
        let model = lauv();
        let nu = Vector6::new(1.2, -0.3, 0.4, 0.5, -0.7, 0.9);
        let crb = model.coriolis_rigid_body(&nu);
        let ca = model.coriolis_added_mass(&nu);
        assert_relative_eq!(crb + crb.transpose(), Matrix6::zeros(), epsilon = 1e-12);
        assert_relative_eq!(ca + ca.transpose(), Matrix6::zeros(), epsilon = 1e-12);
    }

    #[test]
    fn fins_only_dissipate_and_stabilise_pitch() {
        let model = lauv();
        let mut finless = model.params.clone();
        finless.fins.clear();
        let finless = VehicleModel::new(finless, "finless").unwrap();
        let att = Attitude::new(0.0, 0.0, 0.0);
        // The fins' force does negative work on any motion.
        let mut r = 0.3f64;
        for _ in 0..200 {
            r = (r * 7.3 + 0.1).fract();
            let nu = [1.0 + r, r - 0.5, 0.3 - r, r - 0.2, 0.4 * r, -0.3 * r];
            let fin = |m: &VehicleModel| m.bias(&nu, &att);
            let (a, b) = (fin(&model), fin(&finless));
            let power: f64 = (0..6).map(|i| (a[i] - b[i]) * nu[i]).sum();
            assert!(power >= -1e-12, "fins did work {power}");
        }
        // At 1.43 m/s a downward heave velocity gives a nose-down (restoring) fin moment:
        // M_fin = −x_f · Z_fin = 0.4 · (−2 · 9.8688 · u · w).
        let nu = [1.43, 0.0, 0.1, 0.0, 0.0, 0.0];
        let m_fin = -(model.bias(&nu, &att)[4] - finless.bias(&nu, &att)[4]);
        assert!(
            (m_fin - 0.4 * (-2.0 * 9.8688 * 1.43 * 0.1)).abs() < 1e-9,
            "{m_fin}"
        );
    }

    #[test]
    fn fast_acceleration_matches_matrix_form() {
        for munk in [true, false] {
            let mut p = vehicle_preset("lauv").unwrap();
            p.fins.clear();
            p.munk_moment = munk;
            let model = VehicleModel::new(p, "lauv").unwrap();
            let q = model.params.quadratic_damping_couplings;
            let nu = Vector6::new(1.2, -0.3, 0.4, 0.5, -0.7, 0.9);
            let nu_c1 = Vector3::new(0.2, -0.1, 0.05);
            let att = Attitude::new(0.1, -0.2, 0.7);
            let tau = Vector6::new(5.0, 1.0, -2.0, 0.1, 0.3, -0.4);
            let nu_r = nu - Vector6::new(nu_c1.x, nu_c1.y, nu_c1.z, 0.0, 0.0, 0.0);
            let mut damp = model.d_lin * nu_r;
            for i in 0..6 {
                damp[i] += model.d_quad[i] * nu_r[i].abs() * nu_r[i];
            }
            // Quadratic couplings: force = derivative |x| x, so the resistance is its negative.
            let aq = |x: f64| x.abs() * x;
            damp[1] -= q.y_rr * aq(nu_r[5]);
            damp[2] -= q.z_qq * aq(nu_r[4]);
            damp[4] -= q.m_ww * aq(nu_r[2]);
            damp[5] -= q.n_vv * aq(nu_r[1]);
            let w = Vector3::new(nu[3], nu[4], nu[5]);
            let nuc_dot = -w.cross(&nu_c1);
            let ma_nuc_dot = Vector6::new(
                model.added_mass[0] * nuc_dot.x,
                model.added_mass[1] * nuc_dot.y,
                model.added_mass[2] * nuc_dot.z,
                0.0,
                0.0,
                0.0,
            );
            let rhs = tau
                - model.coriolis_rigid_body(&nu) * nu
                - model.coriolis_added_mass(&nu_r) * nu_r
                - damp
                - model.restoring(&att)
                + ma_nuc_dot;
            let expected = model.m_total.lu().solve(&rhs).unwrap();
            let fast = model.acceleration(&nu.into(), &nu_c1.into(), &tau.into(), &att, 1.0);
            assert_relative_eq!(Vector6::from(fast), expected, epsilon = 1e-10);
        }
    }

    #[test]
    fn without_the_munk_moment_straight_flight_feels_no_pitch_or_yaw_moment() {
        let mut p = vehicle_preset("lauv").unwrap();
        p.fins.clear();
        p.quadratic_damping_couplings = QuadraticCouplings::default();
        p.linear_damping_couplings = DampingCouplings::default();
        p.munk_moment = false;
        let model = VehicleModel::new(p.clone(), "lauv").unwrap();
        p.munk_moment = true;
        let with = VehicleModel::new(p, "lauv").unwrap();
        let att = Attitude::new(0.0, 0.0, 0.0);
        let nu = [1.0, 0.1, 0.2, 0.0, 0.0, 0.0];
        let b = model.bias(&nu, &att);
        assert!(b[4].abs() < 1e-12 && b[5].abs() < 1e-12, "{b:?}");
        // With it: (Z_ẇ − X_u̇) u w = 15 · 0.2 nose-up, (X_u̇ − Y_v̇) u v = −15 · 0.1.
        let b = with.bias(&nu, &att);
        assert!(
            (b[4] + 3.0).abs() < 1e-9 && (b[5] - 1.5).abs() < 1e-9,
            "{b:?}"
        );
    }

    #[test]
    fn submerged_fraction_is_a_circular_segment() {
        let model = lauv();
        let r = 0.075;
        assert_eq!(model.submerged_fraction(1.0), 1.0);
        assert_eq!(model.submerged_fraction(r), 1.0);
        assert_eq!(model.submerged_fraction(-r), 0.0);
        assert!((model.submerged_fraction(0.0) - 0.5).abs() < 1e-15);
        // Symmetric about the axis at the surface, and monotone.
        for k in 1..10 {
            let z = r * f64::from(k) / 10.0;
            let (a, b) = (model.submerged_fraction(z), model.submerged_fraction(-z));
            assert!((a + b - 1.0).abs() < 1e-12);
            assert!(a > model.submerged_fraction(z - 0.001));
        }
    }

    #[test]
    fn rejects_non_positive_mass() {
        let mut p = vehicle_preset("lauv").unwrap();
        p.mass = 0.0;
        let err = VehicleModel::new(p, "vehicles[0]").unwrap_err();
        assert!(err.to_string().contains("vehicles[0].mass"), "{err}");
    }

    #[test]
    fn rejects_indefinite_mass_matrix() {
        let mut p = vehicle_preset("lauv").unwrap();
        p.added_mass[0] = -30.0;
        let err = VehicleModel::new(p, "v").unwrap_err();
        assert!(err.to_string().contains("not positive definite"), "{err}");
    }

    #[test]
    fn rejects_non_dissipative_damping() {
        let mut p = vehicle_preset("lauv").unwrap();
        p.linear_damping_couplings.y_r = 200.0;
        let err = VehicleModel::new(p, "v").unwrap_err();
        assert!(err.to_string().contains("not dissipative"), "{err}");
    }

    #[test]
    fn restoring_is_zero_upright_and_neutral() {
        let mut p = vehicle_preset("lauv").unwrap();
        p.buoyancy = p.weight;
        let model = VehicleModel::new(p, "v").unwrap();
        let g = model.restoring(&Attitude::new(0.0, 0.0, 1.0));
        assert_relative_eq!(g, Vector6::zeros(), epsilon = 1e-12);
        // Pitched nose-up, the CG below the CB gives a nose-down (negative) restoring moment
        // on the right-hand side, i.e. g[4] > 0.
        let g = model.restoring(&Attitude::new(0.0, 0.3, 0.0));
        assert!(g[4] > 0.0);
    }
}
