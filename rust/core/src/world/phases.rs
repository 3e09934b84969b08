//! The phases of a control step for one env, in order: the commands (`control_phase`), the
//! physics (the kernel), then the bookkeeping and the observation of the new state
//! (`bookkeeping_phase` → `observe`: sensing, references, the expert, the metrics sample).
//! Each is a function of the compiled scenario and the env's data.

use nalgebra::Vector3;

use crate::control::{
    ControlInput, ControlOutput, Controller, ControllerKind, CurrentSource, Reference,
};
use crate::data::{EnvState, Fault};
use crate::formation::{Anchor, Broadcast, slot};
use crate::kinematics::Attitude;
use crate::limits;
use crate::metrics::Sample;
use crate::scenario::Scenario;
use crate::state::{Status, VehicleState};

/// Run one phase of an env's step; a panic marks the env `Failed` (and is reported as `None`).
pub(crate) fn guarded<R>(env: &mut EnvState, f: impl FnOnce(&mut EnvState) -> R) -> Option<R> {
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(env)));
    if let Ok(r) = result {
        Some(r)
    } else {
        env.status = Status::Failed;
        env.fault = None;
        None
    }
}

/// Step 1 of a control step for one env: the commands (external ones from `actions`, analytic
/// ones from their controllers) into `env.commands`, and the disturbance over the step into
/// `env.dist_series`. Returns whether the env runs this step.
pub(crate) fn control_phase(sc: &Scenario, env: &mut EnvState, actions: &[f64]) -> bool {
    if env.status != Status::Running {
        return false;
    }
    if let Some(g) = sc.flow.grid() {
        let end = (env.step + sc.substeps as u64) as f64 * sc.physics_dt();
        if g.ends_before(end, &env.flow_state) {
            env.status = Status::BeyondData;
            return false;
        }
    }
    assert!(
        env.fault != Some(Fault::Control),
        "injected fault in the controllers (test)"
    );
    let na = sc.actuator.action_dim();
    let n = sc.num_vehicles();
    let mut commands = std::mem::take(&mut env.commands);
    commands.copy_from_slice(actions);
    for v in 0..n {
        let slot = v * na..(v + 1) * na;
        match sc.kinds[v] {
            ControllerKind::External => env.diag[v] = ControlOutput::default(),
            ControllerKind::AdaptiveSmc => {
                commands[slot.clone()].copy_from_slice(&env.expert[slot]);
                env.diag[v] = env.expert_diag[v];
            }
            kind => {
                let law = sc.controllers.get(kind).expect("analytic kind");
                let mut memory = std::mem::take(&mut env.ctrl[v]);
                let out = law.command(&control_input(sc, env, v), &mut memory);
                env.ctrl[v] = memory;
                commands[slot].copy_from_slice(&out.command[..na]);
                if out.mpc_attempted {
                    env.metrics.mpc_solves += 1;
                    env.metrics.mpc_fallbacks += u64::from(!out.mpc_solved);
                    env.metrics.mpc_constrained += u64::from(out.mpc_constrained);
                    if env.mpc_micros.len() >= limits::MPC_TIMING_WINDOW {
                        env.mpc_micros.pop_front();
                    }
                    env.mpc_micros.push_back(out.mpc_micros);
                }
                env.diag[v] = out;
            }
        }
    }
    env.commands = commands;
    // The expert memory advances with the vehicle, whoever flies it.
    std::mem::swap(&mut env.shadow, &mut env.shadow_next);
    if let Some(d) = &sc.disturbance {
        let dt = sc.physics_dt();
        let t0 = env.step as f64 * dt;
        let len = 9 * d.components;
        let points = 2 * sc.substeps + 1;
        env.dist_series.resize(n * points * 3, 0.0);
        for v in 0..n {
            d.series(
                &env.disturbance[v * len..(v + 1) * len],
                t0,
                0.5 * dt,
                &mut env.dist_series[v * points * 3..(v + 1) * points * 3],
            );
        }
    }
    true
}

/// Step 3: bookkeeping and the observation of the new state, for an env that ran the whole
/// control step.
pub(crate) fn bookkeeping_phase(sc: &Scenario, env: &mut EnvState, vehicles: &[VehicleState]) {
    if env.status != Status::Running {
        return;
    }
    assert!(
        env.fault != Some(Fault::Bookkeeping),
        "injected fault in the bookkeeping (test)"
    );
    let na = sc.actuator.action_dim();
    let commands = std::mem::take(&mut env.commands);
    for f in 0..sc.offsets.len() {
        let v = f + 1;
        let slot = v * na..(v + 1) * na;
        env.metrics.record_command(
            f,
            &env.previous[slot.clone()],
            &commands[slot],
            &vehicles[v].tau,
            sc.control_dt(),
        );
    }
    env.previous.copy_from_slice(&commands);
    env.commands = commands;
    if let Some(g) = sc.flow.grid()
        && vehicles
            .iter()
            .any(|v| g.aground([v.eta[0], v.eta[1], v.eta[2]], &env.flow_state))
    {
        env.status = Status::Aground;
    }
    observe(sc, env, vehicles);
}

/// Inertial velocity and yaw rate of a vehicle.
pub(crate) fn inertial_rates(v: &VehicleState) -> ([f64; 3], f64) {
    let att = Attitude::new(v.eta[3], v.eta[4], v.eta[5]);
    let r = att.rotation();
    let p = r * Vector3::new(v.nu[0], v.nu[1], v.nu[2]);
    let ctheta = att
        .ctheta
        .abs()
        .max(crate::kinematics::PITCH_SINGULARITY_COS);
    let yaw_rate = (att.sphi * v.nu[4] + att.cphi * v.nu[5]) / ctheta;
    ([p.x, p.y, p.z], yaw_rate)
}

/// The leader's formation frame as seen in state `leader` at time `t`: its position and inertial
/// velocity, and as the frame's direction its heading, or with `on_course` its course over
/// ground (the direction of its horizontal velocity; its heading below 0.1 m/s), turning at its
/// yaw rate. The acoustic anchor frames on the course: the real LAUV crabs in a current, its
/// heading pointing away from where it goes (docs/control.md).
pub(crate) fn leader_frame(leader: &VehicleState, t: f64, on_course: bool) -> Broadcast {
    let (velocity, yaw_rate) = inertial_rates(leader);
    let course = if on_course && velocity[0].hypot(velocity[1]) > 0.1 {
        velocity[1].atan2(velocity[0])
    } else {
        leader.eta[5]
    };
    Broadcast {
        time: t,
        position: [leader.eta[0], leader.eta[1], leader.eta[2]],
        velocity,
        yaw: course,
        yaw_rate,
    }
}

/// The references of every vehicle at the env's current time: the leader follows the path
/// (or holds its start pose), followers their slots on the formation's anchor (or hold their
/// start poses): the leader's desired path, or its oldest broadcast in the log dead-reckoned to
/// now.
/// Where each follower's slot is anchored: on the leader's desired path, on one broadcast
/// (dead-reckoned to now) for every follower, or on each follower's own.
#[derive(Clone, Copy)]
enum AnchorSource<'a> {
    Path,
    One(&'a Broadcast),
    PerFollower(&'a [crate::acoustic::AcousticLink]),
}

/// A leader state a slot rides on: position, inertial velocity, the frame's direction and its
/// rate; with the acceleration fed forward.
type AnchorState = (([f64; 3], [f64; 3], f64, f64), [f64; 3]);

/// The leader state follower `f`'s slot rides on at time `t`, from `source` (`on_path` and
/// `leader_acc`: the leader's desired path now and its acceleration).
fn anchor_state(
    sc: &Scenario,
    source: AnchorSource<'_>,
    f: usize,
    t: f64,
    on_path: ([f64; 3], [f64; 3], f64, f64),
    leader_acc: [f64; 3],
) -> AnchorState {
    match source {
        AnchorSource::Path => (on_path, leader_acc),
        AnchorSource::One(b) => (b.at(t), leader_acc),
        // A follower that only hears the leader reckons it turning at the course rate: its
        // acceleration is the centripetal r ẑ × v.
        AnchorSource::PerFollower(links) => {
            let cfg = sc
                .config
                .acoustic
                .as_ref()
                .expect("an acoustic anchor has a link");
            let (p, v, course, rate, acc) = links[f].reckon(t, cfg);
            ((p, v, course, rate), acc)
        }
    }
}

/// The leader as follower `f` (vehicle f + 1) of `env` believes it at time `t` — what its slot
/// rides on (its position, inertial velocity, frame direction, rate and acceleration): the
/// leader's broadcast, or its acoustic packets as this follower heard them, reckoned to `t`.
/// `None` when the slots ride on the leader's desired path (the plan, known exactly).
pub(crate) fn leader_belief(
    sc: &Scenario,
    env: &EnvState,
    f: usize,
    t: f64,
) -> Option<AnchorState> {
    let anchor = sc
        .config
        .formation
        .as_ref()
        .map(|c| c.anchor)
        .unwrap_or_default();
    let source = match anchor {
        Anchor::LeaderPath => return None,
        Anchor::LeaderState => AnchorSource::One(env.leader_log.front()?),
        Anchor::Acoustic => AnchorSource::PerFollower(&env.acoustic),
    };
    let acc = sc.path.as_ref().map_or([0.0; 3], |p| p.at(t).acceleration);
    let unused = ([0.0; 3], [0.0; 3], 0.0, 0.0);
    Some(anchor_state(sc, source, f, t, unused, acc))
}

fn references(
    sc: &Scenario,
    t: f64,
    shift: [f64; 2],
    source: AnchorSource<'_>,
    out: &mut [Reference],
) {
    let start = |v: usize| {
        let spec = &sc.config.vehicles[v];
        let mut eta = [0.0; 6];
        eta[..3].copy_from_slice(&spec.position);
        eta[0] += shift[0];
        eta[1] += shift[1];
        eta[5] = spec.attitude[2];
        Reference {
            eta,
            ..Reference::default()
        }
    };
    let mut leader_acc = [0.0; 3];
    out[0] = match &sc.path {
        Some(path) => {
            let q = path.at(t);
            let (psi, psi_dot) = q.heading();
            leader_acc = q.acceleration;
            let mut r = Reference::default();
            r.eta[..3].copy_from_slice(&q.position);
            r.eta[0] += shift[0];
            r.eta[1] += shift[1];
            r.eta_dot[..3].copy_from_slice(&q.velocity);
            r.eta_ddot[..3].copy_from_slice(&q.acceleration);
            r.eta[5] = psi;
            r.eta_dot[5] = psi_dot;
            r
        }
        None => start(0),
    };
    if sc.offsets.is_empty() {
        for (v, r) in out.iter_mut().enumerate().skip(1) {
            *r = start(v);
        }
        return;
    }
    let r0 = &out[0];
    let on_path = (
        [r0.eta[0], r0.eta[1], r0.eta[2]],
        [r0.eta_dot[0], r0.eta_dot[1], r0.eta_dot[2]],
        r0.eta[5],
        r0.eta_dot[5],
    );
    for (f, offset) in sc.offsets.iter().enumerate() {
        let ((lp, vl, psi, yaw_rate), acc) = anchor_state(sc, source, f, t, on_path, leader_acc);
        let (p, v, a) = slot(offset, lp, vl, acc, psi, yaw_rate);
        let mut r = Reference::default();
        r.eta[..3].copy_from_slice(&p);
        r.eta_dot[..3].copy_from_slice(&v);
        r.eta_ddot[..3].copy_from_slice(&a);
        r.eta[5] = psi;
        r.eta_dot[5] = yaw_rate;
        out[f + 1] = r;
    }
}

/// What vehicle `v`'s controllers see: the env's nominal model (randomised or the scenario's),
/// its state, reference and last command. One place, so the expert and the vehicle's own
/// controller can never be fed differently.
fn control_input<'a>(sc: &'a Scenario, env: &'a EnvState, v: usize) -> ControlInput<'a> {
    let na = sc.actuator.action_dim();
    let (nominal, refs, previous, vehicles) = (
        env.nominal.as_deref(),
        &env.refs,
        &env.previous,
        &env.measured,
    );
    let [gain, timing] = env.forecast_error[v];
    let forecast = crate::control::Forecast {
        flow: &sc.flow,
        time: env.step as f64 * sc.physics_dt(),
        flow_state: env.flow_state,
        scale: env.episode.flow_scale * (1.0 + gain),
        time_error: timing,
    };
    // The current where the vehicle believes it is, now: the forecast's nowcast (with its
    // configured error), evaluated only when a guidance flies through the water.
    // With `[navigation] current = "water_track"` it is the vehicle's own estimate instead.
    let eta = &vehicles[v].eta;
    let estimated = env.nav.get(v).and_then(|n| n.current);
    let current = (sc.config.controller.guidance.current == CurrentSource::Measured
        && sc.actuator.has_fins())
    .then(|| estimated.unwrap_or_else(|| forecast.velocity([eta[0], eta[1], eta[2]], 0.0)));
    ControlInput {
        forecast: Some(forecast),
        current,
        model: nominal.map_or(&sc.nominal[v], |m| &m[v]),
        actuator: &sc.actuator,
        eta: &vehicles[v].eta,
        nu: &vehicles[v].nu,
        reference: &refs[v],
        dt: sc.control_dt(),
        previous: &previous[v * na..(v + 1) * na],
    }
}

/// The adaptive SMC's command for every vehicle it follows (the expert action), from a copy
/// of its committed memory; the copy is committed when the env next steps.
///
/// The expert follows the vehicles the adaptive SMC flies (it is their controller) and those
/// someone asked to read (`Scenario::follows_expert`); the others' memory stays as it is and is
/// never read. Only the vehicles the adaptive SMC flies need its command now; for the other
/// followed ones only its memory is advanced, and their command is worked out when someone
/// reads it (`World::expert_actions`), from the same memory and state, so it is the same number.
pub(crate) fn observe_expert(sc: &Scenario, env: &mut EnvState) {
    for v in 0..env.measured.len() {
        if sc.follows_expert(v) {
            expert_step(sc, env, v);
        } else {
            env.expert_fresh[v] = false;
        }
    }
}

/// The expert's step for vehicle `v`: from its committed memory to the next, with the command
/// now when the adaptive SMC flies the vehicle.
pub(crate) fn expert_step(sc: &Scenario, env: &mut EnvState, v: usize) {
    let na = sc.actuator.action_dim();
    let mut memory = env.shadow[v].clone();
    if sc.kinds[v] == ControllerKind::AdaptiveSmc {
        let out = sc
            .controllers
            .adaptive
            .command(&control_input(sc, env, v), &mut memory);
        env.expert[v * na..(v + 1) * na].copy_from_slice(&out.command[..na]);
        env.expert_diag[v] = out;
        env.expert_fresh[v] = true;
    } else {
        sc.controllers
            .adaptive
            .advance(&control_input(sc, env, v), &mut memory);
        env.expert_fresh[v] = false;
    }
    env.shadow_next[v] = memory;
}

/// Env `env`'s expert command for vehicle `v` now (see `observe_expert`); `None` when the
/// expert does not follow the vehicle.
pub(crate) fn expert_command(sc: &Scenario, env: &EnvState, v: usize) -> Option<[f64; 6]> {
    if !sc.follows_expert(v) {
        return None;
    }
    if env.expert_fresh[v] {
        let na = sc.actuator.action_dim();
        let mut c = [0.0; 6];
        c[..na].copy_from_slice(&env.expert[v * na..(v + 1) * na]);
        return Some(c);
    }
    let mut memory = env.shadow[v].clone();
    Some(
        sc.controllers
            .adaptive
            .command(&control_input(sc, env, v), &mut memory)
            .command,
    )
}

/// The navigation filters' step (`[navigation]`): each vehicle's DVL reading, the prediction
/// over the control step (not at reset), a USBL fix on fix steps; the estimate becomes the
/// measured position and velocity. `advance` is false for a second look at the same time.
fn navigate(sc: &Scenario, env: &mut EnvState, vehicles: &[VehicleState], advance: bool) {
    let Some(nav) = &sc.config.navigation else {
        return;
    };
    let dt = sc.control_dt();
    let control_step = (env.step as f64 * sc.physics_dt() / dt).round() as u64;
    let fix_steps = nav.fix_steps(dt);
    let relative = sc.config.acoustic.is_some_and(|a| a.relative);
    for (v, truth) in vehicles.iter().enumerate() {
        let state = &mut env.nav[v];
        if advance {
            let dvl = nav.dvl(
                state,
                [truth.nu[0], truth.nu[1], truth.nu[2]],
                &mut env.sensor_rng,
            );
            state.dvl = dvl;
            let m = &env.measured[v];
            let rot = Attitude::new(m.eta[3], m.eta[4], m.eta[5]).rotation();
            if env.step > 0 {
                nav.predict(state, dvl, &rot, dt);
                let before = [state.estimate[0], state.estimate[1], state.estimate[2]];
                if fix_steps > 0 && control_step % fix_steps == 0 {
                    nav.fix(
                        state,
                        [truth.eta[0], truth.eta[1], truth.eta[2]],
                        &mut env.sensor_rng,
                    );
                }
                if nav.depth_noise > 0.0 {
                    nav.depth(state, truth.eta[2], &mut env.sensor_rng);
                }
                // A follower that places the leader by relative fixes keeps it in its own
                // navigation frame: the filter's correction moves the leader too.
                if v > 0 && relative {
                    env.acoustic[v - 1].shift([
                        state.estimate[0] - before[0],
                        state.estimate[1] - before[1],
                        0.0,
                    ]);
                }
            }
            if nav.water_track().is_some() {
                // The current where the vehicle truly is, in its true body axes, as the DVL's
                // two tracks give it; rotated back by the attitude the vehicle measures.
                let t = env.step as f64 * sc.physics_dt();
                let p = [truth.eta[0], truth.eta[1], truth.eta[2]];
                let w = sc.flow.velocity(p, t, &env.flow_state);
                let s = env.episode.flow_scale;
                let rot_true = Attitude::new(truth.eta[3], truth.eta[4], truth.eta[5]).rotation();
                nav.sample_current(
                    state,
                    [w[0] * s, w[1] * s, w[2] * s],
                    &rot_true,
                    &rot,
                    dt,
                    &mut env.sensor_rng,
                );
            }
        }
        let m = &mut env.measured[v];
        m.eta[..3].copy_from_slice(&state.estimate[..3]);
        for k in 0..3 {
            m.nu[k] = state.dvl[k] - state.estimate[3 + k];
        }
    }
}

/// The acoustic link's step: a broadcast of the leader's navigation state on broadcast steps
/// (the loss drawn per follower at the true range), then each follower's deliveries.
fn listen(sc: &Scenario, env: &mut EnvState, vehicles: &[VehicleState], t: f64, advance: bool) {
    let Some(a) = &sc.config.acoustic else {
        return;
    };
    if !advance {
        return;
    }
    let dt = sc.control_dt();
    let control_step = (t / dt).round() as u64;
    if control_step % a.period_steps(dt) == 0 {
        let packet = leader_frame(&env.measured[0], t, true);
        let l = &vehicles[0].eta;
        let ranges: Vec<f64> = vehicles[1..]
            .iter()
            .map(|v| {
                ((v.eta[0] - l[0]).powi(2) + (v.eta[1] - l[1]).powi(2) + (v.eta[2] - l[2]).powi(2))
                    .sqrt()
            })
            .collect();
        let fixes: Vec<([f64; 3], [f64; 3])> = if a.relative {
            vehicles[1..]
                .iter()
                .zip(&env.measured[1..])
                .map(|(v, m)| {
                    (
                        [l[0] - v.eta[0], l[1] - v.eta[1], l[2] - v.eta[2]],
                        [m.eta[0], m.eta[1], m.eta[2]],
                    )
                })
                .collect()
        } else {
            Vec::new()
        };
        a.broadcast(
            packet,
            &ranges,
            &fixes,
            &mut env.sensor_rng,
            &mut env.acoustic,
        );
    }
    for link in &mut env.acoustic {
        link.deliver(t, a);
    }
}

/// What the vehicles measure now, and the leader's broadcast as the followers receive it.
/// `before`: the true states the measurements of this time were taken of, when this is a
/// second look at the same time (after `set_vehicle_state`): the sensors' errors of this time
/// are kept (nothing is drawn again), so moving one vehicle changes no other's measurement.
fn sense(
    sc: &Scenario,
    env: &mut EnvState,
    vehicles: &[VehicleState],
    t: f64,
    before: Option<&[VehicleState]>,
) {
    match (&sc.config.sensors, before) {
        (Some(_), Some(old)) => {
            for ((m, now), was) in env.measured.iter_mut().zip(vehicles).zip(old) {
                for k in 0..6 {
                    m.eta[k] = now.eta[k] + (m.eta[k] - was.eta[k]);
                    m.nu[k] = now.nu[k] + (m.nu[k] - was.nu[k]);
                }
            }
        }
        (Some(s), None) => s.measure(vehicles, &mut env.sensor_rng, &mut env.measured),
        (None, _) => env.measured.copy_from_slice(vehicles),
    }
    let advance = env.sensed_step != Some(env.step);
    if sc.config.navigation.is_some() || sc.config.acoustic.is_some() {
        env.sensed_step = Some(env.step);
    }
    navigate(sc, env, vehicles, advance);
    listen(sc, env, vehicles, t, advance);
    let Some(f) = sc
        .config
        .formation
        .as_ref()
        .filter(|f| f.anchor == Anchor::LeaderState)
    else {
        return;
    };
    let mut packet = leader_frame(&env.measured[0], t, false);
    if f.comm_position_noise > 0.0 || f.comm_velocity_noise > 0.0 {
        let np = crate::rng::normal3(&mut env.sensor_rng);
        let nv = crate::rng::normal3(&mut env.sensor_rng);
        for k in 0..3 {
            packet.position[k] += f.comm_position_noise * np[k];
            packet.velocity[k] += f.comm_velocity_noise * nv[k];
        }
    }
    env.leader_log.push_back(packet);
    let delay_steps = (f.comm_delay / sc.control_dt()).round() as usize;
    while env.leader_log.len() > delay_steps + 1 {
        env.leader_log.pop_front();
    }
}

/// After a reset or a step: measurements, references, the expert's commands, and the metrics
/// sample (of the true state).
pub(crate) fn observe(sc: &Scenario, env: &mut EnvState, vehicles: &[VehicleState]) {
    let t = env.step as f64 * sc.physics_dt();
    if !observe_state(sc, env, vehicles, t, None) {
        return;
    }
    if !sc.offsets.is_empty() {
        let mut samples = Vec::with_capacity(sc.offsets.len());
        for f in 0..sc.offsets.len() {
            let v = &vehicles[f + 1];
            let r = &env.true_references()[f + 1];
            let (vel, _) = inertial_rates(v);
            samples.push(Sample {
                position_error: [
                    v.eta[0] - r.eta[0],
                    v.eta[1] - r.eta[1],
                    v.eta[2] - r.eta[2],
                ],
                velocity_error: [
                    vel[0] - r.eta_dot[0],
                    vel[1] - r.eta_dot[1],
                    vel[2] - r.eta_dot[2],
                ],
            });
        }
        let positions: Vec<[f64; 3]> = vehicles
            .iter()
            .map(|v| [v.eta[0], v.eta[1], v.eta[2]])
            .collect();
        env.metrics
            .record(&sc.config.metrics, t, &samples, &positions);
    }
}

/// Measurements, references and the expert's commands for the state `vehicles` at time `t`.
/// Returns false (and marks the env `NonFinite`) when any of them is not finite, so nothing
/// non-finite reaches an observation, a reward or the metrics.
pub(crate) fn observe_state(
    sc: &Scenario,
    env: &mut EnvState,
    vehicles: &[VehicleState],
    t: f64,
    before: Option<&[VehicleState]>,
) -> bool {
    sense(sc, env, vehicles, t, before);
    let anchor = sc
        .config
        .formation
        .as_ref()
        .map(|f| f.anchor)
        .unwrap_or_default();
    let mut refs = std::mem::take(&mut env.refs);
    let source = match anchor {
        Anchor::LeaderPath => AnchorSource::Path,
        Anchor::LeaderState => {
            AnchorSource::One(env.leader_log.front().expect("sensed before references"))
        }
        Anchor::Acoustic => AnchorSource::PerFollower(&env.acoustic),
    };
    references(sc, t, env.episode.path_shift, source, &mut refs);
    env.refs = refs;
    if anchor != Anchor::LeaderPath {
        // The slots on the leader as it really is now: what the metrics and rewards measure.
        let now = leader_frame(&vehicles[0], t, anchor == Anchor::Acoustic);
        let mut truth = std::mem::take(&mut env.true_refs);
        truth.resize(env.refs.len(), Reference::default());
        references(
            sc,
            t,
            env.episode.path_shift,
            AnchorSource::One(&now),
            &mut truth,
        );
        env.true_refs = truth;
    }
    observe_expert(sc, env);
    let finite = env
        .refs
        .iter()
        .chain(&env.true_refs)
        .flat_map(|r| r.eta.iter().chain(&r.eta_dot).chain(&r.eta_ddot))
        .chain(&env.expert)
        .chain(env.measured.iter().flat_map(|m| m.eta.iter().chain(&m.nu)))
        .all(|x| x.is_finite());
    if !finite && env.status == Status::Running {
        env.status = Status::NonFinite;
    }
    finite
}
