//! Water flow: the paper's meandering jet (eq. 8–9) with analytic velocity, depth layers and
//! optional rasterisation; uniform and Gauss–Markov currents; gridded fields read from files
//! (`crate::grid`). See docs/model.md and docs/currents.md.

use rand_pcg::Pcg64;

use crate::rng::normal3;
use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::grid::GridFields;
pub use crate::grid::GriddedFlow;

/// An env's flow state: the Gauss–Markov current (north, east, down m/s, 0), or a gridded
/// field's window (time offset s, north offset m, east offset m, field index); zeros for the
/// deterministic analytic fields.
pub type FlowState = [f64; 4];

/// (De)serialise a [`FlowState`] as its first three numbers when the fourth is 0 (every flow
/// but a gridded one with several files), so saved states read as before.
pub mod flow_state_serde {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(s: &crate::flow::FlowState, ser: S) -> Result<S::Ok, S::Error> {
        if s[3] == 0.0 {
            s[..3].serialize(ser)
        } else {
            s.serialize(ser)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(
        de: D,
    ) -> Result<crate::flow::FlowState, D::Error> {
        let v: Vec<f64> = Vec::deserialize(de)?;
        match v.len() {
            3 => Ok([v[0], v[1], v[2], 0.0]),
            4 => Ok([v[0], v[1], v[2], v[3]]),
            n => Err(serde::de::Error::invalid_length(n, &"3 or 4 numbers")),
        }
    }
}

/// The paper's three layers: |V1| = 2.4 |V2| = 4 |V3|.
pub const PAPER_LAYER_DIVISORS: [f64; 3] = [1.0, 2.4, 4.0];

fn default_peak() -> f64 {
    0.5
}
fn default_length_scale() -> f64 {
    8.0
}
fn default_time_scale() -> f64 {
    10.0
}
fn default_center() -> [f64; 2] {
    [40.0, 40.0]
}
fn default_b0() -> f64 {
    1.2
}
fn default_e() -> f64 {
    0.3
}
fn default_omega() -> f64 {
    0.4
}
fn default_theta() -> f64 {
    std::f64::consts::FRAC_PI_2
}
fn default_c() -> f64 {
    0.12
}
fn default_k() -> f64 {
    0.82
}
fn default_tau() -> f64 {
    30.0
}

/// Parameters of the meandering jet, eq. 8, and its mapping onto the workspace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeanderingJet {
    /// Peak current speed of the top layer (m/s).
    #[serde(default = "default_peak")]
    pub peak_speed: f64,
    /// Metres per dimensionless length unit.
    #[serde(default = "default_length_scale")]
    pub length_scale: f64,
    /// Seconds per dimensionless time unit.
    #[serde(default = "default_time_scale")]
    pub time_scale: f64,
    /// Position (x₀, y₀) of the dimensionless origin: the jet's centre line is y = y₀.
    #[serde(default = "default_center")]
    pub center: [f64; 2],
    #[serde(default = "default_b0")]
    pub b0: f64,
    #[serde(default = "default_e")]
    pub e: f64,
    #[serde(default = "default_omega")]
    pub omega: f64,
    #[serde(default = "default_theta")]
    pub theta: f64,
    #[serde(default = "default_c")]
    pub c: f64,
    #[serde(default = "default_k")]
    pub k: f64,
    /// Speed divisor of each equal depth layer, top to bottom (empty: one layer).
    #[serde(default)]
    pub layer_divisors: Vec<f64>,
    /// Thickness (m) of the blend between neighbouring layers (a smoothstep across each
    /// boundary, like a pycnocline's shear); 0 for the paper's steps.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub layer_transition: f64,
    /// Side of the square raster cells (m); 0 for the continuous field.
    #[serde(default)]
    pub raster_cell: f64,
}

/// A constant current, optionally depth-layered, optionally switching abruptly once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UniformFlow {
    /// Inertial water velocity (m/s) of the top layer.
    pub velocity: [f64; 3],
    #[serde(default)]
    pub layer_divisors: Vec<f64>,
    /// Thickness (m) of the blend between neighbouring layers (a smoothstep across each
    /// boundary, like a pycnocline's shear); 0 for the paper's steps.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub layer_transition: f64,
    /// An abrupt change: from `change_time` (s) on the current is `velocity_after`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub change_time: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_after: Option<[f64; 3]>,
}

/// A spatially uniform, seeded Gauss–Markov (Ornstein–Uhlenbeck) current.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaussMarkovFlow {
    /// Mean velocity (m/s).
    pub mean: [f64; 3],
    /// Stationary standard deviation per axis (m/s).
    pub std: [f64; 3],
    /// Correlation time (s).
    #[serde(default = "default_tau")]
    pub time_constant: f64,
    /// Speed cap (m/s).
    pub max_speed: f64,
    #[serde(default)]
    pub layer_divisors: Vec<f64>,
    /// Thickness (m) of the blend between neighbouring layers (a smoothstep across each
    /// boundary, like a pycnocline's shear); 0 for the paper's steps.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub layer_transition: f64,
}

/// The `[flow]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FlowConfig {
    /// Still water.
    #[default]
    None,
    Uniform(UniformFlow),
    MeanderingJet(MeanderingJet),
    GaussMarkov(GaussMarkovFlow),
    /// A 4-D field read from CF NetCDF files (docs/currents.md).
    Gridded(GriddedFlow),
}

#[derive(Debug, Clone)]
pub(crate) enum Field {
    None,
    Uniform {
        before: [f64; 3],
        change_time: f64,
        after: [f64; 3],
    },
    Jet(JetField),
    GaussMarkov {
        mean: [f64; 3],
        std: [f64; 3],
        tau: f64,
        max_speed: f64,
    },
    Gridded(GridFields),
}

/// The jet in the form evaluated at run time.
#[derive(Debug, Clone)]
pub struct JetField {
    pub(crate) inv_l: f64,
    pub(crate) inv_t: f64,
    pub(crate) x0: f64,
    pub(crate) y0: f64,
    pub(crate) b0: f64,
    pub(crate) e: f64,
    pub(crate) omega: f64,
    pub(crate) theta: f64,
    pub(crate) c: f64,
    pub(crate) k: f64,
    /// Speed scale S (m/s per dimensionless speed).
    pub speed_scale: f64,
    pub(crate) raster: f64,
}

/// A compiled flow: field, depth layers and raster, with the workspace it is mapped onto.
#[derive(Debug, Clone)]
pub struct Flow {
    pub(crate) field: Field,
    /// 1/divisor per layer (empty: a single layer of factor 1).
    pub(crate) layer_factors: Vec<f64>,
    pub(crate) z_min: f64,
    pub(crate) layer_depth: f64,
    /// Half the layer transition in layer units, and 1 / (the transition in layer units);
    /// 0 and 0 for steps.
    pub(crate) transition_half: f64,
    pub(crate) transition_inv: f64,
    pub(crate) x_min: f64,
    pub(crate) y_min: f64,
}

/// sech²(a) and 1 − tanh(a) from one exponential, accurate for every a (no cancellation).
#[inline]
fn sech2_and_one_minus_tanh(a: f64) -> (f64, f64) {
    let e = (-2.0 * a.abs()).exp();
    let d = 1.0 + e;
    let one_minus_tanh = if a >= 0.0 { 2.0 * e / d } else { 2.0 / d };
    (4.0 * e / (d * d), one_minus_tanh)
}

/// Dimensionless jet velocity (U', V') and stream function C at (x', y', t').
pub fn jet_dimensionless(
    xp: f64,
    yp: f64,
    tp: f64,
    b0: f64,
    e: f64,
    omega: f64,
    theta: f64,
    c: f64,
    k: f64,
) -> (f64, f64, f64) {
    let b = b0 + e * (omega * tp + theta).cos();
    jet_at(xp, yp, b, c * tp, k)
}

/// The jet at (x', y') given the time-dependent amplitude B(t') and phase shift c·t'.
#[inline]
fn jet_at(xp: f64, yp: f64, b: f64, shift: f64, k: f64) -> (f64, f64, f64) {
    let (s, co) = (k * (xp - shift)).sin_cos();
    let q2 = 1.0 + k * k * b * b * s * s;
    let q = q2.sqrt();
    let a = (yp - b * co) / q;
    let (sech2, stream) = sech2_and_one_minus_tanh(a);
    let u = sech2 / q;
    let v = -sech2 * (k * b * s / q - a * k * k * k * b * b * s * co / q2);
    (u, v, stream)
}

/// The time-dependent part of a flow evaluation, computed once per time and shared by every
/// position queried at that time.
#[derive(Debug, Clone, Copy)]
pub struct FlowClock {
    /// Time (s).
    t: f64,
    /// Jet amplitude B(t').
    b: f64,
    /// Jet phase shift c·t'.
    shift: f64,
}

/// Dimensionless speed at given ξ, a, B (the jet's speed depends on position only through them).
fn jet_speed(xi: f64, a: f64, b: f64, k: f64) -> f64 {
    let (s, co) = xi.sin_cos();
    let q2 = 1.0 + k * k * b * b * s * s;
    let q = q2.sqrt();
    let (sech2, _) = sech2_and_one_minus_tanh(a);
    let u = sech2 / q;
    let v = -sech2 * (k * b * s / q - a * k * k * k * b * b * s * co / q2);
    (u * u + v * v).sqrt()
}

fn golden_max(mut lo: f64, mut hi: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..80 {
        if f1 < f2 {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = f(x2);
        } else {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = f(x1);
        }
    }
    if f1 > f2 { (x1, f1) } else { (x2, f2) }
}

/// Maximum dimensionless speed of the jet over all positions and times: a grid search over
/// (ξ, a, B) refined by coordinate-wise golden-section search.
pub fn jet_max_speed(b0: f64, e: f64, k: f64) -> f64 {
    let (bmin, bmax) = (b0 - e.abs(), b0 + e.abs());
    let best_a = |xi: f64, b: f64| golden_max(-3.0, 3.0, |a| jet_speed(xi, a, b, k));
    let (mut xi_best, mut b_best, mut best) = (0.0, b0, 0.0);
    let n_xi = 360;
    let n_b = 9;
    for i in 0..n_xi {
        let xi = std::f64::consts::TAU * f64::from(i) / f64::from(n_xi);
        for j in 0..n_b {
            let b = bmin + (bmax - bmin) * f64::from(j) / f64::from(n_b - 1);
            for ia in 0..121 {
                let a = -3.0 + 6.0 * f64::from(ia) / 120.0;
                let s = jet_speed(xi, a, b, k);
                if s > best {
                    (xi_best, b_best, best) = (xi, b, s);
                }
            }
        }
    }
    let dxi = std::f64::consts::TAU / f64::from(n_xi);
    for _ in 0..4 {
        let (xi, _) = golden_max(xi_best - dxi, xi_best + dxi, |xi| best_a(xi, b_best).1);
        xi_best = xi;
        if bmax > bmin {
            let (b, _) = golden_max(bmin, bmax, |b| best_a(xi_best, b).1);
            b_best = b;
        }
        best = best.max(best_a(xi_best, b_best).1);
    }
    best
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn layer_factors(field: &str, divisors: &[f64]) -> Result<Vec<f64>, ScenarioError> {
    divisors
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            if d.is_finite() && d >= 1e-3 {
                Ok(1.0 / d)
            } else {
                Err(ScenarioError::invalid(
                    format!("{field}.layer_divisors[{i}]"),
                    format!("a layer speed ratio must be finite and ≥ 0.001, got {d}"),
                ))
            }
        })
        .collect()
}

fn positive(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ScenarioError::invalid(
            field,
            format!("must be finite and > 0, got {v}"),
        ))
    }
}

/// Water speeds: each component within ±[`crate::limits::MAX_SPEED`].
fn speeds(field: &str, v: &[f64]) -> Result<(), ScenarioError> {
    for (i, &x) in v.iter().enumerate() {
        let m = crate::limits::MAX_SPEED;
        crate::limits::check_range(&format!("{field}[{i}]"), x, -m, m, " m/s")?;
    }
    Ok(())
}

fn finite(field: &str, v: &[f64]) -> Result<(), ScenarioError> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(ScenarioError::invalid(
            field,
            format!("must be finite, got {x}"),
        )),
        None => Ok(()),
    }
}

impl Flow {
    /// Compile a flow for a workspace given by its lower and upper corners.
    pub fn new(cfg: &FlowConfig, lo: [f64; 3], hi: [f64; 3]) -> Result<Self, ScenarioError> {
        Self::with_fields(cfg, lo, hi, None)
    }

    /// [`Flow::new`] with the fields of a gridded flow, loaded by [`crate::grid::load`].
    pub fn with_fields(
        cfg: &FlowConfig,
        lo: [f64; 3],
        hi: [f64; 3],
        fields: Option<GridFields>,
    ) -> Result<Self, ScenarioError> {
        let (field, divisors, transition): (Field, &[f64], f64) = match cfg {
            FlowConfig::None => (Field::None, &[], 0.0),
            FlowConfig::Gridded(_) => match fields {
                Some(f) => (Field::Gridded(f), &[], 0.0),
                None => {
                    return Err(ScenarioError::invalid(
                        "flow.kind",
                        "a gridded flow is compiled from its loaded fields (Scenario loads them)",
                    ));
                }
            },
            FlowConfig::Uniform(u) => {
                speeds("flow.velocity", &u.velocity)?;
                let (change_time, after) = match (u.change_time, u.velocity_after) {
                    (None, None) => (f64::INFINITY, u.velocity),
                    (Some(t), Some(v)) => {
                        finite("flow.change_time", &[t])?;
                        speeds("flow.velocity_after", &v)?;
                        (t, v)
                    }
                    _ => {
                        return Err(ScenarioError::invalid(
                            "flow.change_time",
                            "give both change_time and velocity_after, or neither",
                        ));
                    }
                };
                (
                    Field::Uniform {
                        before: u.velocity,
                        change_time,
                        after,
                    },
                    &u.layer_divisors,
                    u.layer_transition,
                )
            }
            FlowConfig::GaussMarkov(g) => {
                speeds("flow.mean", &g.mean)?;
                speeds("flow.std", &g.std)?;
                if let Some(i) = g.std.iter().position(|&s| s < 0.0) {
                    return Err(ScenarioError::invalid(
                        format!("flow.std[{i}]"),
                        format!("must be ≥ 0, got {}", g.std[i]),
                    ));
                }
                positive("flow.time_constant", g.time_constant)?;
                positive("flow.max_speed", g.max_speed)?;
                speeds("flow.max_speed", &[g.max_speed])?;
                crate::limits::check_range(
                    "flow.time_constant",
                    g.time_constant,
                    1e-3,
                    crate::limits::MAX_MAGNITUDE,
                    " s",
                )?;
                (
                    Field::GaussMarkov {
                        mean: g.mean,
                        std: g.std,
                        tau: g.time_constant,
                        max_speed: g.max_speed,
                    },
                    &g.layer_divisors,
                    g.layer_transition,
                )
            }
            FlowConfig::MeanderingJet(j) => {
                positive("flow.peak_speed", j.peak_speed)?;
                speeds("flow.peak_speed", &[j.peak_speed])?;
                let big = crate::limits::MAX_MAGNITUDE;
                crate::limits::check_range("flow.length_scale", j.length_scale, 1e-3, big, " m")?;
                crate::limits::check_range("flow.time_scale", j.time_scale, 1e-3, big, " s")?;
                crate::limits::check_range("flow.k", j.k, 1e-3, big, "")?;
                finite("flow.center", &j.center)?;
                finite(
                    "flow.b0",
                    &[j.b0, j.e, j.omega, j.theta, j.c, j.raster_cell],
                )?;
                if j.raster_cell < 0.0 || (j.raster_cell > 0.0 && j.raster_cell < 1e-3) {
                    return Err(ScenarioError::invalid(
                        "flow.raster_cell",
                        format!("must be 0 (continuous) or ≥ 0.001 m, got {}", j.raster_cell),
                    ));
                }
                let factors = layer_factors("flow", &j.layer_divisors)?;
                let top = factors.first().copied().unwrap_or(1.0);
                let max_dimless = jet_max_speed(j.b0, j.e, j.k);
                if !(max_dimless.is_finite() && max_dimless > 1e-9) {
                    return Err(ScenarioError::invalid(
                        "flow.b0",
                        format!(
                            "b0, e and k give a jet without a finite peak speed \
                             (dimensionless maximum {max_dimless})"
                        ),
                    ));
                }
                let speed_scale = j.peak_speed / (top * max_dimless);
                (
                    Field::Jet(JetField {
                        inv_l: 1.0 / j.length_scale,
                        inv_t: 1.0 / j.time_scale,
                        x0: j.center[0],
                        y0: j.center[1],
                        b0: j.b0,
                        e: j.e,
                        omega: j.omega,
                        theta: j.theta,
                        c: j.c,
                        k: j.k,
                        speed_scale,
                        raster: j.raster_cell,
                    }),
                    &j.layer_divisors,
                    j.layer_transition,
                )
            }
        };
        let layer_factors = layer_factors("flow", divisors)?;
        let n = layer_factors.len().max(1) as f64;
        let layer_depth = (hi[2] - lo[2]) / n;
        if !(transition.is_finite() && transition >= 0.0) {
            return Err(ScenarioError::invalid(
                "flow.layer_transition",
                format!("must be finite and ≥ 0 m, got {transition}"),
            ));
        }
        if transition > 0.0 {
            if layer_factors.len() < 2 {
                return Err(ScenarioError::invalid(
                    "flow.layer_transition",
                    "blends depth layers: give at least two layer_divisors",
                ));
            }
            if transition > layer_depth {
                return Err(ScenarioError::invalid(
                    "flow.layer_transition",
                    format!(
                        "must be at most one layer's thickness ({layer_depth} m), got {transition}"
                    ),
                ));
            }
            if matches!(&field, Field::Jet(j) if j.raster > 0.0) {
                return Err(ScenarioError::invalid(
                    "flow.layer_transition",
                    "a rasterised jet (raster_cell > 0) is constant per cell and layer: \
                     set one of layer_transition and raster_cell to 0",
                ));
            }
        }
        let width = transition / layer_depth;
        Ok(Self {
            field,
            layer_factors,
            z_min: lo[2],
            layer_depth,
            transition_half: 0.5 * width,
            transition_inv: if width > 0.0 { 1.0 / width } else { 0.0 },
            x_min: lo[0],
            y_min: lo[1],
        })
    }

    /// True when the flow carries per-env random state (Gauss–Markov).
    pub fn is_stochastic(&self) -> bool {
        matches!(self.field, Field::GaussMarkov { .. })
    }

    /// The fields of a gridded flow, if this is one.
    pub fn grid(&self) -> Option<&GridFields> {
        match &self.field {
            Field::Gridded(g) => Some(g),
            _ => None,
        }
    }

    /// The compiled jet, if this is one.
    pub fn jet(&self) -> Option<&JetField> {
        match &self.field {
            Field::Jet(j) => Some(j),
            _ => None,
        }
    }

    /// Depth-layer factor at depth z.
    #[inline]
    pub fn layer_factor(&self, z: f64) -> f64 {
        match self.layer_factors.len() {
            0 => 1.0,
            n => {
                // Truncation is the floor here: negative values go to the top layer anyway.
                let r = (z - self.z_min) / self.layer_depth;
                let i = if r < 0.0 { 0 } else { (r as usize).min(n - 1) };
                let f = self.layer_factors[i];
                if self.transition_half > 0.0 {
                    // Within half a transition of boundary b (1 ≤ b < n): a smoothstep from
                    // the layer above to the one below (kernel::flow::layer_factor, the same
                    // operations lane by lane).
                    let b = (r.max(0.0) + 0.5).floor();
                    if b >= 1.0 && b <= (n - 1) as f64 && (r - b).abs() < self.transition_half {
                        let u = (r - b + self.transition_half) * self.transition_inv;
                        let s = u * u * (3.0 - 2.0 * u);
                        let (above, below) = (
                            self.layer_factors[b as usize - 1],
                            self.layer_factors[b as usize],
                        );
                        return above + (below - above) * s;
                    }
                }
                f
            }
        }
    }

    /// The raster cell (x index, y index, layer) of `p` when the field is rasterised: two
    /// positions in one cell see the same current at the same time.
    #[inline]
    pub fn raster_cell(&self, p: [f64; 3]) -> Option<[i64; 3]> {
        match &self.field {
            Field::Jet(j) if j.raster > 0.0 => {
                let n = self.layer_factors.len().max(1);
                let r = (p[2] - self.z_min) / self.layer_depth;
                let layer = if r < 0.0 { 0 } else { (r as usize).min(n - 1) };
                Some([
                    floor((p[0] - self.x_min) / j.raster) as i64,
                    floor((p[1] - self.y_min) / j.raster) as i64,
                    layer as i64,
                ])
            }
            _ => None,
        }
    }

    /// The time-dependent part of the field at time `t`.
    #[inline]
    pub fn clock(&self, t: f64) -> FlowClock {
        match &self.field {
            Field::Jet(j) => {
                let tp = t * j.inv_t;
                FlowClock {
                    t,
                    b: j.b0 + j.e * (j.omega * tp + j.theta).cos(),
                    shift: j.c * tp,
                }
            }
            _ => FlowClock {
                t,
                b: 0.0,
                shift: 0.0,
            },
        }
    }

    /// Inertial water velocity at position `p` and time `t`. `gm` is the env's Gauss–Markov
    /// state (ignored by deterministic fields).
    #[inline]
    pub fn velocity(&self, p: [f64; 3], t: f64, gm: &FlowState) -> [f64; 3] {
        self.velocity_at(p, &self.clock(t), gm)
    }

    /// [`Flow::velocity`] with the time-dependent part precomputed by [`Flow::clock`].
    #[inline]
    pub fn velocity_at(&self, p: [f64; 3], clock: &FlowClock, gm: &FlowState) -> [f64; 3] {
        let base = match &self.field {
            Field::None => return [0.0; 3],
            Field::Uniform {
                before,
                change_time,
                after,
            } => {
                if clock.t >= *change_time {
                    *after
                } else {
                    *before
                }
            }
            Field::GaussMarkov { .. } => [gm[0], gm[1], gm[2]],
            Field::Gridded(g) => g.velocity(p, clock.t, gm),
            Field::Jet(j) => {
                let (mut x, mut y) = (p[0], p[1]);
                if j.raster > 0.0 {
                    x = self.x_min + (floor((x - self.x_min) / j.raster) + 0.5) * j.raster;
                    y = self.y_min + (floor((y - self.y_min) / j.raster) + 0.5) * j.raster;
                }
                let (u, v, _) = jet_at(
                    (x - j.x0) * j.inv_l,
                    (y - j.y0) * j.inv_l,
                    clock.b,
                    clock.shift,
                    j.k,
                );
                [j.speed_scale * u, j.speed_scale * v, 0.0]
            }
        };
        let f = self.layer_factor(p[2]);
        [base[0] * f, base[1] * f, base[2] * f]
    }

    /// Stream function ψ (m²/s) of the jet at (x, y, t), continuous field, top layer: the
    /// velocity is (−∂ψ/∂y, ∂ψ/∂x). `None` for other fields.
    pub fn stream_function(&self, x: f64, y: f64, t: f64) -> Option<f64> {
        let j = self.jet()?;
        let (_, _, c) = jet_dimensionless(
            (x - j.x0) * j.inv_l,
            (y - j.y0) * j.inv_l,
            t * j.inv_t,
            j.b0,
            j.e,
            j.omega,
            j.theta,
            j.c,
            j.k,
        );
        Some(j.speed_scale * c / j.inv_l)
    }

    /// Initial flow state: a stationary Gauss–Markov draw, a gridded field's window (start
    /// time, offset, file: four uniform draws), or zeros.
    pub fn gm_initial(&self, rng: &mut Pcg64) -> FlowState {
        use rand::RngExt;
        let gm = match &self.field {
            Field::Gridded(g) => {
                let u: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>());
                let n = g.fields.len();
                return [
                    g.random_start * u[0],
                    g.random_offset[0] * (2.0 * u[1] - 1.0),
                    g.random_offset[1] * (2.0 * u[2] - 1.0),
                    ((u[3] * n as f64) as usize).min(n - 1) as f64,
                ];
            }
            Field::GaussMarkov {
                mean,
                std,
                max_speed,
                ..
            } => {
                let n = normal3(rng);
                cap(
                    [
                        mean[0] + std[0] * n[0],
                        mean[1] + std[1] * n[1],
                        mean[2] + std[2] * n[2],
                    ],
                    *max_speed,
                )
            }
            _ => [0.0; 3],
        };
        [gm[0], gm[1], gm[2], 0.0]
    }

    /// Advance the Gauss–Markov state by `dt` (exact OU discretisation), capped.
    pub fn gm_advance(&self, state: &mut FlowState, dt: f64, rng: &mut Pcg64) {
        if let Field::GaussMarkov {
            mean,
            std,
            tau,
            max_speed,
        } = &self.field
        {
            let phi = (-dt / tau).exp();
            let kick = (1.0 - phi * phi).sqrt();
            let n = normal3(rng);
            for i in 0..3 {
                state[i] = mean[i] + (state[i] - mean[i]) * phi + std[i] * kick * n[i];
            }
            let c = cap([state[0], state[1], state[2]], *max_speed);
            state[..3].copy_from_slice(&c);
        }
    }
}

/// ⌊x⌋ for the raster, without a libm call on targets lacking a rounding instruction.
#[inline]
fn floor(x: f64) -> f64 {
    if x.abs() >= 4.5e15 {
        return x.floor();
    }
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

fn cap(v: [f64; 3], max_speed: f64) -> [f64; 3] {
    let s = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if s > max_speed {
        let f = max_speed / s;
        [v[0] * f, v[1] * f, v[2] * f]
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::SeedableRng;

    fn paper_jet(raster: f64) -> Flow {
        Flow::new(&paper_jet_config(raster, 0.0), [0.0; 3], [80.0, 80.0, 20.0]).unwrap()
    }

    fn paper_jet_config(raster: f64, transition: f64) -> FlowConfig {
        FlowConfig::MeanderingJet(MeanderingJet {
            peak_speed: 0.5,
            length_scale: 8.0,
            time_scale: 10.0,
            center: [40.0, 40.0],
            b0: 1.2,
            e: 0.3,
            omega: 0.4,
            theta: std::f64::consts::FRAC_PI_2,
            c: 0.12,
            k: 0.82,
            layer_divisors: PAPER_LAYER_DIVISORS.to_vec(),
            layer_transition: transition,
            raster_cell: raster,
        })
    }

    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn velocity_is_the_curl_of_the_stream_function() {
        // Independent check: central differences of the stream function ψ = S·L·C.
        let flow = paper_jet(0.0);
        let mut r = Lcg(7);
        let h = 1e-4;
        for _ in 0..500 {
            let (x, y, t) = (80.0 * r.next(), 80.0 * r.next(), 200.0 * r.next());
            let psi = |x: f64, y: f64| flow.stream_function(x, y, t).unwrap();
            let u_num = -(psi(x, y + h) - psi(x, y - h)) / (2.0 * h);
            let v_num = (psi(x + h, y) - psi(x - h, y)) / (2.0 * h);
            let v = flow.velocity([x, y, 1.0], t, &[0.0; 4]);
            assert!((v[0] - u_num).abs() < 1e-6, "U {} vs {u_num}", v[0]);
            assert!((v[1] - v_num).abs() < 1e-6, "V {} vs {v_num}", v[1]);
        }
    }

    #[test]
    fn field_is_divergence_free() {
        let flow = paper_jet(0.0);
        let mut r = Lcg(11);
        let h = 1e-4;
        for _ in 0..500 {
            let (x, y, t) = (80.0 * r.next(), 80.0 * r.next(), 200.0 * r.next());
            let vel = |x: f64, y: f64| flow.velocity([x, y, 1.0], t, &[0.0; 4]);
            let div = (vel(x + h, y)[0] - vel(x - h, y)[0]) / (2.0 * h)
                + (vel(x, y + h)[1] - vel(x, y - h)[1]) / (2.0 * h);
            assert!(div.abs() < 1e-6, "divergence {div} at ({x}, {y}, {t})");
        }
    }

    #[test]
    fn fast_floor_matches_std() {
        for x in [
            -2.5,
            -2.0,
            -1e-300,
            -0.0,
            0.0,
            0.3,
            1.0,
            79.999,
            1e16,
            -1e16,
            3.0e15 + 0.5,
        ] {
            assert_eq!(floor(x), x.floor(), "{x}");
        }
    }

    #[test]
    fn exp_form_matches_tanh() {
        for i in -4000..=4000 {
            let a = f64::from(i) * 0.005;
            let (sech2, c) = sech2_and_one_minus_tanh(a);
            let th = a.tanh();
            assert!((sech2 - (1.0 - th * th)).abs() < 1e-15, "{a}");
            assert!((c - (1.0 - th)).abs() < 1e-15, "{a}");
        }
    }

    #[test]
    fn layer_ratios_are_exact() {
        let flow = paper_jet(0.0);
        let (x, y, t) = (33.3, 41.7, 12.5);
        let v1 = flow.velocity([x, y, 2.0], t, &[0.0; 4]);
        let v2 = flow.velocity([x, y, 10.0], t, &[0.0; 4]);
        let v3 = flow.velocity([x, y, 18.0], t, &[0.0; 4]);
        let s = |v: [f64; 3]| v[0].hypot(v[1]);
        assert_relative_eq!(s(v1), 2.4 * s(v2), max_relative = 1e-14);
        assert_relative_eq!(s(v1), 4.0 * s(v3), max_relative = 1e-14);
    }

    #[test]
    fn surface_speed_never_exceeds_peak_and_reaches_it() {
        let flow = paper_jet(0.0);
        let mut r = Lcg(3);
        let mut best: f64 = 0.0;
        for _ in 0..200_000 {
            let (x, y, t) = (80.0 * r.next(), 80.0 * r.next(), 400.0 * r.next());
            let v = flow.velocity([x, y, 0.5], t, &[0.0; 4]);
            let s = v[0].hypot(v[1]);
            assert!(s <= 0.5 * (1.0 + 1e-12), "speed {s} > peak");
            best = best.max(s);
        }
        assert!(best > 0.49, "peak {best} never approached");
    }

    #[test]
    fn raster_values_equal_cell_centre_values() {
        let cont = paper_jet(0.0);
        let rast = paper_jet(1.0);
        let mut r = Lcg(5);
        for _ in 0..1000 {
            let (x, y, t) = (80.0 * r.next(), 80.0 * r.next(), 100.0 * r.next());
            let c = [x.floor() + 0.5, y.floor() + 0.5, 3.0];
            assert_eq!(
                rast.velocity([x, y, 3.0], t, &[0.0; 4]),
                cont.velocity(c, t, &[0.0; 4])
            );
        }
    }

    #[test]
    fn same_raster_cell_same_current() {
        let flow = paper_jet(1.0);
        let mut r = Lcg(17);
        for _ in 0..2000 {
            let p = [80.0 * r.next(), 80.0 * r.next(), 20.0 * r.next()];
            let q = [
                p[0] + 0.3 * (r.next() - 0.5),
                p[1] + 0.3 * (r.next() - 0.5),
                p[2],
            ];
            if flow.raster_cell(p) == flow.raster_cell(q) {
                assert_eq!(
                    flow.velocity(p, 7.0, &[0.0; 4]),
                    flow.velocity(q, 7.0, &[0.0; 4])
                );
            }
        }
        assert!(paper_jet(0.0).raster_cell([1.0, 1.0, 1.0]).is_none());
    }

    #[test]
    fn gauss_markov_is_seeded_and_capped() {
        let cfg = FlowConfig::GaussMarkov(GaussMarkovFlow {
            mean: [0.2, 0.0, 0.0],
            std: [0.3, 0.3, 0.0],
            time_constant: 5.0,
            max_speed: 0.4,
            layer_divisors: vec![],
            layer_transition: 0.0,
        });
        let flow = Flow::new(&cfg, [0.0; 3], [80.0, 80.0, 20.0]).unwrap();
        let run = |seed| {
            let mut rng = Pcg64::seed_from_u64(seed);
            let mut s = flow.gm_initial(&mut rng);
            let mut out = vec![];
            for _ in 0..1000 {
                flow.gm_advance(&mut s, 0.01, &mut rng);
                out.push(s);
            }
            out
        };
        let a = run(1);
        assert_eq!(a, run(1));
        assert_ne!(a, run(2));
        assert!(
            a.iter()
                .all(|v| v[0].hypot(v[1]) <= 0.4 + 1e-12 && v[2] == 0.0)
        );
    }

    #[test]
    fn rejects_non_positive_layer_ratio() {
        let cfg = FlowConfig::Uniform(UniformFlow {
            velocity: [0.1, 0.0, 0.0],
            layer_divisors: vec![1.0, 0.0],
            layer_transition: 0.0,
            change_time: None,
            velocity_after: None,
        });
        let err = Flow::new(&cfg, [0.0; 3], [1.0; 3]).unwrap_err();
        assert!(err.to_string().contains("layer_divisors[1]"), "{err}");
    }

    fn layered(transition: f64) -> Result<Flow, ScenarioError> {
        let cfg = FlowConfig::Uniform(UniformFlow {
            velocity: [1.0, 0.0, 0.0],
            layer_divisors: vec![1.0, 2.0, 4.0],
            layer_transition: transition,
            change_time: None,
            velocity_after: None,
        });
        // Three layers of 10 m: boundaries at 10 m and 20 m.
        Flow::new(&cfg, [0.0; 3], [80.0, 80.0, 30.0])
    }

    #[test]
    fn layer_transitions_blend_the_layers_continuously() {
        let steps = layered(0.0).unwrap();
        let smooth = layered(2.0).unwrap();
        // Outside the 2 m blends: the steps; at a boundary: halfway; at the blend's edges: the
        // layers themselves.
        for z in [0.0, 5.0, 8.99, 11.01, 15.0, 18.99, 21.01, 29.0, 35.0, -1.0] {
            assert_eq!(smooth.layer_factor(z), steps.layer_factor(z), "z = {z}");
        }
        assert!((smooth.layer_factor(10.0) - 0.75).abs() < 1e-15);
        assert!((smooth.layer_factor(20.0) - 0.375).abs() < 1e-15);
        assert!((smooth.layer_factor(9.0 + 1e-9) - 1.0).abs() < 1e-9);
        assert!((smooth.layer_factor(11.0 - 1e-9) - 0.5).abs() < 1e-9);
        // Continuous and monotone through each blend (the smoothstep's slope is at most 1.5
        // per transition).
        let mut last = smooth.layer_factor(8.0);
        for k in 1..=1400 {
            let z = 8.0 + 0.01 * f64::from(k);
            let f = smooth.layer_factor(z);
            assert!(f <= last + 1e-15, "z = {z}: {f} after {last}");
            assert!(
                last - f < 1.5 * 0.5 * 0.01 / 2.0 + 1e-12,
                "z = {z}: jump {}",
                last - f
            );
            last = f;
        }
    }

    #[test]
    fn bad_layer_transitions_are_named() {
        for (t, what) in [
            (-1.0, "≥ 0"),
            (f64::NAN, "≥ 0"),
            (10.5, "at most one layer"),
        ] {
            let err = layered(t).unwrap_err().to_string();
            assert!(
                err.contains("flow.layer_transition") && err.contains(what),
                "{err}"
            );
        }
        let single = FlowConfig::Uniform(UniformFlow {
            velocity: [1.0, 0.0, 0.0],
            layer_divisors: vec![],
            layer_transition: 1.0,
            change_time: None,
            velocity_after: None,
        });
        let err = Flow::new(&single, [0.0; 3], [1.0; 3])
            .unwrap_err()
            .to_string();
        assert!(err.contains("at least two layer_divisors"), "{err}");
        let raster = paper_jet_config(1.0, 1.0);
        let err = Flow::new(&raster, [0.0; 3], [80.0, 80.0, 20.0])
            .unwrap_err()
            .to_string();
        assert!(err.contains("raster_cell"), "{err}");
        assert!(Flow::new(&paper_jet_config(0.0, 1.0), [0.0; 3], [80.0, 80.0, 20.0]).is_ok());
    }
}
