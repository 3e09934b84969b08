//! The leader as the followers hear it (`[acoustic]`, docs/control.md "The acoustic link"): the
//! leader broadcasts its navigation state every `period`; each packet reaches each follower
//! after the sound's travel time plus a processing delay, or is lost with a probability that
//! grows with range. Each follower dead-reckons the last packet it heard to now. Every draw
//! comes from the env's sensor stream in a fixed order, so the link is the same for any batch
//! size or thread count.

use rand::RngExt;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::formation::Broadcast;
use crate::rng::normal3;

/// The `[acoustic]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcousticConfig {
    /// Seconds between the leader's broadcasts (rounded to whole control steps, at least one).
    #[serde(default = "default_period")]
    pub period: f64,
    /// Processing delay (s) added to the travel time range / `sound_speed`.
    #[serde(default = "default_processing")]
    pub processing_delay: f64,
    /// Speed of sound (m/s).
    #[serde(default = "default_sound_speed")]
    pub sound_speed: f64,
    /// Probability that a packet is lost at zero range.
    #[serde(default = "default_loss")]
    pub loss: f64,
    /// Range (m) at which every packet is lost; in between the loss probability grows as
    /// loss + (1 − loss)(r / max_range)².
    #[serde(default = "default_max_range")]
    pub max_range: f64,
    /// Noise of the broadcast position (m, per axis, standard deviation): the packet's
    /// quantisation, on top of the leader's own navigation error.
    #[serde(default)]
    pub position_noise: f64,
    /// Noise of the broadcast velocity (m/s, per axis, standard deviation).
    #[serde(default)]
    pub velocity_noise: f64,
}

fn default_period() -> f64 {
    1.0
}
fn default_processing() -> f64 {
    0.2
}
fn default_sound_speed() -> f64 {
    1500.0
}
fn default_loss() -> f64 {
    0.05
}
fn default_max_range() -> f64 {
    500.0
}

impl Default for AcousticConfig {
    fn default() -> Self {
        Self {
            period: default_period(),
            processing_delay: default_processing(),
            sound_speed: default_sound_speed(),
            loss: default_loss(),
            max_range: default_max_range(),
            position_noise: 0.0,
            velocity_noise: 0.0,
        }
    }
}

fn bad(field: &str, what: &str, got: f64) -> ScenarioError {
    ScenarioError::invalid(format!("acoustic.{field}"), format!("{what}, got {got}"))
}

impl AcousticConfig {
    pub fn validate(&self, control_dt: f64) -> Result<(), ScenarioError> {
        if !(self.period.is_finite() && self.period > 0.0 && self.period <= 3600.0) {
            return Err(bad(
                "period",
                "must be finite, > 0 and ≤ 3600 s",
                self.period,
            ));
        }
        if self.period < 0.5 * control_dt {
            return Err(bad(
                "period",
                &format!("must be at least half a control step ({control_dt} s)"),
                self.period,
            ));
        }
        if !(self.processing_delay.is_finite() && (0.0..=60.0).contains(&self.processing_delay)) {
            return Err(bad(
                "processing_delay",
                "must be finite and in [0, 60] s",
                self.processing_delay,
            ));
        }
        if !(self.sound_speed.is_finite() && (100.0..=10_000.0).contains(&self.sound_speed)) {
            return Err(bad(
                "sound_speed",
                "must be in [100, 10000] m/s",
                self.sound_speed,
            ));
        }
        if !(self.loss.is_finite() && (0.0..=1.0).contains(&self.loss)) {
            return Err(bad("loss", "must be a probability in [0, 1]", self.loss));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            return Err(bad("max_range", "must be finite and > 0 m", self.max_range));
        }
        crate::limits::check_std("acoustic.position_noise", self.position_noise, 100.0)?;
        crate::limits::check_std("acoustic.velocity_noise", self.velocity_noise, 10.0)
    }

    /// Control steps between broadcasts.
    pub fn period_steps(&self, control_dt: f64) -> u64 {
        ((self.period / control_dt).round() as u64).max(1)
    }

    /// The probability that a packet sent over `range` metres is lost.
    pub fn loss_at(&self, range: f64) -> f64 {
        if range.is_nan() || range >= self.max_range {
            return 1.0;
        }
        let x = range / self.max_range;
        self.loss + (1.0 - self.loss) * x * x
    }

    /// When a packet sent at `time` over `range` metres arrives.
    pub fn arrival(&self, time: f64, range: f64) -> f64 {
        time + range / self.sound_speed + self.processing_delay
    }

    /// One broadcast: add the packet's noise to the leader's navigation state `packet` (two
    /// normal triples from `rng` when a noise is set), then, per follower, draw its loss (one
    /// uniform each, always) and put the packet in flight. `ranges[f]`: the true range from
    /// the leader to follower f.
    pub fn broadcast(
        &self,
        mut packet: Broadcast,
        ranges: &[f64],
        rng: &mut Pcg64,
        links: &mut [AcousticLink],
    ) {
        if self.position_noise > 0.0 || self.velocity_noise > 0.0 {
            let np = normal3(rng);
            let nv = normal3(rng);
            for k in 0..3 {
                packet.position[k] += self.position_noise * np[k];
                packet.velocity[k] += self.velocity_noise * nv[k];
            }
        }
        for (link, &r) in links.iter_mut().zip(ranges) {
            let u: f64 = rng.random();
            link.sent += 1;
            if u >= self.loss_at(r) {
                link.in_flight.push((self.arrival(packet.time, r), packet));
            }
        }
    }
}

/// The shortest span (s) between the two packets whose course change gives the leader's turn
/// rate: over one control step, velocity noise would dominate it.
pub const RATE_SPAN: f64 = 1.0;

/// What one follower has heard of the leader.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AcousticLink {
    /// The newest packet received (by the leader's time stamp).
    pub heard: Broadcast,
    /// An older one, at least `RATE_SPAN` before the newest once there is one (their course
    /// change gives the turn rate).
    #[serde(default)]
    pub prior: Broadcast,
    /// Packets on their way: (arrival time, packet), in the order sent.
    pub in_flight: Vec<(f64, Broadcast)>,
    /// Packets the leader sent towards this follower, and those that arrived.
    pub sent: u64,
    pub received: u64,
}

impl AcousticLink {
    /// A link that knows the leader's state at the start (the mission plan) and nothing since.
    pub fn new(start: Broadcast) -> Self {
        Self {
            heard: start,
            ..Self::default()
        }
    }

    /// Deliver every packet that has arrived by time `t`.
    pub fn deliver(&mut self, t: f64) {
        // A small tolerance: an arrival computed as 0.1 + 0.2 lands on its control step.
        let due = t + 1e-9;
        let mut k = 0;
        while k < self.in_flight.len() {
            if self.in_flight[k].0 <= due {
                let (_, p) = self.in_flight.remove(k);
                self.received += 1;
                if p.time >= self.heard.time {
                    // The course rate is taken over at least RATE_SPAN seconds of packets.
                    if self.heard.time - self.prior.time >= RATE_SPAN {
                        self.prior = self.heard;
                    }
                    self.heard = p;
                }
            } else {
                k += 1;
            }
        }
    }

    /// The leader as the follower reckons it at time `t`: the newest packet moved on at its
    /// velocity, the formation frame turned to the leader's course over ground (the direction
    /// of its velocity: its heading wanders with the crab angle and its fins' corrections) at
    /// the course rate between the newest packet and one at least `RATE_SPAN` older (at most
    /// 0.5 rad/s). Returns (position,
    /// velocity, course, course rate).
    pub fn reckon(&self, t: f64) -> ([f64; 3], [f64; 3], f64, f64) {
        let b = &self.heard;
        let course = |p: &Broadcast| {
            if p.velocity[0].hypot(p.velocity[1]) > 0.1 {
                p.velocity[1].atan2(p.velocity[0])
            } else {
                p.yaw
            }
        };
        let span = b.time - self.prior.time;
        let rate = if span > 1e-9 {
            (crate::kinematics::wrap_angle(course(b) - course(&self.prior)) / span).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let age = t - b.time;
        let (s, c) = (rate * age).sin_cos();
        let v = [
            c * b.velocity[0] - s * b.velocity[1],
            s * b.velocity[0] + c * b.velocity[1],
            b.velocity[2],
        ];
        let p = [
            b.position[0] + 0.5 * (b.velocity[0] + v[0]) * age,
            b.position[1] + 0.5 * (b.velocity[1] + v[1]) * age,
            b.position[2] + b.velocity[2] * age,
        ];
        (p, v, course(b) + rate * age, rate)
    }

    /// The age (s) at time `t` of what the follower knows of the leader.
    pub fn age(&self, t: f64) -> f64 {
        t - self.heard.time
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loss_grows_with_range_to_certainty() {
        let c = AcousticConfig {
            loss: 0.1,
            max_range: 200.0,
            ..AcousticConfig::default()
        };
        assert_eq!(c.loss_at(0.0), 0.1);
        assert!((c.loss_at(100.0) - (0.1 + 0.9 * 0.25)).abs() < 1e-15);
        assert_eq!(c.loss_at(200.0), 1.0);
        assert_eq!(c.loss_at(f64::NAN), 1.0);
    }

    #[test]
    fn packets_arrive_after_travel_and_processing() {
        let c = AcousticConfig::default();
        let mut rng = crate::rng::stream(1, crate::rng::Purpose::Sensors);
        let mut links = vec![AcousticLink::new(Broadcast::default()); 1];
        let c0 = AcousticConfig { loss: 0.0, ..c };
        let p = Broadcast {
            time: 1.0,
            ..Broadcast::default()
        };
        c0.broadcast(p, &[300.0], &mut rng, &mut links);
        links[0].deliver(1.3999);
        assert_eq!(links[0].received, 0);
        assert_eq!(links[0].age(1.3999), 1.3999);
        links[0].deliver(1.4);
        assert_eq!(links[0].received, 1);
        assert!((links[0].age(2.0) - 1.0).abs() < 1e-15);
    }
}
