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
    /// Seconds between the leader's broadcasts (rounded to whole control steps, at least one):
    /// in (0, 3600] s and at least half a control step.
    #[serde(default = "default_period")]
    pub period: f64,
    /// Processing delay (s) added to the travel time range / `sound_speed`, in [0, 60] s.
    #[serde(default = "default_processing")]
    pub processing_delay: f64,
    /// Speed of sound (m/s), in [100, 10000] m/s.
    #[serde(default = "default_sound_speed")]
    pub sound_speed: f64,
    /// Probability that a packet is lost at zero range, in [0, 1].
    #[serde(default = "default_loss")]
    pub loss: f64,
    /// Range (m) at which every packet is lost; in between the loss probability grows as
    /// loss + (1 − loss)(r / max_range)². In (0, 1e6] m.
    #[serde(default = "default_max_range")]
    pub max_range: f64,
    /// Noise of the broadcast position (m, per axis, standard deviation): the packet's
    /// quantisation, on top of the leader's own navigation error. In [0, 100] m.
    #[serde(default)]
    pub position_noise: f64,
    /// Noise of the broadcast velocity (m/s, per axis, standard deviation), in [0, 10] m/s.
    #[serde(default)]
    pub velocity_noise: f64,
    /// How a follower turns the packets it hears into the leader now: `"filter"` (an extended
    /// Kalman filter on a coordinated-turn model, fed every packet) or `"last_packet"` (the
    /// newest packet dead-reckoned on the course change since one at least `RATE_SPAN` older).
    #[serde(default)]
    pub tracking: Tracking,
    /// The filter's model of the packets: the standard deviation of their position (m) and
    /// velocity (m/s) errors (the leader's navigation error and the packet's own), in
    /// [[`MIN_TRACK_NOISE`], 100] m and [[`MIN_TRACK_NOISE`], 10] m/s (their squares are
    /// variances the filter inverts: never 0, nor so small that they underflow).
    #[serde(default = "default_track_position")]
    pub track_position_noise: f64,
    #[serde(default = "default_track_velocity")]
    pub track_velocity_noise: f64,
    /// The filter's model of the leader: white noise on its acceleration (speed and depth
    /// rate change, m/s² per √Hz) and on its turn rate's rate (rad/s² per √Hz), each in
    /// [[`MIN_TRACK_NOISE`], 10].
    #[serde(default = "default_track_acceleration")]
    pub track_acceleration: f64,
    #[serde(default = "default_track_turn")]
    pub track_turn_acceleration: f64,
    /// Whether each follower's modem also fixes the packet's source relative to itself (an
    /// inverted USBL: range from the one-way travel time, bearing from its array), so the
    /// leader's horizontal position is the follower's own navigation estimate plus that fix,
    /// rather than the leader's navigation estimate it broadcasts (its depth stays the
    /// broadcast's).
    #[serde(default)]
    pub relative: bool,
    /// The relative fix's range noise (m) and bearing noise (rad), standard deviations, in
    /// [0, 100] m and [0, 1] rad.
    #[serde(default = "default_relative_range")]
    pub relative_range_noise: f64,
    #[serde(default = "default_relative_bearing")]
    pub relative_bearing_noise: f64,
}

/// How a follower reckons the leader from its packets (`AcousticConfig::tracking`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tracking {
    #[default]
    Filter,
    LastPacket,
}

fn default_track_position() -> f64 {
    0.1
}
fn default_track_velocity() -> f64 {
    0.02
}
fn default_track_acceleration() -> f64 {
    0.02
}
fn default_track_turn() -> f64 {
    0.002
}
fn default_relative_range() -> f64 {
    0.02
}
fn default_relative_bearing() -> f64 {
    0.01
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
            tracking: Tracking::Filter,
            track_position_noise: default_track_position(),
            track_velocity_noise: default_track_velocity(),
            track_acceleration: default_track_acceleration(),
            track_turn_acceleration: default_track_turn(),
            relative: false,
            relative_range_noise: default_relative_range(),
            relative_bearing_noise: default_relative_bearing(),
        }
    }
}

/// Smallest noise level of the leader filter's model (`track_*`): its square, a variance,
/// stays a normal number and the filter's covariance invertible.
pub const MIN_TRACK_NOISE: f64 = 1e-6;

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
        crate::limits::check_std("acoustic.velocity_noise", self.velocity_noise, 10.0)?;
        for (field, x, max) in [
            ("track_position_noise", self.track_position_noise, 100.0),
            ("track_velocity_noise", self.track_velocity_noise, 10.0),
            ("track_acceleration", self.track_acceleration, 10.0),
            (
                "track_turn_acceleration",
                self.track_turn_acceleration,
                10.0,
            ),
        ] {
            if !(x.is_finite() && (MIN_TRACK_NOISE..=max).contains(&x)) {
                return Err(bad(
                    field,
                    &format!("must be finite and in [{MIN_TRACK_NOISE:e}, {max}]"),
                    x,
                ));
            }
        }
        crate::limits::check_std(
            "acoustic.relative_range_noise",
            self.relative_range_noise,
            100.0,
        )?;
        crate::limits::check_std(
            "acoustic.relative_bearing_noise",
            self.relative_bearing_noise,
            1.0,
        )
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
    /// the leader to follower f. With `relative`, `fixes[f]` is (the leader's true position
    /// less follower f's, follower f's navigation estimate): after its loss, each follower
    /// draws its fix's noise (two normal triples, always) and its copy of the packet carries
    /// its estimate plus the fix as the leader's position.
    pub fn broadcast(
        &self,
        mut packet: Broadcast,
        ranges: &[f64],
        fixes: &[([f64; 3], [f64; 3])],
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
        for (f, (link, &r)) in links.iter_mut().zip(ranges).enumerate() {
            let u: f64 = rng.random();
            link.sent += 1;
            let mut copy = packet;
            if self.relative {
                // The fix places the leader horizontally; its depth stays the packet's (the
                // leader's pressure sensor beats the array's elevation at any range).
                let (d, own) = fixes[f];
                let fix = self.relative_fix(d, own, rng);
                copy.position[0] = fix[0];
                copy.position[1] = fix[1];
            }
            if u >= self.loss_at(r) {
                link.in_flight.push((self.arrival(packet.time, r), copy));
            }
        }
    }

    /// A follower's fix of the leader: its own estimate `own` plus the true offset `d` with the
    /// range off by `relative_range_noise` and the direction by `relative_bearing_noise`
    /// (isotropic across the line of sight).
    fn relative_fix(&self, d: [f64; 3], own: [f64; 3], rng: &mut Pcg64) -> [f64; 3] {
        let nr = normal3(rng);
        let nb = normal3(rng);
        let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if r < 1e-9 {
            return own;
        }
        let u = [d[0] / r, d[1] / r, d[2] / r];
        let along = nb[0] * u[0] + nb[1] * u[1] + nb[2] * u[2];
        let range = r + self.relative_range_noise * nr[0];
        let mut out = [0.0; 3];
        for k in 0..3 {
            let across = nb[k] - along * u[k];
            out[k] = own[k] + range * u[k] + self.relative_bearing_noise * r * across;
        }
        out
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
    /// The follower's filter of the leader (`tracking = "filter"`).
    #[serde(default)]
    pub track: LeaderTrack,
}

/// A follower's filter of the leader (docs/control.md "The acoustic link"): horizontally an
/// extended Kalman filter on the coordinated-turn model [x, y, speed, course, turn rate]
/// (the leader flies arcs: a constant-acceleration model lags their turn and misplaces every
/// slot off its track), vertically a linear one on [z, ż]. Each packet's position, speed and
/// course are fused at the packet's own time stamp.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LeaderTrack {
    /// The leader's time stamp the state is at.
    pub time: f64,
    /// [x, y, speed, course, turn rate].
    pub turn: [f64; 5],
    pub turn_cov: [[f64; 5]; 5],
    /// [z, ż].
    pub depth: [f64; 2],
    pub depth_cov: [[f64; 2]; 2],
}

type M5 = nalgebra::SMatrix<f64, 5, 5>;
type M4 = nalgebra::SMatrix<f64, 4, 4>;
type M54 = nalgebra::SMatrix<f64, 5, 4>;

/// sin(e)/e and its derivative, with their series near 0.
fn sinc(e: f64) -> (f64, f64) {
    if e.abs() < 1e-4 {
        (1.0 - e * e / 6.0, -e / 3.0)
    } else {
        let (s, c) = e.sin_cos();
        (s / e, (e * c - s) / (e * e))
    }
}

/// The coordinated turn `dt` on: the chord of the arc, L = v dt sinc(ω dt / 2), along the
/// mid-course χ + ω dt / 2, and its Jacobian.
fn turn_step(h: &[f64; 5], dt: f64) -> ([f64; 5], M5) {
    let [x, y, v, chi, w] = *h;
    let half = 0.5 * w * dt;
    let (sc, dsc) = sinc(half);
    let len = v * dt * sc;
    let mid = chi + half;
    let (sm, cm) = mid.sin_cos();
    let next = [x + len * cm, y + len * sm, v, chi + w * dt, w];
    let dlen_dv = dt * sc;
    let dlen_dw = v * dt * dsc * 0.5 * dt;
    let mut f = M5::identity();
    f[(0, 2)] = dlen_dv * cm;
    f[(0, 3)] = -len * sm;
    f[(0, 4)] = dlen_dw * cm - len * sm * 0.5 * dt;
    f[(1, 2)] = dlen_dv * sm;
    f[(1, 3)] = len * cm;
    f[(1, 4)] = dlen_dw * sm + len * cm * 0.5 * dt;
    f[(3, 4)] = dt;
    (next, f)
}

fn to_m5(a: &[[f64; 5]; 5]) -> M5 {
    M5::from_fn(|i, j| a[i][j])
}

fn from_m5(m: &M5) -> [[f64; 5]; 5] {
    let mut a = [[0.0; 5]; 5];
    for (i, row) in a.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            // Symmetrised: the update's rounding would otherwise drift it apart.
            *x = 0.5 * (m[(i, j)] + m[(j, i)]);
        }
    }
    a
}

impl LeaderTrack {
    /// The filter at the mission plan's packet: its position and velocity as uncertain as a
    /// packet's, the turn rate unknown to 0.05 rad/s.
    pub fn new(start: &Broadcast, cfg: &AcousticConfig) -> Self {
        let (sp, sv) = (cfg.track_position_noise, cfg.track_velocity_noise);
        let (speed, course) = speed_course(start);
        let mut turn_cov = [[0.0; 5]; 5];
        turn_cov[0][0] = sp * sp;
        turn_cov[1][1] = sp * sp;
        turn_cov[2][2] = sv * sv;
        turn_cov[3][3] = 0.01;
        turn_cov[4][4] = 0.05 * 0.05;
        Self {
            time: start.time,
            turn: [start.position[0], start.position[1], speed, course, 0.0],
            turn_cov,
            depth: [start.position[2], start.velocity[2]],
            depth_cov: [[sp * sp, 0.0], [0.0, sv * sv]],
        }
    }

    /// Fuse a packet (its position and velocity at its time stamp).
    pub fn update(&mut self, p: &Broadcast, cfg: &AcousticConfig) {
        let dt = (p.time - self.time).max(0.0);
        let (sp, sv) = (cfg.track_position_noise, cfg.track_velocity_noise);
        // Horizontal: predict (F P Fᵀ + Q, white speed and turn-rate accelerations), then
        // update with z = [x, y, speed, course] (H = [I₄ 0]), the course innovation wrapped.
        let (pred, f) = turn_step(&self.turn, dt);
        let (qa, qw) = (
            cfg.track_acceleration.powi(2),
            cfg.track_turn_acceleration.powi(2),
        );
        let mut q = M5::zeros();
        let (d2, d3) = (dt * dt, dt * dt * dt);
        q[(0, 0)] = qa * d3 / 3.0;
        q[(1, 1)] = qa * d3 / 3.0;
        q[(2, 2)] = qa * dt;
        q[(3, 3)] = qw * d3 / 3.0;
        q[(3, 4)] = qw * d2 / 2.0;
        q[(4, 3)] = qw * d2 / 2.0;
        q[(4, 4)] = qw * dt;
        let cov = f * to_m5(&self.turn_cov) * f.transpose() + q;
        let (speed, course) = speed_course(p);
        let s_course = if speed > 0.1 {
            sv / speed.max(0.2)
        } else {
            std::f64::consts::PI
        };
        let r = M4::from_diagonal(&nalgebra::Vector4::new(
            sp * sp,
            sp * sp,
            sv * sv,
            s_course * s_course,
        ));
        let hp = cov.fixed_view::<4, 5>(0, 0).into_owned();
        let s = hp.fixed_view::<4, 4>(0, 0).into_owned() + r;
        let mut turn = pred;
        let mut next = cov;
        if let Some(s_inv) = s.try_inverse() {
            let k: M54 = hp.transpose() * s_inv;
            let innovation = nalgebra::Vector4::new(
                p.position[0] - pred[0],
                p.position[1] - pred[1],
                speed - pred[2],
                crate::kinematics::wrap_angle(course - pred[3]),
            );
            let dx = k * innovation;
            for (i, t) in turn.iter_mut().enumerate() {
                *t += dx[i];
            }
            // Joseph form: (I − K H) P (I − K H)ᵀ + K R Kᵀ.
            let mut ikh = M5::identity();
            for i in 0..5 {
                for j in 0..4 {
                    ikh[(i, j)] -= k[(i, j)];
                }
            }
            next = ikh * cov * ikh.transpose() + k * r * k.transpose();
        }
        turn[3] = crate::kinematics::wrap_angle(turn[3]);
        self.turn = turn;
        self.turn_cov = from_m5(&next);
        // Vertical: [z, ż] under white acceleration, both measured.
        let [z, zd] = self.depth;
        let pz = self.depth_cov;
        let pred = [z + zd * dt, zd];
        let off = pz[0][1] + dt * pz[1][1] + qa * d2 / 2.0;
        let c = [
            [
                pz[0][0] + 2.0 * dt * pz[0][1] + d2 * pz[1][1] + qa * d3 / 3.0,
                off,
            ],
            [off, pz[1][1] + qa * dt],
        ];
        let s = [[c[0][0] + sp * sp, c[0][1]], [c[1][0], c[1][1] + sv * sv]];
        let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        let inv = [
            [s[1][1] / det, -s[0][1] / det],
            [-s[1][0] / det, s[0][0] / det],
        ];
        let mut k = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                k[i][j] = c[i][0] * inv[0][j] + c[i][1] * inv[1][j];
            }
        }
        let nu = [p.position[2] - pred[0], p.velocity[2] - pred[1]];
        for i in 0..2 {
            self.depth[i] = pred[i] + k[i][0] * nu[0] + k[i][1] * nu[1];
        }
        let mut next = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                next[i][j] = c[i][j] - k[i][0] * c[0][j] - k[i][1] * c[1][j];
            }
        }
        let off = 0.5 * (next[0][1] + next[1][0]);
        self.depth_cov = [[next[0][0], off], [off, next[1][1]]];
        self.time = p.time;
    }

    /// The leader at time `t`: position, velocity, course, turn rate and acceleration (the
    /// turn's centripetal one).
    pub fn at(&self, t: f64) -> ([f64; 3], [f64; 3], f64, f64, [f64; 3]) {
        let dt = t - self.time;
        let (h, _) = turn_step(&self.turn, dt);
        let [x, y, v, chi, w] = h;
        let (s, c) = chi.sin_cos();
        let vel = [v * c, v * s, self.depth[1]];
        (
            [x, y, self.depth[0] + self.depth[1] * dt],
            vel,
            chi,
            w,
            [-w * vel[1], w * vel[0], 0.0],
        )
    }
}

/// A packet's horizontal speed and course (its yaw when it hardly moves).
fn speed_course(p: &Broadcast) -> (f64, f64) {
    let speed = p.velocity[0].hypot(p.velocity[1]);
    let course = if speed > 0.1 {
        p.velocity[1].atan2(p.velocity[0])
    } else {
        p.yaw
    };
    (speed, course)
}

impl AcousticLink {
    /// A link that knows the leader's state at the start (the mission plan) and nothing since.
    pub fn new(start: Broadcast, cfg: &AcousticConfig) -> Self {
        Self {
            heard: start,
            track: LeaderTrack::new(&start, cfg),
            ..Self::default()
        }
    }

    /// Deliver every packet that has arrived by time `t` (each newer one fused into the
    /// filter).
    pub fn deliver(&mut self, t: f64, cfg: &AcousticConfig) {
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
                    if cfg.tracking == Tracking::Filter {
                        self.track.update(&p, cfg);
                    }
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
    /// velocity, course, course rate, acceleration). With the filter: its state predicted to
    /// `t` on the coordinated turn.
    pub fn reckon(&self, t: f64, cfg: &AcousticConfig) -> ([f64; 3], [f64; 3], f64, f64, [f64; 3]) {
        let b = &self.heard;
        if cfg.tracking == Tracking::Filter {
            return self.track.at(t);
        }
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
        (
            p,
            v,
            course(b) + rate * age,
            rate,
            [-rate * v[1], rate * v[0], 0.0],
        )
    }

    /// The follower's navigation filter moved its own estimate by `d` (a fix): with relative
    /// fixes the leader was placed in that estimate's frame, so everything it knows of the
    /// leader moves with it (horizontally: the depth is the leader's own).
    pub fn shift(&mut self, d: [f64; 3]) {
        self.track.turn[0] += d[0];
        self.track.turn[1] += d[1];
        for p in [&mut self.heard, &mut self.prior]
            .into_iter()
            .chain(self.in_flight.iter_mut().map(|(_, p)| p))
        {
            p.position[0] += d[0];
            p.position[1] += d[1];
        }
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
        let mut links = vec![AcousticLink::new(Broadcast::default(), &c); 1];
        let c0 = AcousticConfig { loss: 0.0, ..c };
        let p = Broadcast {
            time: 1.0,
            ..Broadcast::default()
        };
        c0.broadcast(p, &[300.0], &[], &mut rng, &mut links);
        links[0].deliver(1.3999, &c0);
        assert_eq!(links[0].received, 0);
        assert_eq!(links[0].age(1.3999), 1.3999);
        links[0].deliver(1.4, &c0);
        assert_eq!(links[0].received, 1);
        assert!((links[0].age(2.0) - 1.0).abs() < 1e-15);
    }

    /// The leader on a circle of radius `r` at speed `v` (counter-clockwise), at time `t`.
    fn on_circle(r: f64, v: f64, t: f64) -> Broadcast {
        let w = v / r;
        let (s, c) = (w * t).sin_cos();
        Broadcast {
            time: t,
            position: [r * c, r * s, -0.05 * t],
            velocity: [-v * s, v * c, -0.05],
            yaw: w * t + std::f64::consts::FRAC_PI_2,
            yaw_rate: w,
        }
    }

    #[test]
    fn the_turn_step_is_the_exact_arc() {
        for (w, dt) in [(0.07, 1.3), (-0.3, 2.0), (0.0, 1.0), (1e-7, 3.0)] {
            let h = [1.0, -2.0, 1.2, 0.4, w];
            let (next, _) = turn_step(&h, dt);
            // The exact arc: the centre sits v/ω to the left of the velocity.
            let (x, y) = if w == 0.0 {
                (
                    1.0 + 1.2 * dt * 0.4f64.cos(),
                    -2.0 + 1.2 * dt * 0.4f64.sin(),
                )
            } else {
                let rr = 1.2 / w;
                (
                    1.0 + rr * ((0.4 + w * dt).sin() - 0.4f64.sin()),
                    -2.0 + rr * (0.4f64.cos() - (0.4 + w * dt).cos()),
                )
            };
            assert!(
                (next[0] - x).abs() < 1e-9 && (next[1] - y).abs() < 1e-9,
                "{w}"
            );
            assert!((next[3] - (0.4 + w * dt)).abs() < 1e-15);
        }
        // The Jacobian against central differences.
        let h = [1.0, -2.0, 1.2, 0.4, 0.07];
        let (_, f) = turn_step(&h, 1.3);
        for j in 0..5 {
            let mut a = h;
            let mut b = h;
            a[j] += 1e-6;
            b[j] -= 1e-6;
            let (na, _) = turn_step(&a, 1.3);
            let (nb, _) = turn_step(&b, 1.3);
            for i in 0..5 {
                let d = (na[i] - nb[i]) / 2e-6;
                assert!(
                    (f[(i, j)] - d).abs() < 1e-6,
                    "∂{i}/∂{j}: {} vs {d}",
                    f[(i, j)]
                );
            }
        }
    }

    #[test]
    fn the_filter_follows_a_turning_leader_without_lag() {
        // Exact packets every second of a leader on a 14 m circle at 1 m/s, heard 0.3-1.3 s
        // old: the filter learns the turn rate, and its leader between packets is where the
        // leader is to millimetres (a constant-acceleration model would lag the turn).
        let cfg = AcousticConfig::default();
        let mut track = LeaderTrack::new(&on_circle(14.0, 1.0, 0.0), &cfg);
        for k in 1..=60 {
            track.update(&on_circle(14.0, 1.0, f64::from(k)), &cfg);
        }
        assert!(
            (track.turn[4] - 1.0 / 14.0).abs() < 1e-4,
            "{:?}",
            track.turn
        );
        for age in [0.3, 0.8, 1.3] {
            let (p, v, course, rate, a) = track.at(60.0 + age);
            let truth = on_circle(14.0, 1.0, 60.0 + age);
            for k in 0..3 {
                assert!((p[k] - truth.position[k]).abs() < 2e-3, "{age}: {p:?}");
                assert!((v[k] - truth.velocity[k]).abs() < 1e-3, "{age}: {v:?}");
            }
            let want = truth.velocity[1].atan2(truth.velocity[0]);
            assert!(crate::kinematics::wrap_angle(course - want).abs() < 1e-3);
            assert!((rate - 1.0 / 14.0).abs() < 1e-4);
            // The centripetal acceleration, v²/r towards the centre.
            let inward = -(a[0] * p[0] + a[1] * p[1]) / 14.0;
            assert!((inward - 1.0 / 14.0).abs() < 1e-3, "{a:?}");
        }
    }

    #[test]
    fn relative_fixes_scatter_as_configured() {
        let c = AcousticConfig {
            relative: true,
            relative_range_noise: 0.02,
            relative_bearing_noise: 0.01,
            ..AcousticConfig::default()
        };
        let mut rng = crate::rng::stream(9, crate::rng::Purpose::Sensors);
        let d: [f64; 3] = [3.0, -4.0, 0.5];
        let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let own = [10.0, 20.0, 5.0];
        let (mut radial, mut across) = (vec![], vec![]);
        for _ in 0..20_000 {
            let p = c.relative_fix(d, own, &mut rng);
            let e = [
                p[0] - own[0] - d[0],
                p[1] - own[1] - d[1],
                p[2] - own[2] - d[2],
            ];
            let along = (e[0] * d[0] + e[1] * d[1] + e[2] * d[2]) / r;
            radial.push(along);
            let perp2 = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) - along * along;
            across.push(perp2);
        }
        let n = radial.len() as f64;
        let mean = radial.iter().sum::<f64>() / n;
        let sd = (radial.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(
            mean.abs() < 1e-3 && (sd - 0.02).abs() < 0.001,
            "{mean} {sd}"
        );
        // Two axes across the line of sight, each σ_b r.
        let across_sd = (across.iter().sum::<f64>() / n / 2.0).sqrt();
        assert!((across_sd - 0.01 * r).abs() < 0.002, "{across_sd}");
        // A broadcast keeps the leader's depth and carries each follower's own fix.
        let mut links = vec![AcousticLink::new(Broadcast::default(), &c); 2];
        let packet = Broadcast {
            position: [1.0, 2.0, 7.5],
            ..Broadcast::default()
        };
        let c0 = AcousticConfig { loss: 0.0, ..c };
        c0.broadcast(
            packet,
            &[5.0, 5.0],
            &[
                ([3.0, 0.0, 0.0], [0.0; 3]),
                ([0.0, 3.0, 0.0], [9.0, 9.0, 0.0]),
            ],
            &mut rng,
            &mut links,
        );
        let (a, b) = (links[0].in_flight[0].1, links[1].in_flight[0].1);
        assert_eq!((a.position[2], b.position[2]), (7.5, 7.5));
        assert!((a.position[0] - 3.0).abs() < 0.2 && a.position[1].abs() < 0.2);
        assert!((b.position[0] - 9.0).abs() < 0.2 && (b.position[1] - 12.0).abs() < 0.2);
    }

    #[test]
    fn a_navigation_correction_moves_the_leader_it_placed() {
        let c = AcousticConfig {
            relative: true,
            ..AcousticConfig::default()
        };
        let mut link = AcousticLink::new(on_circle(14.0, 1.0, 0.0), &c);
        link.track.update(&on_circle(14.0, 1.0, 1.0), &c);
        link.in_flight.push((2.3, on_circle(14.0, 1.0, 2.0)));
        let (p0, v0, ..) = link.reckon(1.5, &c);
        let z0 = link.heard.position[2];
        link.shift([0.3, -0.2, 0.0]);
        let (p1, v1, ..) = link.reckon(1.5, &c);
        assert!((p1[0] - p0[0] - 0.3).abs() < 1e-12 && (p1[1] - p0[1] + 0.2).abs() < 1e-12);
        assert_eq!((p1[2], v1), (p0[2], v0));
        assert_eq!(link.heard.position[2], z0);
        let flying = on_circle(14.0, 1.0, 2.0);
        assert!((link.in_flight[0].1.position[0] - flying.position[0] - 0.3).abs() < 1e-12);
    }
}
