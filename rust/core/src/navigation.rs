//! Underwater navigation (`[navigation]`, docs/control.md "Navigation"): each vehicle dead
//! reckons with its DVL (body velocity over ground, white noise plus a constant bias drawn per
//! episode) rotated by its attitude, and corrects with USBL position fixes (noise growing with
//! the slant range to the transceiver) every `fix_period`. A Kalman filter on the state
//! [position (inertial, 3), DVL bias (body, 3)] fuses them. What the controllers, the policies
//! and the expert see is the filter's estimate; the metrics use the truth.

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::rng::normal3;

/// The `[navigation]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavigationConfig {
    /// DVL velocity noise (m/s, per body axis, standard deviation of each control step's
    /// sample), in [0, 10] m/s.
    #[serde(default = "default_dvl_noise")]
    pub dvl_noise: f64,
    /// DVL bias (m/s, per body axis, standard deviation): drawn per vehicle at reset and
    /// constant over the episode: the dead reckoning's drift. In [0, 10] m/s.
    #[serde(default = "default_dvl_bias")]
    pub dvl_bias: f64,
    /// Seconds between USBL fixes (rounded to whole control steps); 0 = none (dead reckoning
    /// only). In [0, 3600] s.
    #[serde(default = "default_fix_period")]
    pub fix_period: f64,
    /// USBL position noise (m, per axis, standard deviation) at zero range, in [0, 1000] m …
    #[serde(default = "default_fix_noise")]
    pub fix_noise: f64,
    /// … plus this fraction of the slant range to the transceiver, in [0, 1].
    #[serde(default = "default_fix_range_noise")]
    pub fix_range_noise: f64,
    /// The USBL transceiver's position (m; a ship or a buoy at the surface), each component
    /// finite and within ±1e6 m (any sign).
    #[serde(default)]
    pub transceiver: [f64; 3],
    /// Standard deviation (m, per axis) of the initial position estimate's error, in
    /// [0, 100] m.
    #[serde(default = "default_initial_error")]
    pub initial_error: f64,
    /// A pressure sensor's depth noise (m, standard deviation of each control step's sample),
    /// fused every control step; 0 = no depth sensor. In [0, 100] m.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub depth_noise: f64,
    /// What the vehicle knows of the current where it is (docs/ocean.md "The current as a
    /// follower knows it"): `"oracle"` (the flow's nowcast at the estimated position, exact;
    /// the default) or `"water_track"` (the DVL's bottom track minus its water track, with the
    /// noise, bias and lag below).
    #[serde(default, skip_serializing_if = "CurrentEstimate::is_oracle")]
    pub current: CurrentEstimate,
    /// Water-track current: noise (m/s, per body axis, standard deviation of each control
    /// step's sample) of the difference of the two tracks; default 0.02 with `"water_track"`.
    /// In [0, 10] m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_noise: Option<f64>,
    /// … its bias (m/s, per body axis, standard deviation; drawn per vehicle at reset and
    /// constant over the episode); default 0.01. In [0, 10] m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_bias: Option<f64>,
    /// … and the time constant (s) of the low-pass the vehicle averages the samples with (its
    /// lag); default 2. In [0, 3600] s, 0 for no averaging.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_time_constant: Option<f64>,
}

/// How a vehicle knows the current it flies in (`[navigation] current`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CurrentEstimate {
    /// The flow's nowcast at the estimated position: exact (no sensor gives it).
    #[default]
    Oracle,
    /// Bottom track minus water track of the DVL, in body axes, rotated by the measured
    /// attitude and low-passed.
    WaterTrack,
}

impl CurrentEstimate {
    #[allow(clippy::trivially_copy_pass_by_ref)]
    fn is_oracle(&self) -> bool {
        *self == Self::Oracle
    }
}

/// The water-track defaults (docs/ocean.md): 2 cm/s per sample, a 1 cm/s bias, 2 s of
/// averaging.
const CURRENT_NOISE: f64 = 0.02;
const CURRENT_BIAS: f64 = 0.01;
const CURRENT_TIME_CONSTANT: f64 = 2.0;

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_zero3(x: &[f64; 3]) -> bool {
    x.iter().all(|v| *v == 0.0)
}

fn default_dvl_noise() -> f64 {
    0.01
}
fn default_dvl_bias() -> f64 {
    0.005
}
fn default_fix_period() -> f64 {
    2.0
}
fn default_fix_noise() -> f64 {
    0.1
}
fn default_fix_range_noise() -> f64 {
    0.005
}
fn default_initial_error() -> f64 {
    0.1
}

impl Default for NavigationConfig {
    fn default() -> Self {
        Self {
            dvl_noise: default_dvl_noise(),
            dvl_bias: default_dvl_bias(),
            fix_period: default_fix_period(),
            fix_noise: default_fix_noise(),
            fix_range_noise: default_fix_range_noise(),
            transceiver: [0.0; 3],
            initial_error: default_initial_error(),
            depth_noise: 0.0,
            current: CurrentEstimate::Oracle,
            current_noise: None,
            current_bias: None,
            current_time_constant: None,
        }
    }
}

/// Process noise of the bias state per second (m/s)²/s: a small random walk so the filter keeps
/// learning the bias instead of freezing its estimate.
const BIAS_WALK: f64 = 1e-8;

impl NavigationConfig {
    /// The water-track keys' defaults filled in (`current = "water_track"`), so the resolved
    /// scenario shows every value it flies.
    pub fn resolve(&mut self) {
        if self.current == CurrentEstimate::WaterTrack {
            self.current_noise.get_or_insert(CURRENT_NOISE);
            self.current_bias.get_or_insert(CURRENT_BIAS);
            self.current_time_constant
                .get_or_insert(CURRENT_TIME_CONSTANT);
        }
    }

    /// The water-track current's (noise, bias, time constant), when the vehicle estimates it.
    pub fn water_track(&self) -> Option<(f64, f64, f64)> {
        (self.current == CurrentEstimate::WaterTrack).then(|| {
            (
                self.current_noise.unwrap_or(CURRENT_NOISE),
                self.current_bias.unwrap_or(CURRENT_BIAS),
                self.current_time_constant.unwrap_or(CURRENT_TIME_CONSTANT),
            )
        })
    }

    pub fn validate(&self) -> Result<(), ScenarioError> {
        use crate::limits::check_std;
        if self.current == CurrentEstimate::Oracle {
            for (name, v) in [
                ("navigation.current_noise", self.current_noise),
                ("navigation.current_bias", self.current_bias),
                (
                    "navigation.current_time_constant",
                    self.current_time_constant,
                ),
            ] {
                if v.is_some() {
                    return Err(ScenarioError::invalid(
                        name,
                        "applies only to the estimated current: set current = \"water_track\" \
                         (the oracle nowcast has no noise, bias or lag)",
                    ));
                }
            }
        }
        if let Some((noise, bias, tau)) = self.water_track() {
            check_std("navigation.current_noise", noise, 10.0)?;
            check_std("navigation.current_bias", bias, 10.0)?;
            if !(tau.is_finite() && (0.0..=3600.0).contains(&tau)) {
                return Err(ScenarioError::invalid(
                    "navigation.current_time_constant",
                    format!("must be finite and in [0, 3600] s, got {tau}"),
                ));
            }
        }
        check_std("navigation.dvl_noise", self.dvl_noise, 10.0)?;
        check_std("navigation.dvl_bias", self.dvl_bias, 10.0)?;
        check_std("navigation.fix_noise", self.fix_noise, 1000.0)?;
        check_std("navigation.fix_range_noise", self.fix_range_noise, 1.0)?;
        check_std("navigation.initial_error", self.initial_error, 100.0)?;
        check_std("navigation.depth_noise", self.depth_noise, 100.0)?;
        if !(self.fix_period.is_finite() && (0.0..=3600.0).contains(&self.fix_period)) {
            return Err(ScenarioError::invalid(
                "navigation.fix_period",
                format!("must be finite and in [0, 3600] s, got {}", self.fix_period),
            ));
        }
        if self.transceiver.iter().any(|x| !x.is_finite()) {
            return Err(ScenarioError::invalid(
                "navigation.transceiver",
                format!("must be finite, got {:?}", self.transceiver),
            ));
        }
        Ok(())
    }

    /// Control steps between fixes (0 = no fixes).
    pub fn fix_steps(&self, control_dt: f64) -> u64 {
        if self.fix_period == 0.0 {
            0
        } else {
            ((self.fix_period / control_dt).round() as u64).max(1)
        }
    }

    /// The USBL fix's standard deviation (m) at `position`.
    pub fn fix_sigma(&self, position: [f64; 3]) -> f64 {
        let r = (0..3)
            .map(|k| (position[k] - self.transceiver[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        self.fix_noise + self.fix_range_noise * r
    }

    /// A vehicle's navigation at reset: its DVL bias and its initial estimate (two normal
    /// triples from `rng`: bias, then the initial error).
    pub fn start(&self, truth: [f64; 3], rng: &mut Pcg64) -> NavState {
        let nb = normal3(rng);
        let ne = normal3(rng);
        let mut p = Matrix6::zeros();
        for k in 0..3 {
            p[(k, k)] = self.initial_error.powi(2).max(1e-12);
            p[(k + 3, k + 3)] = self.dvl_bias.powi(2).max(1e-12);
        }
        NavState {
            estimate: [
                truth[0] + self.initial_error * ne[0],
                truth[1] + self.initial_error * ne[1],
                truth[2] + self.initial_error * ne[2],
                0.0,
                0.0,
                0.0,
            ],
            covariance: matrix_to_rows(&p),
            bias: [
                self.dvl_bias * nb[0],
                self.dvl_bias * nb[1],
                self.dvl_bias * nb[2],
            ],
            dvl: [0.0; 3],
            fixes: 0,
            current: None,
            current_bias: match self.water_track() {
                Some((_, bias, _)) => {
                    let n = normal3(rng);
                    [bias * n[0], bias * n[1], bias * n[2]]
                }
                None => [0.0; 3],
            },
        }
    }

    /// The water-track current's sample and the estimate's update (one normal triple from
    /// `rng`): the true current `water` (inertial) at the vehicle, in the true body axes
    /// (`rot_true`: body to inertial), plus the sample's bias and noise, rotated back by the
    /// measured attitude `rot_measured` and low-passed over the time constant (the first
    /// sample is taken as it is). No-op with the oracle.
    pub fn sample_current(
        &self,
        state: &mut NavState,
        water: [f64; 3],
        rot_true: &Matrix3<f64>,
        rot_measured: &Matrix3<f64>,
        dt: f64,
        rng: &mut Pcg64,
    ) {
        let Some((noise, _, tau)) = self.water_track() else {
            return;
        };
        let n = normal3(rng);
        let body = rot_true.transpose() * Vector3::from(water);
        let sample = rot_measured
            * Vector3::new(
                body.x + state.current_bias[0] + noise * n[0],
                body.y + state.current_bias[1] + noise * n[1],
                body.z + state.current_bias[2] + noise * n[2],
            );
        let sample = [sample.x, sample.y, sample.z];
        state.current = Some(match state.current {
            None => sample,
            Some(c) => {
                let a = if tau > 0.0 {
                    1.0 - (-dt / tau).exp()
                } else {
                    1.0
                };
                std::array::from_fn(|k| c[k] + a * (sample[k] - c[k]))
            }
        });
    }

    /// The DVL's reading of the true body velocity `v` (one normal triple from `rng`).
    pub fn dvl(&self, state: &NavState, v: [f64; 3], rng: &mut Pcg64) -> [f64; 3] {
        let n = normal3(rng);
        [
            v[0] + state.bias[0] + self.dvl_noise * n[0],
            v[1] + state.bias[1] + self.dvl_noise * n[1],
            v[2] + state.bias[2] + self.dvl_noise * n[2],
        ]
    }

    /// The filter's prediction over `dt` with the DVL reading `dvl` and the body-to-inertial
    /// rotation `rot` (from the measured attitude): p ← p + dt R (dvl − b̂), b̂ ← b̂.
    pub fn predict(&self, state: &mut NavState, dvl: [f64; 3], rot: &Matrix3<f64>, dt: f64) {
        let x = &mut state.estimate;
        let v = rot * Vector3::new(dvl[0] - x[3], dvl[1] - x[4], dvl[2] - x[5]);
        x[0] += dt * v.x;
        x[1] += dt * v.y;
        x[2] += dt * v.z;
        // F P Fᵀ + Q with F = [[I, B], [0, I]], B = −dt R, by blocks:
        // [[P11 + B P21 + P12 Bᵀ + B P22 Bᵀ, P12 + B P22], [P21 + P22 Bᵀ, P22]].
        let b = rot * -dt;
        let c = &state.covariance;
        let block = |i0: usize, j0: usize| Matrix3::from_fn(|i, j| c[i0 + i][j0 + j]);
        let (p11, p12, p22) = (block(0, 0), block(0, 3), block(3, 3));
        let bp22 = b * p22;
        let n12 = p12 + bp22;
        let n11 = p11 + b * p12.transpose() + p12 * b.transpose() + bp22 * b.transpose();
        let qp = (dt * self.dvl_noise).powi(2);
        let mut out = [[0.0; 6]; 6];
        for i in 0..3 {
            for j in 0..3 {
                // Symmetrised: the sum's rounding would otherwise drift it apart.
                out[i][j] = 0.5 * (n11[(i, j)] + n11[(j, i)]);
                out[i][j + 3] = n12[(i, j)];
                out[j + 3][i] = n12[(i, j)];
                out[i + 3][j + 3] = p22[(i, j)];
            }
            out[i][i] += qp;
            out[i + 3][i + 3] += BIAS_WALK * dt;
        }
        state.covariance = out;
    }

    /// A USBL fix at the true position `truth` (one normal triple from `rng`), fused by the
    /// Kalman update with H = [I 0], R = σ² I.
    pub fn fix(&self, state: &mut NavState, truth: [f64; 3], rng: &mut Pcg64) {
        let n = normal3(rng);
        let sigma = self.fix_sigma(truth);
        let z = Vector3::new(
            truth[0] + sigma * n[0],
            truth[1] + sigma * n[1],
            truth[2] + sigma * n[2],
        );
        let p = rows_to_matrix(&state.covariance);
        let mut h = SMatrix::<f64, 3, 6>::zeros();
        for k in 0..3 {
            h[(k, k)] = 1.0;
        }
        let s = h * p * h.transpose() + Matrix3::identity() * sigma.powi(2).max(1e-12);
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k = p * h.transpose() * s_inv;
        let x = Vector6::from_row_slice(&state.estimate);
        let innovation = z - Vector3::new(x[0], x[1], x[2]);
        let x = x + k * innovation;
        // Joseph form: stays symmetric positive semi-definite.
        let ikh = Matrix6::identity() - k * h;
        let r = Matrix3::identity() * sigma.powi(2);
        let p = ikh * p * ikh.transpose() + k * r * k.transpose();
        state.estimate.copy_from_slice(x.as_slice());
        state.covariance = matrix_to_rows(&(0.5 * (p + p.transpose())));
        state.fixes += 1;
    }

    /// The pressure sensor's depth at the true depth `z` (one normal triple from `rng`, its
    /// first used), fused by the scalar Kalman update with H = e_z, R = `depth_noise`²:
    /// K = P e_z / s, P ← P − (P e_z)(P e_z)ᵀ / s with s = P_zz + R (symmetric by construction).
    pub fn depth(&self, state: &mut NavState, z: f64, rng: &mut Pcg64) {
        let n = normal3(rng);
        let r = self.depth_noise.powi(2).max(1e-12);
        let measured = z + self.depth_noise * n[0];
        let p = &mut state.covariance;
        let col: [f64; 6] = std::array::from_fn(|i| p[i][2]);
        let s = col[2] + r;
        let innovation = measured - state.estimate[2];
        for i in 0..6 {
            state.estimate[i] += col[i] / s * innovation;
            for j in 0..6 {
                p[i][j] -= col[i] * col[j] / s;
            }
        }
    }
}

/// One vehicle's navigation filter and its DVL's bias.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NavState {
    /// [x y z] inertial position estimate (m) and [b_u b_v b_w] DVL bias estimate (m/s).
    pub estimate: [f64; 6],
    /// The filter's covariance, by rows.
    pub covariance: [[f64; 6]; 6],
    /// The DVL's true bias this episode (m/s, body axes).
    pub bias: [f64; 3],
    /// The DVL's latest reading (m/s, body axes).
    pub dvl: [f64; 3],
    /// USBL fixes fused so far.
    pub fixes: u64,
    /// The estimated current (inertial, m/s) with `current = "water_track"`: `None` before
    /// its first sample and with the oracle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current: Option<[f64; 3]>,
    /// The water track's true bias this episode (m/s, body axes; zero with the oracle).
    #[serde(default, skip_serializing_if = "is_zero3")]
    pub current_bias: [f64; 3],
}

impl NavState {
    /// The filter's position standard deviations (m).
    pub fn position_sigma(&self) -> [f64; 3] {
        [
            self.covariance[0][0].max(0.0).sqrt(),
            self.covariance[1][1].max(0.0).sqrt(),
            self.covariance[2][2].max(0.0).sqrt(),
        ]
    }
}

fn matrix_to_rows(m: &Matrix6<f64>) -> [[f64; 6]; 6] {
    let mut out = [[0.0; 6]; 6];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = m[(i, j)];
        }
    }
    out
}

fn rows_to_matrix(rows: &[[f64; 6]; 6]) -> Matrix6<f64> {
    Matrix6::from_fn(|i, j| rows[i][j])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dead_reckoning_drifts_by_the_bias_and_a_fix_pulls_it_back() {
        let c = NavigationConfig {
            dvl_bias: 0.02,
            initial_error: 0.0,
            ..NavigationConfig::default()
        };
        let mut rng = crate::rng::stream(3, crate::rng::Purpose::Sensors);
        let mut s = c.start([0.0; 3], &mut rng);
        s.bias = [0.02, 0.0, 0.0];
        let rot = Matrix3::identity();
        // 100 s at 1 m/s north: the estimate runs 2 m ahead.
        let mut truth = [0.0; 3];
        for _ in 0..1000 {
            truth[0] += 0.1;
            let dvl = c.dvl(&s, [1.0, 0.0, 0.0], &mut rng);
            c.predict(&mut s, dvl, &rot, 0.1);
        }
        // White DVL noise adds 0.01 · 0.1 · √1000 ≈ 0.03 m.
        assert!((s.estimate[0] - truth[0] - 2.0).abs() < 0.2);
        // The filter knows its drift: σ ≈ 100 s × 0.02 m/s.
        let before = s.position_sigma()[0];
        assert!(before > 1.5 && before < 2.5, "{before}");
        c.fix(&mut s, truth, &mut rng);
        assert!((s.estimate[0] - truth[0]).abs() < 0.5);
        assert!(s.position_sigma()[0] < before);
        assert_eq!(s.fixes, 1);
    }

    #[test]
    fn a_depth_sensor_holds_the_depth_estimate_to_its_noise() {
        let c = NavigationConfig {
            fix_period: 0.0,
            depth_noise: 0.02,
            ..NavigationConfig::default()
        };
        let mut rng = crate::rng::stream(5, crate::rng::Purpose::Sensors);
        let mut s = c.start([0.0; 3], &mut rng);
        s.bias = [0.0, 0.0, 0.02];
        let rot = Matrix3::identity();
        let mut worst: f64 = 0.0;
        for k in 0..2000 {
            let dvl = c.dvl(&s, [1.0, 0.0, 0.0], &mut rng);
            c.predict(&mut s, dvl, &rot, 0.1);
            c.depth(&mut s, 0.0, &mut rng);
            if k > 100 {
                worst = worst.max(s.estimate[2].abs());
            }
        }
        // Dead reckoning alone would be 4 m deep by now (0.02 m/s × 200 s); the pressure
        // sensor keeps it within a few of its 2 cm samples, and the filter says so.
        assert!(worst < 0.05, "{worst}");
        assert!(s.position_sigma()[2] < 0.02, "{:?}", s.position_sigma());
        // It learns the heave bias the depth contradicts.
        assert!((s.estimate[5] - 0.02).abs() < 0.005, "{:?}", s.estimate);
    }

    /// The water-track estimate's statistics against its configuration: the bias it keeps, the
    /// noise left after the low-pass (σ √(a / (2 − a)) per axis) and the lag of a step.
    #[test]
    fn the_water_track_current_has_its_configured_noise_bias_and_lag() {
        let c = NavigationConfig {
            current: CurrentEstimate::WaterTrack,
            current_noise: Some(0.02),
            current_bias: Some(0.0),
            current_time_constant: Some(2.0),
            ..NavigationConfig::default()
        };
        let (dt, id) = (0.1, Matrix3::identity());
        let mut rng = crate::rng::stream(11, crate::rng::Purpose::Sensors);
        let mut s = c.start([0.0; 3], &mut rng);
        s.current_bias = [0.01, -0.005, 0.0];
        let water = [0.3, -0.2, 0.0];
        let mut errs = Vec::new();
        for k in 0..20_000 {
            c.sample_current(&mut s, water, &id, &id, dt, &mut rng);
            if k > 200 {
                let e = s.current.unwrap();
                errs.push([e[0] - water[0], e[1] - water[1], e[2] - water[2]]);
            }
        }
        let n = errs.len() as f64;
        let a = 1.0 - (-dt / 2.0f64).exp();
        let expected_sd = 0.02 * (a / (2.0 - a)).sqrt();
        for (k, bias) in [0.01, -0.005, 0.0].into_iter().enumerate() {
            let mean = errs.iter().map(|e| e[k]).sum::<f64>() / n;
            let sd = (errs.iter().map(|e| (e[k] - mean).powi(2)).sum::<f64>() / n).sqrt();
            assert!(
                (mean - bias).abs() < 0.001,
                "axis {k}: mean error {mean}, bias {bias}"
            );
            assert!(
                (sd / expected_sd - 1.0).abs() < 0.1,
                "axis {k}: sd {sd} vs {expected_sd}"
            );
        }
        // The lag: a step of the current is 1 − 1/e of the way after one time constant.
        let mut s = c.start([0.0; 3], &mut rng);
        s.current_bias = [0.0; 3];
        let quiet = NavigationConfig {
            current_noise: Some(0.0),
            ..c
        };
        quiet.sample_current(&mut s, [0.0; 3], &id, &id, dt, &mut rng);
        for _ in 0..20 {
            quiet.sample_current(&mut s, [1.0, 0.0, 0.0], &id, &id, dt, &mut rng);
        }
        let x = s.current.unwrap()[0];
        assert!((x - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{x}");
        // The sample is taken in the true body axes and rotated back by the measured attitude:
        // a heading error rotates the estimate.
        let yaw = crate::kinematics::Attitude::new(0.0, 0.0, 0.1).rotation();
        let mut s = c.start([0.0; 3], &mut rng);
        s.current_bias = [0.0; 3];
        quiet.sample_current(&mut s, [1.0, 0.0, 0.0], &id, &yaw, dt, &mut rng);
        let e = s.current.unwrap();
        assert!((e[1] - 0.1f64.sin()).abs() < 1e-12, "{e:?}");
    }

    #[test]
    fn water_track_keys_need_the_water_track() {
        let c = NavigationConfig {
            current_noise: Some(0.02),
            ..NavigationConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("navigation.current_noise") && e.contains("water_track"),
            "{e}"
        );
        let mut c = NavigationConfig {
            current: CurrentEstimate::WaterTrack,
            current_time_constant: Some(-1.0),
            ..NavigationConfig::default()
        };
        c.resolve();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("navigation.current_time_constant"), "{e}");
        assert_eq!(c.current_noise, Some(CURRENT_NOISE));
    }
}
