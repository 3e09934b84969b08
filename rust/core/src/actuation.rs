//! Actuation (paper eq. 23–24): the equivalent three-thruster model, a bounded wrench, or the
//! real LAUV's one propeller and four tail fins.

use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;

fn default_wrench_limit() -> [f64; 6] {
    [60.0, 60.0, 60.0, 5.0, 20.0, 20.0]
}

/// Coefficients of the paper's thruster control matrix (eq. 24) and thruster limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrusterConfig {
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub l1: f64,
    pub l2: f64,
    pub t1: f64,
    pub t2: f64,
    pub t3: f64,
    pub t4: f64,
    /// Moment arms (m) of the yaw (r1, r2; signed: r1 > 0 puts thruster 1 to port, r1 < 0 to
    /// starboard) and pitch (r3 > 0) terms.
    pub r1: f64,
    pub r2: f64,
    pub r3: f64,
    /// Per-thruster thrust limit (N): commands are clipped to ±max_thrust.
    pub max_thrust: f64,
    /// First-order thruster time constant (s); 0 for no lag.
    #[serde(default)]
    pub time_constant: f64,
    /// How the analytic controllers turn their command into the three thrusts.
    #[serde(default)]
    pub allocation: Allocation,
}

/// How a controller's command reaches three thrusters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Allocation {
    /// The paper's reading (Sec. 4.3): the SMC's body force [X Y Z] is solved exactly through
    /// the translational rows (u, v, w) of B_t; the yaw and pitch moments are what that
    /// allocation produces, roll is unactuated.
    #[default]
    Force,
    /// A torpedo AUV's autopilot: course and surge speed from the horizontal thrusters, depth
    /// through pitch (see docs/control.md).
    Guidance,
}

fn d_prop_max() -> f64 {
    20.0
}
fn d_prop_reverse() -> f64 {
    10.0
}
fn d_prop_tau() -> f64 {
    0.05
}
fn d_fin_max() -> f64 {
    0.4363
}
fn d_fin_rate() -> f64 {
    1.5
}
fn d_fin_tau() -> f64 {
    0.1
}

/// The real LAUV's actuation: one propeller on the body x axis and the hull's four tail fins
/// (the vehicle's `[[fins]]`), deflected. Numbers and sources in docs/model.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PropellerFinsConfig {
    /// Forward thrust limit (N), in [1e-3, 1e4] N.
    #[serde(default = "d_prop_max")]
    pub max_thrust: f64,
    /// Astern thrust limit (N, in [0, 1e4]): thrust ∈ [−max_reverse, max_thrust].
    #[serde(default = "d_prop_reverse")]
    pub max_reverse: f64,
    /// First-order time constant of the thrust (s), in [0, 10] s; 0 for none.
    #[serde(default = "d_prop_tau")]
    pub time_constant: f64,
    /// Fin deflection limit (rad, ±), in [1e-3, 1] rad.
    #[serde(default = "d_fin_max")]
    pub max_deflection: f64,
    /// Fin deflection rate limit (rad/s), in [1e-3, 100] rad/s.
    #[serde(default = "d_fin_rate")]
    pub fin_rate: f64,
    /// First-order time constant of each fin's servo (s), under the rate limit, in [0, 10] s;
    /// 0 for none.
    #[serde(default = "d_fin_tau")]
    pub fin_time_constant: f64,
}

impl Default for PropellerFinsConfig {
    fn default() -> Self {
        Self {
            max_thrust: d_prop_max(),
            max_reverse: d_prop_reverse(),
            time_constant: d_prop_tau(),
            max_deflection: d_fin_max(),
            fin_rate: d_fin_rate(),
            fin_time_constant: d_fin_tau(),
        }
    }
}

/// Fins the propeller-and-fins actuator deflects (each vehicle needs exactly these).
pub const FINS: usize = 4;

/// One physics step of the fins' servos: each deflection moves towards its clipped command
/// with the first-order factor, at most `rate · dt`.
#[inline]
pub fn fin_step(delta: f64, command: f64, max: f64, rate: f64, tau: f64, dt: f64) -> f64 {
    let target = command.clamp(-max, max);
    let gain = if tau > 0.0 {
        1.0 - (-dt / tau).exp()
    } else {
        1.0
    };
    let step = rate * dt;
    (delta + ((target - delta) * gain).clamp(-step, step)).clamp(-max, max)
}

/// The `[actuation]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum ActuationConfig {
    /// A body wrench [X Y Z K M N], clipped to ±wrench_limit.
    Wrench {
        #[serde(default = "default_wrench_limit")]
        wrench_limit: [f64; 6],
    },
    /// Three thruster forces through B_t.
    Thrusters(ThrusterConfig),
    /// One propeller and four tail fins: the command is [thrust (N), δ1 … δ4 (rad)].
    PropellerFins(PropellerFinsConfig),
}

impl Default for ActuationConfig {
    fn default() -> Self {
        Self::Wrench {
            wrench_limit: default_wrench_limit(),
        }
    }
}

/// The fields of `mode = "wrench"` (for [`ActuationConfig::locate_error`]).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WrenchFields {
    #[serde(default = "default_wrench_limit")]
    #[allow(dead_code)]
    wrench_limit: [f64; 6],
}

impl ActuationConfig {
    /// serde reads the internally tagged `[actuation]` table whole, so an error of one of its
    /// fields names only the section: read the fields of the table's mode alone to find the
    /// field. Returns its path under `actuation` (`max_thrust`, `wrench_limit[2]`) and that
    /// read's message, or `("mode", None)` when the mode is not one Shoal knows (the message
    /// of the whole table says what it must be); `None` when the table reads (or has no mode).
    pub fn locate_error(table: &toml::Table) -> Option<(String, Option<String>)> {
        fn located<T: for<'de> Deserialize<'de>>(
            v: toml::Value,
        ) -> Option<(String, Option<String>)> {
            let e = serde_path_to_error::deserialize::<_, T>(v).err()?;
            let path = crate::error::schema_path(e.path())?;
            Some((path, Some(e.into_inner().message().to_string())))
        }
        let mut fields = table.clone();
        let mode = fields.remove("mode")?;
        let fields = toml::Value::Table(fields);
        match mode.as_str() {
            Some("wrench") => located::<WrenchFields>(fields),
            Some("thrusters") => located::<ThrusterConfig>(fields),
            Some("propeller_fins") => located::<PropellerFinsConfig>(fields),
            _ => Some(("mode".to_string(), None)),
        }
    }
}

/// The first-order lag's factors over a step `dt` with time constant `tau`: the thrust's end
/// value is u + (f₀ − u)·decay and its mean over the step u + (f₀ − u)·mean, with
/// decay = e^{−dt/τ} and mean = (τ/dt)(1 − e^{−dt/τ}); both 0 without a lag.
pub fn lag_factors(tau: f64, dt: f64) -> (f64, f64) {
    if tau > 0.0 {
        let decay = (-dt / tau).exp();
        (decay, tau / dt * (1.0 - decay))
    } else {
        (0.0, 0.0)
    }
}

/// Validated actuation.
#[derive(Debug, Clone)]
pub enum Actuator {
    Wrench {
        limit: [f64; 6],
    },
    Thrusters {
        b: [[f64; 3]; 6],
        max: f64,
        tau: f64,
        allocation: Allocation,
    },
    PropellerFins {
        max_thrust: f64,
        max_reverse: f64,
        tau: f64,
        max_deflection: f64,
        fin_rate: f64,
        fin_tau: f64,
    },
}

fn in_range(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ScenarioError::invalid(
            format!("actuation.{field}"),
            format!("must lie in the paper's range [{lo}, {hi}], got {v}"),
        ))
    }
}

impl Actuator {
    pub fn new(cfg: &ActuationConfig) -> Result<Self, ScenarioError> {
        match cfg {
            ActuationConfig::Wrench { wrench_limit } => {
                if let Some(i) = wrench_limit.iter().position(|l| !l.is_finite() || *l < 0.0) {
                    return Err(ScenarioError::invalid(
                        format!("actuation.wrench_limit[{i}]"),
                        format!("must be finite and ≥ 0, got {}", wrench_limit[i]),
                    ));
                }
                Ok(Self::Wrench {
                    limit: *wrench_limit,
                })
            }
            ActuationConfig::Thrusters(t) => {
                in_range("k1", t.k1, 0.2, 1.0)?;
                in_range("k2", t.k2, 0.2, 1.0)?;
                in_range("k3", t.k3, -1.0, 1.0)?;
                if t.k3 == 0.0 {
                    return Err(ScenarioError::invalid(
                        "actuation.k3",
                        "must be non-zero (it is the only heave actuator)",
                    ));
                }
                in_range("l1", t.l1, 0.3, 1.0)?;
                in_range("l2", t.l2, 0.3, 1.0)?;
                in_range("t1", t.t1, 0.0, 1.0)?;
                in_range("t2", t.t2, 0.0, 1.0)?;
                in_range("t3", t.t3, -0.5, 0.5)?;
                in_range("t4", t.t4, -0.5, 0.5)?;
                for (name, v) in [("r3", t.r3), ("max_thrust", t.max_thrust)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(ScenarioError::invalid(
                            format!("actuation.{name}"),
                            format!("must be finite and > 0, got {v}"),
                        ));
                    }
                }
                if !(t.time_constant.is_finite() && t.time_constant >= 0.0) {
                    return Err(ScenarioError::invalid(
                        "actuation.time_constant",
                        format!("must be finite and ≥ 0 s, got {}", t.time_constant),
                    ));
                }
                let mut b = [[0.0; 3]; 6];
                // Rows in the 6-DOF order X Y Z K M N.
                b[0] = [t.k1 * t.l1, t.k2 * t.l2, 0.0];
                b[1] = [-t.t1 * (1.0 - t.k1) * t.l1, t.t2 * (1.0 - t.k2) * t.l2, 0.0];
                b[2] = [0.0, 0.0, t.k3];
                b[4] = [
                    t.t3 * t.k1 * (1.0 - t.l1) * t.r3,
                    t.t4 * t.k2 * (1.0 - t.l2) * t.r3,
                    0.0,
                ];
                b[5] = [t.k1 * t.l1 * t.r1, -t.k2 * t.l2 * t.r2, 0.0];
                // The rows the allocation solves must be invertible, or every command is NaN.
                let (det, rows) = match t.allocation {
                    Allocation::Force => (
                        t.k3 * (b[0][0] * b[1][1] - b[0][1] * b[1][0]),
                        "surge and sway (t1, t2, k, l)",
                    ),
                    Allocation::Guidance => (
                        b[0][0] * b[5][1] - b[0][1] * b[5][0],
                        "surge and yaw (r1, r2, k, l)",
                    ),
                };
                if det.abs() < 1e-6 {
                    return Err(ScenarioError::invalid(
                        "actuation",
                        format!(
                            "the thrusters cannot produce {rows} independently (the allocation \
                             matrix is singular, determinant {det:e})"
                        ),
                    ));
                }
                Ok(Self::Thrusters {
                    b,
                    max: t.max_thrust,
                    tau: t.time_constant,
                    allocation: t.allocation,
                })
            }
            ActuationConfig::PropellerFins(p) => {
                for (name, v, lo, hi) in [
                    ("max_thrust", p.max_thrust, 1e-3, 1e4),
                    ("max_reverse", p.max_reverse, 0.0, 1e4),
                    ("time_constant", p.time_constant, 0.0, 10.0),
                    ("max_deflection", p.max_deflection, 1e-3, 1.0),
                    ("fin_rate", p.fin_rate, 1e-3, 100.0),
                    ("fin_time_constant", p.fin_time_constant, 0.0, 10.0),
                ] {
                    if !(v.is_finite() && v >= lo && v <= hi) {
                        return Err(ScenarioError::invalid(
                            format!("actuation.{name}"),
                            format!("must lie in [{lo}, {hi}], got {v}"),
                        ));
                    }
                }
                Ok(Self::PropellerFins {
                    max_thrust: p.max_thrust,
                    max_reverse: p.max_reverse,
                    tau: p.time_constant,
                    max_deflection: p.max_deflection,
                    fin_rate: p.fin_rate,
                    fin_tau: p.fin_time_constant,
                })
            }
        }
    }

    /// Number of command values per vehicle.
    pub fn action_dim(&self) -> usize {
        match self {
            Self::Wrench { .. } => 6,
            Self::Thrusters { .. } => 3,
            Self::PropellerFins { .. } => 1 + FINS,
        }
    }

    /// Whether the actuator deflects the vehicles' fins (their lift is then computed with the
    /// deflection in the plant).
    pub fn has_fins(&self) -> bool {
        matches!(self, Self::PropellerFins { .. })
    }

    /// One physics step of the fins (propeller-and-fins only; otherwise nothing).
    #[inline]
    pub fn move_fins(&self, command: &[f64], fins: &mut [f64; FINS], dt: f64) {
        if let Self::PropellerFins {
            max_deflection,
            fin_rate,
            fin_tau,
            ..
        } = self
        {
            for (k, d) in fins.iter_mut().enumerate() {
                *d = fin_step(*d, command[1 + k], *max_deflection, *fin_rate, *fin_tau, dt);
            }
        }
    }

    /// Number of actuator state values per vehicle (thrust of each thruster).
    pub const STATE_DIM: usize = 3;

    /// Advance the actuator state over `dt` for `command` and return the body wrench applied
    /// during the step: with a thruster lag, that of the thrust's mean over the step (the
    /// first-order response integrated exactly), so the impulse is right whatever `dt` is. `state` holds the thrusters' current thrust (unused in wrench mode).
    #[inline]
    pub fn apply(&self, command: &[f64], state: &mut [f64; 3], dt: f64) -> [f64; 6] {
        match self {
            Self::Wrench { limit } => {
                let mut tau = [0.0; 6];
                for i in 0..6 {
                    tau[i] = command[i].clamp(-limit[i], limit[i]);
                }
                tau
            }
            Self::Thrusters { max, tau, .. } => {
                let (decay, mean) = lag_factors(*tau, dt);
                let mut average = [0.0; 3];
                for i in 0..3 {
                    let u = command[i].clamp(-max, *max);
                    average[i] = u + (state[i] - u) * mean;
                    state[i] = u + (state[i] - u) * decay;
                }
                self.thrust_to_wrench(&average)
            }
            Self::PropellerFins {
                max_thrust,
                max_reverse,
                tau,
                ..
            } => {
                let (decay, mean) = lag_factors(*tau, dt);
                let u = command[0].clamp(-max_reverse, *max_thrust);
                let average = u + (state[0] - u) * mean;
                state[0] = u + (state[0] - u) * decay;
                [average, 0.0, 0.0, 0.0, 0.0, 0.0]
            }
        }
    }

    /// The wrench B_t f for thrusts f (thruster mode); the propeller's thrust f₀ along x;
    /// zeros in wrench mode.
    pub fn thrust_to_wrench(&self, f: &[f64; 3]) -> [f64; 6] {
        match self {
            Self::Wrench { .. } => [0.0; 6],
            Self::PropellerFins { .. } => [f[0], 0.0, 0.0, 0.0, 0.0, 0.0],
            Self::Thrusters { b, .. } => {
                let mut w = [0.0; 6];
                for (wi, row) in w.iter_mut().zip(b) {
                    *wi = row[0] * f[0] + row[1] * f[1] + row[2] * f[2];
                }
                w
            }
        }
    }

    /// Lower and upper command bounds per action component.
    pub fn bounds(&self) -> Vec<f64> {
        match self {
            Self::Wrench { limit } => limit.to_vec(),
            Self::Thrusters { max, .. } => vec![*max; 3],
            Self::PropellerFins {
                max_thrust,
                max_deflection,
                ..
            } => {
                let mut b = vec![*max_deflection; 1 + FINS];
                b[0] = *max_thrust;
                b
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fins_move_within_their_limit_and_rate() {
        let (max, rate, dt) = (0.4363, 1.5, 0.01);
        // No servo lag: the deflection ramps at the rate limit and stops at the limit.
        let mut d = 0.0;
        for k in 1..=20 {
            d = fin_step(d, 1.0, max, rate, 0.0, dt);
            assert!(
                (d - (f64::from(k) * rate * dt).min(max)).abs() < 1e-12,
                "{k}: {d}"
            );
        }
        for _ in 0..100 {
            d = fin_step(d, 5.0, max, rate, 0.0, dt);
        }
        assert_eq!(d, max);
        // With a lag, a small step is first order: 1 − e^{−dt/τ} of the way per step.
        let small = fin_step(0.0, 0.001, max, rate, 0.1, dt);
        assert!((small - 0.001 * (1.0 - (-0.1f64).exp())).abs() < 1e-15);
        // The propeller: thrust clipped to [−max_reverse, max_thrust] and lagged.
        let a = Actuator::new(&ActuationConfig::PropellerFins(PropellerFinsConfig {
            time_constant: 0.0,
            ..PropellerFinsConfig::default()
        }))
        .unwrap();
        let mut state = [0.0; 3];
        assert_eq!(
            a.apply(&[100.0, 0.0, 0.0, 0.0, 0.0], &mut state, dt)[0],
            20.0
        );
        assert_eq!(
            a.apply(&[-100.0, 0.0, 0.0, 0.0, 0.0], &mut state, dt)[0],
            -10.0
        );
        assert_eq!(a.action_dim(), 5);
        assert_eq!(a.bounds(), vec![20.0, max, max, max, max]);
        let mut fins = [0.0; 4];
        a.move_fins(&[0.0, 1.0, -1.0, 0.1, 0.0], &mut fins, dt);
        assert!(fins[0] > 0.0 && fins[1] < 0.0 && fins[2] > 0.0 && fins[3] == 0.0);
        assert!(fins.iter().all(|f| f.abs() <= rate * dt + 1e-15));
    }

    #[test]
    fn propeller_and_fin_limits_are_checked() {
        for (field, cfg) in [
            (
                "max_thrust",
                PropellerFinsConfig {
                    max_thrust: 0.0,
                    ..Default::default()
                },
            ),
            (
                "max_reverse",
                PropellerFinsConfig {
                    max_reverse: -1.0,
                    ..Default::default()
                },
            ),
            (
                "max_deflection",
                PropellerFinsConfig {
                    max_deflection: 2.0,
                    ..Default::default()
                },
            ),
            (
                "fin_rate",
                PropellerFinsConfig {
                    fin_rate: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "fin_time_constant",
                PropellerFinsConfig {
                    fin_time_constant: -0.1,
                    ..Default::default()
                },
            ),
        ] {
            let err = Actuator::new(&ActuationConfig::PropellerFins(cfg))
                .unwrap_err()
                .to_string();
            assert!(err.contains(&format!("actuation.{field}")), "{err}");
        }
    }

    fn paper() -> ThrusterConfig {
        ThrusterConfig {
            k1: 0.9,
            k2: 0.9,
            k3: 1.0,
            l1: 0.9,
            l2: 0.9,
            t1: 0.2,
            t2: 0.2,
            t3: 0.3,
            t4: 0.3,
            r1: 0.1,
            r2: 0.1,
            r3: 0.5,
            max_thrust: 40.0,
            time_constant: 0.0,
            allocation: Allocation::Force,
        }
    }

    #[test]
    fn matrix_follows_eq_24() {
        let a = Actuator::new(&ActuationConfig::Thrusters(paper())).unwrap();
        let w = a.thrust_to_wrench(&[1.0, 0.0, 0.0]);
        assert!((w[0] - 0.81).abs() < 1e-12); // K1 L1
        assert!((w[1] + 0.2 * 0.1 * 0.9).abs() < 1e-12); // −t1 (1−K1) L1
        assert!((w[5] - 0.81 * 0.1).abs() < 1e-12); // K1 L1 r1 (yaw)
        assert!((w[4] - 0.3 * 0.9 * 0.1 * 0.5).abs() < 1e-12); // t3 K1 (1−L1) r3 (pitch)
        assert_eq!(w[3], 0.0); // roll not actuated
        let w = a.thrust_to_wrench(&[0.0, 0.0, 2.0]);
        assert_eq!(w, [0.0, 0.0, 2.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn thrust_is_clipped_and_lags() {
        let mut cfg = paper();
        cfg.time_constant = 0.5;
        let a = Actuator::new(&ActuationConfig::Thrusters(cfg)).unwrap();
        let mut s = [0.0; 3];
        let w = a.apply(&[100.0, 0.0, 0.0], &mut s, 0.5);
        assert!((s[0] - 40.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        // The wrench is the thrust's mean over the step: 40 (1 − (τ/dt)(1 − e^{−dt/τ})).
        let mean = 40.0 * (1.0 - (1.0 - (-1.0f64).exp()));
        assert!((w[0] - 0.81 * mean).abs() < 1e-12, "{w:?}");
        // Integrated over many small steps the impulse matches one big step's.
        let mut fine = [0.0; 3];
        let impulse: f64 = (0..500)
            .map(|_| a.apply(&[100.0, 0.0, 0.0], &mut fine, 0.001)[0] * 0.001)
            .sum();
        assert!(
            (impulse - w[0] * 0.5).abs() < 1e-9,
            "{impulse} vs {}",
            w[0] * 0.5
        );
        for _ in 0..200 {
            a.apply(&[100.0, 0.0, 0.0], &mut s, 0.5);
        }
        assert!((s[0] - 40.0).abs() < 1e-9);
    }

    #[test]
    fn rejects_coefficients_outside_the_papers_ranges() {
        let mut cfg = paper();
        cfg.l1 = 0.1;
        let err = Actuator::new(&ActuationConfig::Thrusters(cfg)).unwrap_err();
        assert!(err.to_string().contains("actuation.l1"), "{err}");
    }
}
