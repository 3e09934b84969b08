//! What a learned follower observes (docs/envs.md), read from the world: the slot error and
//! the teammates in its body frame, from its navigation solution; and what decides the reward
//! and the episode's end, from the true state: the slot distance, collisions, leaving the
//! workspace.

use nalgebra::Vector3;

use crate::kinematics::Attitude;
use crate::world::World;

/// Observation values of one learned follower besides its previous action: the observation
/// has `OBS_BASE + action_dim` values.
pub const OBS_BASE: usize = 24;
/// Where the leader's velocity (3 values, the follower's body frame) is in the observation.
pub const LEADER_VELOCITY: usize = 18;
/// Where the previous action starts in the observation (`action_dim` values from here).
pub const PREVIOUS_ACTION: usize = 21;

/// Observation values after the base block that a scenario adds: the age of the last
/// acoustic packet (s) with `[acoustic]`.
pub fn observation_extras(world: &World) -> usize {
    usize::from(world.scenario().config.acoustic.is_some())
}

/// The longest packet age the observation reports (s); older is clipped to it.
pub const MAX_PACKET_AGE: f32 = 600.0;

/// The bounds of the observation vector (docs/envs.md), lower and upper, with `extras`
/// values after the base block ([`observation_extras`]).
pub fn observation_bounds(action_dim: usize, extras: usize) -> (Vec<f32>, Vec<f32>) {
    let mut hi = Vec::with_capacity(OBS_BASE + action_dim + extras);
    hi.extend([100.0f32; 6]);
    hi.extend([1.0f32; 6]);
    hi.extend([10.0f32; 6]);
    hi.extend([10.0f32; 3]);
    hi.extend(std::iter::repeat_n(1.0f32, action_dim));
    hi.extend([200.0f32, 1.0, 1.0]);
    let mut lo: Vec<f32> = hi.iter().map(|x| -x).collect();
    let n = lo.len();
    lo[n - 3] = 0.0;
    for _ in 0..extras {
        hi.push(MAX_PACKET_AGE);
        lo.push(0.0);
    }
    (lo, hi)
}

/// The learned followers' raw observations and the episode-end inputs of every env.
#[derive(Debug, Clone, Default)]
pub struct LearnerOutputs {
    /// num_envs × learned × (`OBS_BASE` + action_dim), the previous-action block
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
/// of every env of `world`, for the environment adapters (docs/envs.md).
pub fn learner_outputs(
    world: &World,
    learned: &[usize],
    collision_distance: f64,
) -> LearnerOutputs {
    let n = world.num_vehicles();
    let na = world.action_dim();
    let extras = observation_extras(world);
    let dim = OBS_BASE + na + extras;
    let num_envs = world.num_envs();
    let t_now = |env: &crate::data::EnvState| env.step as f64 * world.scenario().physics_dt();
    let workspace = &world.scenario().config.workspace;
    let (lo, hi) = (workspace.min, workspace.max);
    let mut obs = vec![0.0; num_envs * learned.len() * dim];
    let mut dist = vec![0.0; num_envs * learned.len()];
    let mut collision = vec![false; num_envs];
    let mut outside = vec![false; num_envs];
    let mut vel = vec![[0.0; 3]; n];
    let mut rots = vec![nalgebra::Matrix3::zeros(); n];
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
            let lv = rt * Vector3::from(vel[0]);
            let heading = crate::control::guidance::wrap(me.eta[5] - r.eta[5]);
            let angles = [me.eta[3], me.eta[4], heading];
            // Nearest teammate.
            let mut best = (f64::INFINITY, Vector3::zeros());
            for (j, other) in ms.iter().enumerate() {
                if j == v {
                    continue;
                }
                let rel = Vector3::new(
                    other.eta[0] - me.eta[0],
                    other.eta[1] - me.eta[1],
                    other.eta[2] - me.eta[2],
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
        }
    }
    LearnerOutputs {
        obs,
        distance: dist,
        collision,
        outside,
    }
}
