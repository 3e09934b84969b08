//! Leader–follower formations: follower slots as offsets in the leader's horizontal frame.

use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;

/// Formation shapes; `custom` takes explicit offsets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// Rows behind the leader, row r holding r + 1 slots (two followers: the paper's triangle).
    #[default]
    Triangle,
    /// Line abreast, alternating left and right.
    Line,
    /// Pairs behind on both sides at 45°.
    V,
    /// Left, right and tail slots, repeated behind.
    Diamond,
    /// In trail behind the leader.
    Column,
    Custom,
}

/// The `[formation]` section. The first vehicle is the leader, the rest follow in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationConfig {
    #[serde(default)]
    pub shape: Shape,
    /// Slot spacing (m).
    #[serde(default = "default_spacing")]
    pub spacing: f64,
    /// Explicit offsets [forward, starboard, down] in the leader's frame (`shape = "custom"`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub offsets: Vec<[f64; 3]>,
    /// What the slots are attached to: the leader's desired path (`leader_path`, the paper's
    /// "the leader … generates the desired path of the 2 followers") or the leader's measured
    /// pose and velocity (`leader_state`).
    #[serde(default)]
    pub anchor: Anchor,
    /// With `anchor = "leader_state"`: the followers receive the leader's broadcast pose and
    /// velocity this late (s, rounded to control steps) and dead-reckon it to now.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub comm_delay: f64,
    /// Noise on the broadcast position (m, per axis, standard deviation).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub comm_position_noise: f64,
    /// Noise on the broadcast velocity (m/s, per axis, standard deviation).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub comm_velocity_noise: f64,
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// What the leader broadcasts each control step: its navigation solution (inertial position,
/// inertial velocity, heading and turn rate), stamped with the time it was measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Broadcast {
    pub time: f64,
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    pub yaw: f64,
    pub yaw_rate: f64,
}

impl Broadcast {
    /// The broadcast dead-reckoned to time `t` (constant velocity and turn rate).
    pub fn at(&self, t: f64) -> ([f64; 3], [f64; 3], f64, f64) {
        let age = t - self.time;
        let p = [
            self.position[0] + self.velocity[0] * age,
            self.position[1] + self.velocity[1] * age,
            self.position[2] + self.velocity[2] * age,
        ];
        (
            p,
            self.velocity,
            self.yaw + self.yaw_rate * age,
            self.yaw_rate,
        )
    }
}

/// The frame follower slots ride in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Anchor {
    #[default]
    LeaderPath,
    LeaderState,
    /// The leader's navigation state as each follower last heard it over the `[acoustic]`
    /// link, dead-reckoned to now.
    Acoustic,
}

fn default_spacing() -> f64 {
    4.0
}

impl FormationConfig {
    /// Offsets of `n` followers in the leader's horizontal frame (x forward, y starboard,
    /// z down). Follower 0 of the triangle, V and line is on the left (port, −y).
    pub fn offsets(&self, n: usize) -> Result<Vec<[f64; 3]>, ScenarioError> {
        crate::limits::check_std("formation.comm_delay", self.comm_delay, 60.0)?;
        crate::limits::check_std(
            "formation.comm_position_noise",
            self.comm_position_noise,
            100.0,
        )?;
        crate::limits::check_std(
            "formation.comm_velocity_noise",
            self.comm_velocity_noise,
            10.0,
        )?;
        if self.anchor != Anchor::LeaderState
            && (self.comm_delay > 0.0
                || self.comm_position_noise > 0.0
                || self.comm_velocity_noise > 0.0)
        {
            return Err(ScenarioError::invalid(
                "formation.comm_delay",
                "communication delay and noise apply to anchor = \"leader_state\" only \
                 (the leader's desired path is known to every follower; the acoustic \
                 link has its own [acoustic] section)",
            ));
        }
        let s = self.spacing;
        if !(s.is_finite() && s > 0.0) {
            return Err(ScenarioError::invalid(
                "formation.spacing",
                format!("must be finite and > 0 m, got {s}"),
            ));
        }
        let side = |i: usize| if i % 2 == 0 { -1.0 } else { 1.0 };
        let out = match self.shape {
            Shape::Custom => {
                if self.offsets.len() != n {
                    return Err(ScenarioError::invalid(
                        "formation.offsets",
                        format!("{} offsets for {n} followers", self.offsets.len()),
                    ));
                }
                if self.offsets.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(ScenarioError::invalid(
                        "formation.offsets",
                        "must be finite",
                    ));
                }
                self.offsets.clone()
            }
            Shape::V => (0..n)
                .map(|i| {
                    let r = (i / 2 + 1) as f64;
                    [-r * s, side(i) * r * s, 0.0]
                })
                .collect(),
            Shape::Line => (0..n)
                .map(|i| [0.0, side(i) * (i / 2 + 1) as f64 * s, 0.0])
                .collect(),
            Shape::Column => (0..n).map(|i| [-((i + 1) as f64) * s, 0.0, 0.0]).collect(),
            Shape::Triangle => {
                let mut v = Vec::with_capacity(n);
                let mut row = 1usize;
                while v.len() < n {
                    for j in 0..=row {
                        if v.len() == n {
                            break;
                        }
                        let y = (2.0 * j as f64 - row as f64) * s;
                        v.push([-(row as f64) * s, y, 0.0]);
                    }
                    row += 1;
                }
                v
            }
            Shape::Diamond => (0..n)
                .map(|i| {
                    let block = (i / 3) as f64 * 2.0 * s;
                    match i % 3 {
                        0 => [-s - block, -s, 0.0],
                        1 => [-s - block, s, 0.0],
                        _ => [-2.0 * s - block, 0.0, 0.0],
                    }
                })
                .collect(),
        };
        Ok(out)
    }
}

/// The slot of a follower: position, velocity and acceleration (inertial) from the leader's
/// position `p`, inertial velocity `v`, yaw `psi` and yaw rate `r`, and the feed-forward
/// acceleration `a` of the leader's reference.
pub fn slot(
    offset: &[f64; 3],
    p: [f64; 3],
    v: [f64; 3],
    a: [f64; 3],
    psi: f64,
    r: f64,
) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let (s, c) = psi.sin_cos();
    let o = [
        c * offset[0] - s * offset[1],
        s * offset[0] + c * offset[1],
        offset[2],
    ];
    // d/dt R(ψ) o = r ẑ × (R o); d²/dt² ≈ −r² (R o)_h (constant yaw rate).
    let od = [-r * o[1], r * o[0], 0.0];
    let odd = [-r * r * o[0], -r * r * o[1], 0.0];
    (
        [p[0] + o[0], p[1] + o[1], p[2] + o[2]],
        [v[0] + od[0], v[1] + od[1], v[2]],
        [a[0] + odd[0], a[1] + odd[1], a[2]],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(shape: Shape) -> FormationConfig {
        FormationConfig {
            shape,
            spacing: 4.0,
            offsets: vec![],
            anchor: Anchor::LeaderPath,
            comm_delay: 0.0,
            comm_position_noise: 0.0,
            comm_velocity_noise: 0.0,
        }
    }

    #[test]
    fn paper_triangle_is_behind_left_then_right() {
        let o = cfg(Shape::Triangle).offsets(2).unwrap();
        assert_eq!(o, vec![[-4.0, -4.0, 0.0], [-4.0, 4.0, 0.0]]);
    }

    #[test]
    fn every_shape_gives_distinct_slots_for_n_followers() {
        for shape in [
            Shape::Triangle,
            Shape::Line,
            Shape::V,
            Shape::Diamond,
            Shape::Column,
        ] {
            for n in 1..9 {
                let o = cfg(shape).offsets(n).unwrap();
                assert_eq!(o.len(), n);
                for i in 0..n {
                    assert!(
                        o[i][0] != 0.0 || o[i][1] != 0.0,
                        "{shape:?} slot on the leader"
                    );
                    for j in 0..i {
                        let d = (o[i][0] - o[j][0]).hypot(o[i][1] - o[j][1]);
                        assert!(d >= 3.9, "{shape:?} n={n}: slots {i},{j} {d} m apart");
                    }
                }
            }
        }
    }

    #[test]
    fn slot_rotates_with_the_leader() {
        let (p, v, _) = slot(
            &[-4.0, -4.0, 0.0],
            [10.0, 10.0, 5.0],
            [0.0, 1.0, 0.0],
            [0.0; 3],
            std::f64::consts::FRAC_PI_2,
            0.1,
        );
        assert!((p[0] - 14.0).abs() < 1e-12 && (p[1] - 6.0).abs() < 1e-12);
        assert!(
            (v[0] - 0.4).abs() < 1e-12 && (v[1] - 1.4).abs() < 1e-12,
            "{v:?}"
        );
    }
}
