//! What a learned follower observes (docs/envs.md), read from the world: the slot error and
//! the teammates in its body frame, from its navigation solution and what it knows of the
//! others; and what decides the reward and the episode's end, from the true state: the slot
//! distance, collisions, leaving the workspace.
//!
//! The layout is one list ([`observation_layout`]): the bounds, the docs' table and an
//! exported policy's contract are all read from it.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::kinematics::Attitude;
use crate::world::World;

/// Observation values of one learned follower besides its previous action: the observation
/// has `OBS_BASE + action_dim` values before the scenario's and the task's extras.
pub const OBS_BASE: usize = 24;
/// Where the leader's velocity (3 values, the follower's body frame) is in the observation.
pub const LEADER_VELOCITY: usize = 18;
/// Where the previous action starts in the observation (`action_dim` values from here).
pub const PREVIOUS_ACTION: usize = 21;
/// Values of the controller-state block (`ObservationSpec::controller_state`): the follower's
/// own adaptive SMC's ∫ε and f̃ for its six error slots.
pub const CONTROLLER_STATE: usize = 12;
/// The bound of the normalised adaptive estimate f̃ / f_max (it may pass f_max by one step's
/// update before it decays, and a position slot turned into the body frame takes up to its
/// vector's norm). The normalised integrals are bounded by ±1, the anti-windup limit: turned
/// into the body frame, a component of an inertial integral at its limit is clipped there.
pub const ESTIMATE_BOUND: f32 = 2.0;

/// What a learned follower's observation holds (a task's setting, docs/envs.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationSpec {
    /// 1: the leader's velocity and the nearest vehicle are read from the other vehicles'
    /// navigation solutions (the v1 tasks' layout, frozen); 2: from what this follower knows
    /// of them — the leader as it reckons it from what it heard (the belief its slot rides
    /// on) and its teammates at their slots on that belief (the link carries no teammate's
    /// state). The two agree bit for bit where the slots ride on the leader's desired path.
    #[serde(default = "version_one")]
    pub version: u8,
    /// Append the follower's own adaptive SMC memory ([`CONTROLLER_STATE`] values): what the
    /// follower's controller would hold, computed from its own navigation and its own slot.
    #[serde(default)]
    pub controller_state: bool,
}

fn version_one() -> u8 {
    1
}

impl Default for ObservationSpec {
    /// The layout saved tasks had before the spec existed (version 1, nothing appended).
    fn default() -> Self {
        Self {
            version: 1,
            controller_state: false,
        }
    }
}

/// The observation versions a task can ask for.
pub const OBSERVATION_VERSIONS: [u8; 2] = [1, 2];

/// Observation values after the base block that a scenario adds: the age of the last
/// acoustic packet (s) with `[acoustic]`.
pub fn observation_extras(world: &World) -> usize {
    usize::from(world.scenario().config.acoustic.is_some())
}

/// The longest packet age the observation reports (s); older is clipped to it.
pub const MAX_PACKET_AGE: f32 = 600.0;

/// One value of the observation vector.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationEntry {
    /// A short identifier (`slot_error_x`, `previous_action_0` …).
    pub name: String,
    /// What it is, in words.
    pub meaning: String,
    /// Its unit (`m`, `m/s`, `rad/s`, `s`, `1` for dimensionless).
    pub unit: &'static str,
    /// The frame its vector is expressed in (`body`: the follower's own, from its navigation
    /// attitude; `-` for scalars).
    pub frame: &'static str,
    pub low: f32,
    pub high: f32,
}

/// The observation's layout: every value in order, with its bounds, for `action_dim` actions,
/// `extras` scenario values ([`observation_extras`]) and the task's `spec`.
pub fn observation_layout(
    action_dim: usize,
    extras: usize,
    spec: &ObservationSpec,
) -> Vec<ObservationEntry> {
    let mut out = Vec::with_capacity(OBS_BASE + action_dim + extras + CONTROLLER_STATE);
    let mut add = |name: String, meaning: String, unit, frame, low, high| {
        out.push(ObservationEntry {
            name,
            meaning,
            unit,
            frame,
            low,
            high,
        });
    };
    for axis in ["x", "y", "z"] {
        add(
            format!("slot_error_{axis}"),
            format!(
                "position error p − p_slot, {axis} (the follower's navigation estimate minus \
                 its slot as it believes it)"
            ),
            "m",
            "body",
            -100.0,
            100.0,
        );
    }
    for axis in ["x", "y", "z"] {
        add(
            format!("slot_velocity_error_{axis}"),
            format!("velocity error ṗ − ṗ_slot, {axis}"),
            "m/s",
            "body",
            -100.0,
            100.0,
        );
    }
    let angles = [
        ("roll", "roll φ"),
        ("pitch", "pitch θ"),
        ("heading", "heading ψ − the slot's heading"),
    ];
    for (f, name) in [("sin", "sin"), ("cos", "cos")] {
        for (a, what) in angles {
            add(
                format!("{f}_{a}"),
                format!("{name} of {what}"),
                "1",
                "-",
                -1.0,
                1.0,
            );
        }
    }
    for (n, what) in [
        ("u", "surge"),
        ("v", "sway"),
        ("w", "heave"),
        ("p", "roll rate"),
        ("q", "pitch rate"),
        ("r", "yaw rate"),
    ] {
        add(
            format!("body_velocity_{n}"),
            format!("{what} velocity (navigation)"),
            if matches!(n, "u" | "v" | "w") {
                "m/s"
            } else {
                "rad/s"
            },
            "body",
            -10.0,
            10.0,
        );
    }
    let leader = if spec.version >= 2 {
        "the leader's inertial velocity as this follower reckons it (from what it heard: the \
         belief its slot rides on; the leader's navigation velocity where the slots ride on \
         its desired path)"
    } else {
        "the leader's inertial velocity from the leader's own navigation solution (v1)"
    };
    for axis in ["x", "y", "z"] {
        add(
            format!("leader_velocity_{axis}"),
            format!("{leader}, {axis}"),
            "m/s",
            "body",
            -10.0,
            10.0,
        );
    }
    for k in 0..action_dim {
        add(
            format!("previous_action_{k}"),
            format!(
                "the action applied over the last control step, component {k} (normalised, \
                 clipped to [−1, 1]; 0 after a reset)"
            ),
            "1",
            "-",
            -1.0,
            1.0,
        );
    }
    let nearest = if spec.version >= 2 {
        "the nearest other vehicle as this follower knows it: the leader at its reckoned \
         position, each teammate at its slot on that belief (exact where the slots ride on the \
         leader's desired path: the others' navigation solutions)"
    } else {
        "the nearest other vehicle, from the others' navigation solutions (v1)"
    };
    add(
        "nearest_range".into(),
        format!("range to {nearest}"),
        "m",
        "-",
        0.0,
        200.0,
    );
    add(
        "nearest_bearing_sin".into(),
        "sin of its horizontal bearing".into(),
        "1",
        "body",
        -1.0,
        1.0,
    );
    add(
        "nearest_bearing_cos".into(),
        "cos of its horizontal bearing".into(),
        "1",
        "body",
        -1.0,
        1.0,
    );
    if extras > 0 {
        add(
            "packet_age".into(),
            "age of what the follower last heard from the leader (its time stamp to now)".into(),
            "s",
            "-",
            0.0,
            MAX_PACKET_AGE,
        );
    }
    if spec.controller_state {
        for (k, slot) in SLOTS.iter().enumerate() {
            add(
                format!("smc_integral_{k}"),
                format!(
                    "the follower's own adaptive SMC: ∫ε dt of slot {k} ({slot}) over its \
                     anti-windup limit"
                ),
                "1",
                if k < 3 { "body*" } else { "-" },
                -1.0,
                1.0,
            );
        }
        for (k, slot) in SLOTS.iter().enumerate() {
            add(
                format!("smc_estimate_{k}"),
                format!(
                    "the follower's own adaptive SMC: its estimate f̃ of slot {k} ({slot}) over \
                     f_max"
                ),
                "1",
                if k < 3 { "body*" } else { "-" },
                -ESTIMATE_BOUND,
                ESTIMATE_BOUND,
            );
        }
    }
    out
}

/// The adaptive SMC's error slots, as named in the docs (force and wrench modes / guided
/// modes).
const SLOTS: [&str; 6] = [
    "x / surge speed",
    "y / –",
    "z / heave",
    "roll / –",
    "pitch",
    "yaw / course",
];

/// The bounds of the observation vector (docs/envs.md), lower and upper, with `extras`
/// values after the base block ([`observation_extras`]) and nothing appended by the task.
pub fn observation_bounds(action_dim: usize, extras: usize) -> (Vec<f32>, Vec<f32>) {
    spec_bounds(action_dim, extras, &ObservationSpec::default())
}

/// The bounds of the observation vector of a task with `spec`.
pub fn spec_bounds(
    action_dim: usize,
    extras: usize,
    spec: &ObservationSpec,
) -> (Vec<f32>, Vec<f32>) {
    observation_layout(action_dim, extras, spec)
        .iter()
        .map(|e| (e.low, e.high))
        .unzip()
}

/// The length of a task's observation.
pub fn observation_dim(action_dim: usize, extras: usize, spec: &ObservationSpec) -> usize {
    OBS_BASE
        + action_dim
        + extras
        + if spec.controller_state {
            CONTROLLER_STATE
        } else {
            0
        }
}

/// The learned followers' raw observations and the episode-end inputs of every env.
#[derive(Debug, Clone, Default)]
pub struct LearnerOutputs {
    /// num_envs × learned × `observation_dim`, the previous-action block
    /// (`PREVIOUS_ACTION` .. + action_dim) left zero for the task.
    pub obs: Vec<f64>,
    /// The slot distances (num_envs × learned), of the true state.
    pub distance: Vec<f64>,
    /// Per env: two vehicles closer than the collision distance.
    pub collision: Vec<bool>,
    /// Per env: a vehicle outside the workspace.
    pub outside: Vec<bool>,
}

/// Observations and episode-end inputs of the learned followers `learned` (vehicle indices)
/// of every env of `world`: what `TaskState::step` and `TaskState::observe` build their outputs
/// from (docs/envs.md).
pub fn learner_outputs(
    world: &World,
    learned: &[usize],
    collision_distance: f64,
    spec: &ObservationSpec,
) -> LearnerOutputs {
    let n = world.num_vehicles();
    let na = world.action_dim();
    let extras = observation_extras(world);
    let dim = observation_dim(na, extras, spec);
    let num_envs = world.num_envs();
    let t_now = |env: &crate::data::EnvState| env.step as f64 * world.scenario().physics_dt();
    let workspace = &world.scenario().config.workspace;
    let (lo, hi) = (workspace.min, workspace.max);
    let gains = &world.scenario().controllers.adaptive.gains;
    let position_slots = !crate::control::guidance::is_guided(&world.scenario().actuator);
    let mut obs = vec![0.0; num_envs * learned.len() * dim];
    let mut dist = vec![0.0; num_envs * learned.len()];
    let mut collision = vec![false; num_envs];
    let mut outside = vec![false; num_envs];
    let mut vel = vec![[0.0; 3]; n];
    let mut rots = vec![Matrix3::zeros(); n];
    for (e, env) in world.envs().iter().enumerate() {
        // The true state decides collisions, the workspace and the slot distance (reward);
        // the observation is built from the navigation solution (`[sensors]`).
        let vs = &world.vehicles()[e * n..(e + 1) * n];
        let ms = &env.measured;
        for (i, v) in vs.iter().enumerate() {
            outside[e] |= (0..3).any(|k| v.eta[k] < lo[k] || v.eta[k] > hi[k]);
            for j in 0..i {
                let d = (0..3)
                    .map(|k| (v.eta[k] - vs[j].eta[k]).powi(2))
                    .sum::<f64>();
                collision[e] |= d.sqrt() < collision_distance;
            }
        }
        for (i, m) in ms.iter().enumerate() {
            let att = Attitude::new(m.eta[3], m.eta[4], m.eta[5]);
            rots[i] = att.rotation();
            let w = rots[i] * Vector3::new(m.nu[0], m.nu[1], m.nu[2]);
            vel[i] = [w.x, w.y, w.z];
        }
        for (li, &v) in learned.iter().enumerate() {
            let r = &env.refs[v];
            let truth = &vs[v];
            let true_slot = &env.true_references()[v];
            dist[e * learned.len() + li] = (0..3)
                .map(|k| (truth.eta[k] - true_slot.eta[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            let me = &ms[v];
            let rt = rots[v].transpose();
            let pe = Vector3::new(
                me.eta[0] - r.eta[0],
                me.eta[1] - r.eta[1],
                me.eta[2] - r.eta[2],
            );
            let ve = Vector3::new(
                vel[v][0] - r.eta_dot[0],
                vel[v][1] - r.eta_dot[1],
                vel[v][2] - r.eta_dot[2],
            );
            let bp = rt * pe;
            let bv = rt * ve;
            let heading = crate::control::guidance::wrap(me.eta[5] - r.eta[5]);
            let angles = [me.eta[3], me.eta[4], heading];
            // What this follower knows of the others: with version 2 and slots on the
            // leader's state, its belief of the leader and its teammates' slots on it; else
            // their navigation solutions.
            let belief = (spec.version >= 2)
                .then(|| world.believed_formation(e, v))
                .flatten();
            let (leader_vel, others): (Vector3<f64>, Vec<[f64; 3]>) = match &belief {
                Some(b) => {
                    let mut others = vec![b.leader_position];
                    others.extend(
                        b.slots
                            .iter()
                            .enumerate()
                            .filter(|&(f, _)| f + 1 != v)
                            .map(|(_, s)| *s),
                    );
                    (Vector3::from(b.leader_velocity), others)
                }
                None => (
                    Vector3::from(vel[0]),
                    ms.iter()
                        .enumerate()
                        .filter(|&(j, _)| j != v)
                        .map(|(_, o)| [o.eta[0], o.eta[1], o.eta[2]])
                        .collect(),
                ),
            };
            let lv = rt * leader_vel;
            // Nearest other vehicle.
            let mut best = (f64::INFINITY, Vector3::zeros());
            for other in &others {
                let rel = Vector3::new(
                    other[0] - me.eta[0],
                    other[1] - me.eta[1],
                    other[2] - me.eta[2],
                );
                let d = rel.norm();
                if d < best.0 {
                    best = (d, rel);
                }
            }
            let rb = rt * best.1;
            let bearing = rb.y.atan2(rb.x);
            let o = &mut obs[(e * learned.len() + li) * dim..(e * learned.len() + li + 1) * dim];
            o[0..3].copy_from_slice(&[bp.x, bp.y, bp.z]);
            o[3..6].copy_from_slice(&[bv.x, bv.y, bv.z]);
            for k in 0..3 {
                o[6 + k] = angles[k].sin();
                o[9 + k] = angles[k].cos();
            }
            o[12..18].copy_from_slice(&me.nu);
            o[LEADER_VELOCITY..PREVIOUS_ACTION].copy_from_slice(&[lv.x, lv.y, lv.z]);
            let tail = PREVIOUS_ACTION + na;
            o[tail] = if best.0.is_finite() { best.0 } else { 0.0 };
            o[tail + 1] = bearing.sin();
            o[tail + 2] = bearing.cos();
            if extras > 0 {
                // The age of what this follower last heard from the leader.
                o[tail + 3] = v
                    .checked_sub(1)
                    .and_then(|f| env.acoustic.get(f))
                    .map_or(0.0, |l| l.age(t_now(env)));
            }
            if spec.controller_state {
                let memory = world.expert_memory(e, v);
                let block = &mut o[tail + 3 + extras..];
                let mut integral = [0.0; 6];
                let mut estimate = [0.0; 6];
                for k in 0..6 {
                    let (il, fm) = (gains.integral_limit[k], gains.f_max[k]);
                    integral[k] = if il > 0.0 {
                        memory.integral[k] / il
                    } else {
                        0.0
                    };
                    estimate[k] = if fm > 0.0 { memory.f_est[k] / fm } else { 0.0 };
                }
                if position_slots {
                    // Position slots are inertial: into the body frame, as every vector here.
                    for x in [&mut integral, &mut estimate] {
                        let b = rt * Vector3::new(x[0], x[1], x[2]);
                        x[..3].copy_from_slice(&[b.x, b.y, b.z]);
                    }
                }
                block[..6].copy_from_slice(&integral);
                block[6..12].copy_from_slice(&estimate);
            }
        }
    }
    LearnerOutputs {
        obs,
        distance: dist,
        collision,
        outside,
    }
}
