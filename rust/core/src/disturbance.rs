//! The bounded, seeded, slowly varying disturbance force d_o (paper eq. 7 and Sec. 5).

use rand::RngExt;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;

fn default_bound() -> [f64; 3] {
    [20.0, 20.0, 0.0]
}
fn default_components() -> usize {
    3
}
fn default_frequency_range() -> [f64; 2] {
    [0.01, 0.1]
}

/// The `[disturbance]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Bound b per inertial axis (N): |d_i| ≤ b_i, each in [0, [`MAX_BOUND`]].
    #[serde(default = "default_bound")]
    pub bound: [f64; 3],
    /// Number of sinusoids per axis, 1 to 16.
    #[serde(default = "default_components")]
    pub components: usize,
    /// Range of the sinusoids' frequencies [f_min, f_max] (Hz): 0 < f_min ≤ f_max ≤ the
    /// physics step's Nyquist frequency 1 / (2 physics_dt) (faster sinusoids alias).
    #[serde(default = "default_frequency_range")]
    pub frequency_range: [f64; 2],
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self {
            bound: default_bound(),
            components: default_components(),
            frequency_range: default_frequency_range(),
        }
    }
}

/// Largest disturbance bound (N): 500 times the paper's 20 N, beyond any AUV's thrust.
pub const MAX_BOUND: f64 = 1e4;

impl DisturbanceConfig {
    /// Check the section; `physics_dt` (s) sets the highest frequency (its Nyquist frequency).
    pub fn validate(&self, physics_dt: f64) -> Result<(), ScenarioError> {
        for (i, &b) in self.bound.iter().enumerate() {
            crate::limits::check_range(
                &format!("disturbance.bound[{i}]"),
                b,
                0.0,
                MAX_BOUND,
                " N",
            )?;
        }
        if self.components == 0 || self.components > 16 {
            return Err(ScenarioError::invalid(
                "disturbance.components",
                format!("must be in 1..=16, got {}", self.components),
            ));
        }
        let [lo, hi] = self.frequency_range;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo) {
            return Err(ScenarioError::invalid(
                "disturbance.frequency_range",
                format!("must be [f_min, f_max] with 0 < f_min ≤ f_max, got [{lo}, {hi}]"),
            ));
        }
        let nyquist = 0.5 / physics_dt;
        if hi > nyquist {
            return Err(ScenarioError::invalid(
                "disturbance.frequency_range",
                format!(
                    "f_max must be at most the physics step's Nyquist frequency 1 / (2 \
                     physics_dt) = {nyquist} Hz (a faster sinusoid aliases), got {hi}"
                ),
            ));
        }
        Ok(())
    }

    /// Draw one vehicle's series: per axis, per sinusoid (amplitude, angular frequency, phase).
    /// Appends 3 × components × 3 numbers to `out`.
    pub fn draw(&self, rng: &mut Pcg64, out: &mut Vec<f64>) {
        let [lo, hi] = self.frequency_range;
        for axis in 0..3 {
            let start = out.len();
            let mut total = 0.0;
            for _ in 0..self.components {
                let w = 0.5 + 0.5 * rng.random::<f64>();
                let f = lo + (hi - lo) * rng.random::<f64>();
                let phase = std::f64::consts::TAU * rng.random::<f64>();
                total += w;
                out.extend_from_slice(&[w, std::f64::consts::TAU * f, phase]);
            }
            for j in 0..self.components {
                out[start + 3 * j] *= self.bound[axis] / total;
            }
        }
    }

    /// The force at t0 + k·h for k = 0, 1, …, out.len()/3 − 1 (`out[3k + axis]`), by a
    /// recurrence instead of a sine per sinusoid and point: each sinusoid's (sin, cos) at t0
    /// comes from libm, then the phasor is rotated by ω h per point,
    /// (s, c) ← (s cos ωh + c sin ωh, c cos ωh − s sin ωh). Each rotation adds at most a few
    /// units in the last place to the phasor, so after K points the force is off the exact
    /// sum by about b (4 K ε + ε |ω t|) (ε = 2⁻⁵², b the axis bound; the second term is the
    /// rounding of the sine's argument ω t + φ, which the direct sum has too): for a control step
    /// of 10 physics steps (K = 20) and t ≤ 1500 s, under 5 · 10⁻¹² N for the paper's 20 N
    /// (tested against the direct sum). The world anchors the recurrence anew every control step.
    pub fn series(&self, s: &[f64], t0: f64, h: f64, out: &mut [f64]) {
        let n = self.components;
        let points = out.len() / 3;
        out.fill(0.0);
        for axis in 0..3 {
            if self.bound[axis] == 0.0 {
                continue;
            }
            for c in s[axis * 3 * n..(axis + 1) * 3 * n].chunks_exact(3) {
                let (a, w, phase) = (c[0], c[1], c[2]);
                let (mut sn, mut cs) = (w * t0 + phase).sin_cos();
                let (sd, cd) = (w * h).sin_cos();
                for k in 0..points {
                    out[3 * k + axis] += a * sn;
                    let next = sn * cd + cs * sd;
                    cs = cs * cd - sn * sd;
                    sn = next;
                }
            }
        }
    }

    /// Evaluate a drawn series at time t.
    #[inline]
    pub fn force(&self, series: &[f64], t: f64) -> [f64; 3] {
        let mut d = [0.0; 3];
        let n = self.components;
        for (axis, out) in d.iter_mut().enumerate() {
            if self.bound[axis] == 0.0 {
                continue;
            }
            let s = &series[axis * 3 * n..(axis + 1) * 3 * n];
            *out = s
                .chunks_exact(3)
                .map(|c| c[0] * (c[1] * t + c[2]).sin())
                .sum();
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_recurrence_is_the_sum_of_sines() {
        let cfg = DisturbanceConfig::default();
        let mut rng = Pcg64::seed_from_u64(3);
        let mut s = vec![];
        cfg.draw(&mut rng, &mut s);
        let mut out = vec![0.0; 21 * 3];
        let mut worst: f64 = 0.0;
        for step in 0..5000u32 {
            // Control steps of 10 physics steps of 0.01 s, far into an episode.
            let t0 = f64::from(step) * 0.1 + 1000.0;
            cfg.series(&s, t0, 0.005, &mut out);
            for k in 0..21u32 {
                let direct = cfg.force(&s, t0 + f64::from(k) * 0.005);
                for axis in 0..3 {
                    worst = worst.max((out[3 * k as usize + axis] - direct[axis]).abs());
                }
            }
        }
        assert!(worst < 5e-12, "{worst:e} N");
    }

    #[test]
    fn bounded_seeded_and_slow() {
        let cfg = DisturbanceConfig::default();
        let series = |seed| {
            let mut rng = Pcg64::seed_from_u64(seed);
            let mut s = vec![];
            cfg.draw(&mut rng, &mut s);
            s
        };
        let a = series(9);
        assert_eq!(a, series(9));
        assert_ne!(a, series(10));
        let mut prev = cfg.force(&a, 0.0);
        for k in 1..200_000 {
            let t = f64::from(k) * 0.01;
            let d = cfg.force(&a, t);
            assert!(d[0].abs() <= 20.0 && d[1].abs() <= 20.0 && d[2] == 0.0);
            // Slowly varying: at most 2π f_max b per second.
            assert!((d[0] - prev[0]).abs() <= 0.01 * std::f64::consts::TAU * 0.1 * 20.0 + 1e-12);
            prev = d;
        }
    }
}
