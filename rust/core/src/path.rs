//! Leader paths: helix (the paper's spiral), lawnmower survey, smooth waypoints, and any
//! time-stamped sampled curve. Each gives the desired position, velocity and acceleration at
//! time t; the desired heading follows the horizontal velocity.

use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::limits;

/// The `[path]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PathConfig {
    /// A helix about a vertical axis: constant speed, constant depth rate.
    Helix {
        center: [f64; 2],
        radius: f64,
        /// Depth at t = 0 (m).
        start_depth: f64,
        /// Depth rate (m/s, positive = descending).
        depth_rate: f64,
        /// Speed along the path (m/s).
        speed: f64,
        /// Polar angle of the start point (rad, from +x towards +y).
        #[serde(default)]
        start_angle: f64,
        /// Turn clockwise seen from above (towards −y from +x)?
        #[serde(default)]
        clockwise: bool,
    },
    /// A boustrophedon survey: `lanes` parallel lanes, joined by half-circle turns.
    Lawnmower {
        origin: [f64; 2],
        /// Direction of the first lane (rad).
        #[serde(default)]
        heading: f64,
        lane_length: f64,
        lane_spacing: f64,
        lanes: usize,
        depth: f64,
        speed: f64,
    },
    /// A smooth curve (centripetal Catmull–Rom) through the points, flown at constant speed.
    Waypoints { points: Vec<[f64; 3]>, speed: f64 },
    /// A sampled curve with times: cubic Hermite interpolation of position in time.
    Samples {
        times: Vec<f64>,
        points: Vec<[f64; 3]>,
    },
}

/// Desired motion at one instant (inertial).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PathPoint {
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    pub acceleration: [f64; 3],
}

impl PathPoint {
    /// Desired heading (rad) and its rate from the horizontal velocity.
    pub fn heading(&self) -> (f64, f64) {
        let [vx, vy, _] = self.velocity;
        let [ax, ay, _] = self.acceleration;
        let s2 = vx * vx + vy * vy;
        if s2 < 1e-12 {
            return (0.0, 0.0);
        }
        (vy.atan2(vx), (vx * ay - vy * ax) / s2)
    }
}

/// A compiled path.
#[derive(Debug, Clone)]
pub enum Path {
    Helix {
        c: [f64; 2],
        r: f64,
        z0: f64,
        zdot: f64,
        phi0: f64,
        omega: f64,
    },
    /// Arc-length table of a Catmull–Rom spline, flown at `speed`.
    Spline {
        points: Vec<[f64; 3]>,
        /// Cumulative arc length at each table entry and the spline parameter there.
        table: Vec<(f64, f64)>,
        speed: f64,
    },
    Samples {
        times: Vec<f64>,
        points: Vec<[f64; 3]>,
    },
}

/// A length the path divides by, or a speed: finite, ≥ 1 mm (≥ 1 mm/s), speeds ≤ 50 m/s.
fn check_pos(field: &str, v: f64) -> Result<(), ScenarioError> {
    let hi = if field == "speed" {
        limits::MAX_SPEED
    } else {
        limits::MAX_MAGNITUDE
    };
    limits::check_range(&format!("path.{field}"), v, limits::MIN_LENGTH, hi, "")
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Centripetal Catmull–Rom point on segment i (between points i and i+1) at u ∈ [0, 1].
fn catmull_rom(p: &[[f64; 3]], i: usize, u: f64) -> [f64; 3] {
    let n = p.len();
    let p1 = p[i];
    let p2 = p[i + 1];
    // Mirror the ends so the curve passes through the first and last points.
    let p0 = if i == 0 {
        [
            2.0 * p1[0] - p2[0],
            2.0 * p1[1] - p2[1],
            2.0 * p1[2] - p2[2],
        ]
    } else {
        p[i - 1]
    };
    let p3 = if i + 2 >= n {
        [
            2.0 * p2[0] - p1[0],
            2.0 * p2[1] - p1[1],
            2.0 * p2[2] - p1[2],
        ]
    } else {
        p[i + 2]
    };
    let knot = |a: [f64; 3], b: [f64; 3]| norm(sub(b, a)).sqrt().max(1e-9);
    let t0 = 0.0;
    let t1 = t0 + knot(p0, p1);
    let t2 = t1 + knot(p1, p2);
    let t3 = t2 + knot(p2, p3);
    let t = t1 + u * (t2 - t1);
    let lerp = |a: [f64; 3], b: [f64; 3], ta: f64, tb: f64| {
        let w = (t - ta) / (tb - ta);
        [
            a[0] + w * (b[0] - a[0]),
            a[1] + w * (b[1] - a[1]),
            a[2] + w * (b[2] - a[2]),
        ]
    };
    let a1 = lerp(p0, p1, t0, t1);
    let a2 = lerp(p1, p2, t1, t2);
    let a3 = lerp(p2, p3, t2, t3);
    let b1 = lerp(a1, a2, t0, t2);
    let b2 = lerp(a2, a3, t1, t3);
    lerp(b1, b2, t1, t2)
}

const SAMPLES_PER_SEGMENT: usize = 64;

impl Path {
    pub fn new(cfg: &PathConfig) -> Result<Self, ScenarioError> {
        match cfg {
            PathConfig::Helix {
                center,
                radius,
                start_depth,
                depth_rate,
                speed,
                start_angle,
                clockwise,
            } => {
                check_pos("radius", *radius)?;
                check_pos("speed", *speed)?;
                if !(depth_rate.is_finite() && depth_rate.abs() < *speed) {
                    return Err(ScenarioError::invalid(
                        "path.depth_rate",
                        "must be finite and slower than path.speed",
                    ));
                }
                let horizontal = (speed * speed - depth_rate * depth_rate).sqrt();
                let sign = if *clockwise { -1.0 } else { 1.0 };
                Ok(Self::Helix {
                    c: *center,
                    r: *radius,
                    z0: *start_depth,
                    zdot: *depth_rate,
                    phi0: *start_angle,
                    omega: sign * horizontal / radius,
                })
            }
            PathConfig::Lawnmower {
                origin,
                heading,
                lane_length,
                lane_spacing,
                lanes,
                depth,
                speed,
            } => {
                check_pos("lane_length", *lane_length)?;
                check_pos("lane_spacing", *lane_spacing)?;
                check_pos("speed", *speed)?;
                if *lanes == 0 || *lanes > limits::MAX_LANES {
                    return Err(ScenarioError::invalid(
                        "path.lanes",
                        format!("must be within [1, {}], got {lanes}", limits::MAX_LANES),
                    ));
                }
                let (s, c) = heading.sin_cos();
                let along = [c, s];
                let across = [-s, c];
                let mut pts = Vec::new();
                let at = |a: f64, b: f64| {
                    [
                        origin[0] + a * along[0] + b * across[0],
                        origin[1] + a * along[1] + b * across[1],
                        *depth,
                    ]
                };
                for lane in 0..*lanes {
                    let b = lane as f64 * lane_spacing;
                    let (a0, a1) = if lane % 2 == 0 {
                        (0.0, *lane_length)
                    } else {
                        (*lane_length, 0.0)
                    };
                    pts.push(at(a0, b));
                    pts.push(at(a1, b));
                    if lane + 1 < *lanes {
                        // A rounded turn: a point half a spacing beyond the lane end.
                        let out = if lane % 2 == 0 { 0.5 } else { -0.5 } * lane_spacing;
                        pts.push(at(a1 + out, b + 0.5 * lane_spacing));
                    }
                }
                Self::spline(pts, *speed, "path.lanes")
            }
            PathConfig::Waypoints { points, speed } => {
                check_pos("speed", *speed)?;
                Self::spline(points.clone(), *speed, "path.points")
            }
            PathConfig::Samples { times, points } => {
                if times.len() != points.len() || times.len() < 2 {
                    return Err(ScenarioError::invalid(
                        "path.times",
                        "need at least two samples and one time per point",
                    ));
                }
                if times.windows(2).any(|w| {
                    (w[1] - w[0]).partial_cmp(&1e-3) == Some(std::cmp::Ordering::Less)
                        || (w[1] - w[0]).is_nan()
                }) {
                    return Err(ScenarioError::invalid(
                        "path.times",
                        "times must be finite and increase by at least 1 ms from sample to sample",
                    ));
                }
                if points.iter().flatten().chain(times).any(|v| !v.is_finite()) {
                    return Err(ScenarioError::invalid(
                        "path.points",
                        "times and points must be finite",
                    ));
                }
                Ok(Self::Samples {
                    times: times.clone(),
                    points: points.clone(),
                })
            }
        }
    }

    fn spline(points: Vec<[f64; 3]>, speed: f64, field: &str) -> Result<Self, ScenarioError> {
        if points.len() < 2 || points.len() > limits::MAX_PATH_POINTS {
            return Err(ScenarioError::invalid(
                field,
                format!(
                    "need 2 to {} points, got {}",
                    limits::MAX_PATH_POINTS,
                    points.len()
                ),
            ));
        }
        if points.iter().flatten().any(|v| !v.is_finite()) {
            return Err(ScenarioError::invalid(field, "points must be finite"));
        }
        if points.windows(2).any(|w| norm(sub(w[1], w[0])) < 1e-6) {
            return Err(ScenarioError::invalid(
                field,
                "consecutive points must differ",
            ));
        }
        let segs = points.len() - 1;
        let mut table = vec![(0.0, 0.0)];
        let mut prev = points[0];
        let mut s = 0.0;
        for i in 0..segs {
            for k in 1..=SAMPLES_PER_SEGMENT {
                let u = k as f64 / SAMPLES_PER_SEGMENT as f64;
                let p = catmull_rom(&points, i, u);
                s += norm(sub(p, prev));
                prev = p;
                table.push((s, i as f64 + u));
            }
        }
        Ok(Self::Spline {
            points,
            table,
            speed,
        })
    }

    fn spline_position(points: &[[f64; 3]], table: &[(f64, f64)], s: f64) -> [f64; 3] {
        let total = table.last().map_or(0.0, |e| e.0);
        let s = s.clamp(0.0, total);
        let k = table.partition_point(|e| e.0 < s).clamp(1, table.len() - 1);
        let (s0, u0) = table[k - 1];
        let (s1, u1) = table[k];
        let u = if s1 > s0 {
            u0 + (s - s0) / (s1 - s0) * (u1 - u0)
        } else {
            u1
        };
        let i = (u.floor() as usize).min(points.len() - 2);
        catmull_rom(points, i, u - i as f64)
    }

    /// Position along the path at time t (held at the end of a finite path).
    pub fn position(&self, t: f64) -> [f64; 3] {
        match self {
            Self::Helix {
                c,
                r,
                z0,
                zdot,
                phi0,
                omega,
            } => {
                let (s, co) = (phi0 + omega * t).sin_cos();
                [c[0] + r * co, c[1] + r * s, z0 + zdot * t]
            }
            Self::Spline {
                points,
                table,
                speed,
            } => Self::spline_position(points, table, speed * t),
            Self::Samples { times, points } => hermite(times, points, t).0,
        }
    }

    /// Position, velocity and acceleration at time t.
    pub fn at(&self, t: f64) -> PathPoint {
        match self {
            Self::Helix {
                c,
                r,
                z0,
                zdot,
                phi0,
                omega,
            } => {
                let (s, co) = (phi0 + omega * t).sin_cos();
                PathPoint {
                    position: [c[0] + r * co, c[1] + r * s, z0 + zdot * t],
                    velocity: [-r * omega * s, r * omega * co, *zdot],
                    acceleration: [-r * omega * omega * co, -r * omega * omega * s, 0.0],
                }
            }
            Self::Samples { times, points } => {
                let (p, v, a) = hermite(times, points, t);
                PathPoint {
                    position: p,
                    velocity: v,
                    acceleration: a,
                }
            }
            Self::Spline { .. } => {
                // Central differences of the arc-length-parametrised spline (smooth inside).
                let h = 0.02;
                let p0 = self.position(t - h);
                let p1 = self.position(t);
                let p2 = self.position(t + h);
                let mut v = [0.0; 3];
                let mut a = [0.0; 3];
                for i in 0..3 {
                    v[i] = (p2[i] - p0[i]) / (2.0 * h);
                    a[i] = (p2[i] - 2.0 * p1[i] + p0[i]) / (h * h);
                }
                if t <= 0.0 {
                    let p3 = self.position(h);
                    for i in 0..3 {
                        v[i] = (p3[i] - p1[i]) / h;
                        a[i] = 0.0;
                    }
                }
                PathPoint {
                    position: p1,
                    velocity: v,
                    acceleration: a,
                }
            }
        }
    }

    /// Duration of a finite path at its speed (None for the helix).
    pub fn duration(&self) -> Option<f64> {
        match self {
            Self::Helix { .. } => None,
            Self::Spline { table, speed, .. } => table.last().map(|e| e.0 / speed),
            Self::Samples { times, .. } => times.last().copied(),
        }
    }
}

/// Cubic Hermite interpolation with finite-difference tangents (Catmull–Rom in time).
fn hermite(times: &[f64], points: &[[f64; 3]], t: f64) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let n = times.len();
    if t <= times[0] {
        return (points[0], [0.0; 3], [0.0; 3]);
    }
    if t >= times[n - 1] {
        return (points[n - 1], [0.0; 3], [0.0; 3]);
    }
    let k = times.partition_point(|&x| x <= t).clamp(1, n - 1) - 1;
    let tangent = |j: usize| -> [f64; 3] {
        let (a, b) = (j.saturating_sub(1), (j + 1).min(n - 1));
        let dt = times[b] - times[a];
        let d = sub(points[b], points[a]);
        [d[0] / dt, d[1] / dt, d[2] / dt]
    };
    let (t0, t1) = (times[k], times[k + 1]);
    let h = t1 - t0;
    let s = (t - t0) / h;
    let (m0, m1) = (tangent(k), tangent(k + 1));
    let (p0, p1) = (points[k], points[k + 1]);
    let mut p = [0.0; 3];
    let mut v = [0.0; 3];
    let mut a = [0.0; 3];
    for i in 0..3 {
        let (h00, h10, h01, h11) = (
            2.0 * s * s * s - 3.0 * s * s + 1.0,
            s * s * s - 2.0 * s * s + s,
            -2.0 * s * s * s + 3.0 * s * s,
            s * s * s - s * s,
        );
        p[i] = h00 * p0[i] + h10 * h * m0[i] + h01 * p1[i] + h11 * h * m1[i];
        let (d00, d10, d01, d11) = (
            6.0 * s * s - 6.0 * s,
            3.0 * s * s - 4.0 * s + 1.0,
            -6.0 * s * s + 6.0 * s,
            3.0 * s * s - 2.0 * s,
        );
        v[i] = (d00 * p0[i] + d10 * h * m0[i] + d01 * p1[i] + d11 * h * m1[i]) / h;
        let (e00, e10, e01, e11) = (
            12.0 * s - 6.0,
            6.0 * s - 4.0,
            -12.0 * s + 6.0,
            6.0 * s - 2.0,
        );
        a[i] = (e00 * p0[i] + e10 * h * m0[i] + e01 * p1[i] + e11 * h * m1[i]) / (h * h);
    }
    (p, v, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helix_has_constant_speed_and_radius() {
        let p = Path::new(&PathConfig::Helix {
            center: [40.0, 40.0],
            radius: 20.0,
            start_depth: 3.0,
            depth_rate: 0.05,
            speed: 1.0,
            start_angle: 0.0,
            clockwise: false,
        })
        .unwrap();
        for k in 0..100 {
            let q = p.at(f64::from(k) * 1.7);
            let v = q.velocity;
            assert!((norm(v) - 1.0).abs() < 1e-12);
            let r = (q.position[0] - 40.0).hypot(q.position[1] - 40.0);
            assert!((r - 20.0).abs() < 1e-9);
        }
    }

    #[test]
    fn waypoints_pass_through_the_points_at_constant_speed() {
        let pts = vec![
            [0.0, 0.0, 5.0],
            [20.0, 0.0, 5.0],
            [20.0, 20.0, 8.0],
            [40.0, 25.0, 8.0],
        ];
        let p = Path::new(&PathConfig::Waypoints {
            points: pts.clone(),
            speed: 1.5,
        })
        .unwrap();
        assert!(norm(sub(p.position(0.0), pts[0])) < 1e-9);
        let end = p.duration().unwrap();
        assert!(norm(sub(p.position(end), pts[3])) < 1e-9);
        for k in 1..50 {
            let t = end * f64::from(k) / 50.0;
            let v = p.at(t).velocity;
            assert!((norm(v) - 1.5).abs() < 0.02, "speed {} at {t}", norm(v));
        }
    }

    #[test]
    fn lawnmower_covers_its_lanes() {
        let p = Path::new(&PathConfig::Lawnmower {
            origin: [10.0, 10.0],
            heading: 0.0,
            lane_length: 50.0,
            lane_spacing: 10.0,
            lanes: 4,
            depth: 6.0,
            speed: 1.0,
        })
        .unwrap();
        let end = p.position(p.duration().unwrap());
        assert!(
            (end[1] - 40.0).abs() < 1e-9 && (end[0] - 10.0).abs() < 1e-9,
            "{end:?}"
        );
    }

    #[test]
    fn samples_interpolate_and_differentiate() {
        let times: Vec<f64> = (0..20).map(f64::from).collect();
        let points: Vec<[f64; 3]> = times.iter().map(|t| [2.0 * t, 0.5 * t, 4.0]).collect();
        let p = Path::new(&PathConfig::Samples { times, points }).unwrap();
        let q = p.at(7.3);
        assert!((q.position[0] - 14.6).abs() < 1e-12);
        assert!((q.velocity[0] - 2.0).abs() < 1e-12 && q.acceleration[0].abs() < 1e-9);
    }
}
