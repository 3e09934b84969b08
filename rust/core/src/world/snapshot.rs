//! A world's saved state: its parts as a session writes them into the state JSON, and their
//! check against the scenario — every length, index and range, so a tampered or mismatched
//! state is refused with the field named, never half loaded (`World::from_saved` rebuilds the
//! world after it). The state schema and the JSON belong to the session (`session.rs`).

use crate::data::EnvState;
use crate::error::ScenarioError;
use crate::formation::Anchor;
use crate::limits;
use crate::scenario::Scenario;
use crate::state::VehicleState;

/// The dynamic state of a world as it was saved.
#[derive(Debug)]
pub struct SavedWorld {
    pub num_envs: usize,
    pub is_reset: bool,
    pub vehicles: Vec<VehicleState>,
    pub envs: Vec<EnvState>,
    /// The vehicles the expert follows on request (`Scenario::expert`); `None`: every vehicle
    /// (what a state saved before the request existed followed).
    pub expert: Option<Vec<bool>>,
}

/// Every length, index and range of a saved state against its scenario: a tampered or
/// mismatched state is refused with the field named, never half loaded.
pub(super) fn validate(snap: &SavedWorld, sc: &Scenario) -> Result<(), ScenarioError> {
    let bad = |field: String, msg: String| Err(ScenarioError::invalid(field, msg));
    let (n, na) = (sc.num_vehicles(), sc.actuator.action_dim());
    let e = snap.num_envs;
    if snap.expert.as_ref().is_some_and(|x| x.len() != n) {
        return bad(
            "state.expert".into(),
            format!("must list {n} vehicles (one flag each)"),
        );
    }
    if e == 0
        || e.checked_mul(n)
            .is_none_or(|s| s > limits::MAX_VEHICLE_SLOTS)
    {
        return bad(
            "state.num_envs".into(),
            format!("{e} envs is outside [1, the vehicle-slot limit]"),
        );
    }
    if snap.vehicles.len() != e * n || snap.envs.len() != e {
        return bad(
            "state".into(),
            "the saved state does not match the scenario's vehicle count".into(),
        );
    }
    let vehicle_ok = |v: &VehicleState| {
        let big = 10.0 * limits::MAX_MAGNITUDE;
        v.eta
            .iter()
            .chain(&v.nu)
            .chain(&v.thrust)
            .chain(&v.tau)
            .all(|x| x.is_finite() && x.abs() <= big)
            && v.eta[4].abs() < std::f64::consts::FRAC_PI_2
    };
    for (i, v) in snap.vehicles.iter().enumerate() {
        if !vehicle_ok(v) {
            return bad(
                format!("state.vehicles[{i}]"),
                "not finite, beyond ±1e7 or at the pitch singularity".into(),
            );
        }
    }
    let dist_len = sc.disturbance.as_ref().map_or(0, |d| n * 9 * d.components);
    let anchored = sc
        .config
        .formation
        .as_ref()
        .map(|f| (f.anchor == Anchor::LeaderState, f.comm_delay));
    for (i, env) in snap.envs.iter().enumerate() {
        let f = |name: &str| format!("state.envs[{i}].{name}");
        let lengths = [
            ("measured", env.measured.len(), n),
            ("disturbance", env.disturbance.len(), dist_len),
            ("ctrl", env.ctrl.len(), n),
            ("shadow", env.shadow.len(), n),
            ("shadow_next", env.shadow_next.len(), n),
            ("expert", env.expert.len(), n * na),
            ("refs", env.refs.len(), n),
            ("previous", env.previous.len(), n * na),
            ("forecast_error", env.forecast_error.len(), n),
            (
                "acoustic",
                env.acoustic.len(),
                if sc.config.acoustic.is_some() {
                    n - 1
                } else {
                    0
                },
            ),
            (
                "nav",
                env.nav.len(),
                if sc.config.navigation.is_some() { n } else { 0 },
            ),
            (
                "metrics.followers",
                env.metrics.followers.len(),
                sc.offsets.len(),
            ),
        ];
        for (name, got, want) in lengths {
            if got != want {
                return bad(
                    f(name),
                    format!("has {got} entries, the scenario needs {want}"),
                );
            }
        }
        if !(env.true_refs.is_empty() || env.true_refs.len() == n) {
            return bad(
                f("true_refs"),
                format!("has {} entries, needs 0 or {n}", env.true_refs.len()),
            );
        }
        if env
            .acoustic
            .iter()
            .any(|l| l.received > l.sent || l.in_flight.len() > limits::MAX_DELAY_STEPS)
        {
            return bad(
                f("acoustic"),
                "holds more packets received than sent, or too many in flight".into(),
            );
        }
        if let Some((true, delay)) = anchored {
            let most = (delay / sc.control_dt()).round() as usize + 1;
            if env.leader_log.is_empty() || env.leader_log.len() > most {
                return bad(
                    f("leader_log"),
                    format!("needs 1..={most} broadcasts, has {}", env.leader_log.len()),
                );
            }
        }
        let m = &env.metrics;
        if !m
            .followers
            .iter()
            .all(crate::metrics::FollowerStats::plausible)
            || m.min_separation < 0.0
            || m.mpc_fallbacks > m.mpc_solves
            || m.mpc_constrained > m.mpc_solves
        {
            return bad(
                f("metrics"),
                "holds accumulators no run can produce (negative sums, counts out of order)".into(),
            );
        }
        if env.failed_vehicle.is_some_and(|v| v >= n) {
            return bad(f("failed_vehicle"), format!("must be < {n}"));
        }
        if env.step as f64 > limits::MAX_EPISODE_STEPS {
            return bad(f("step"), "beyond the episode-step limit".into());
        }
        let big = limits::MAX_MAGNITUDE;
        let numbers = env
            .measured
            .iter()
            .flat_map(|m| m.eta.iter().chain(&m.nu))
            .chain(&env.flow_state)
            .chain(&env.disturbance)
            .chain(&env.expert)
            .chain(&env.previous)
            .chain(
                env.refs
                    .iter()
                    .flat_map(|r| r.eta.iter().chain(&r.eta_dot).chain(&r.eta_ddot)),
            )
            .chain(env.forecast_error.iter().flatten())
            .chain(
                env.true_refs
                    .iter()
                    .flat_map(|r| r.eta.iter().chain(&r.eta_dot).chain(&r.eta_ddot)),
            )
            .chain(env.nav.iter().flat_map(|s| {
                s.estimate
                    .iter()
                    .chain(s.covariance.iter().flatten())
                    .chain(&s.bias)
                    .chain(&s.dvl)
                    .chain(s.current.iter().flatten())
                    .chain(&s.current_bias)
            }))
            .chain(env.acoustic.iter().flat_map(|l| {
                std::iter::once(&l.heard)
                    .chain(l.in_flight.iter().map(|(_, p)| p))
                    .flat_map(|p| {
                        std::iter::once(&p.time)
                            .chain(&p.position)
                            .chain(&p.velocity)
                            .chain([&p.yaw, &p.yaw_rate])
                    })
                    .chain(l.in_flight.iter().map(|(a, _)| a))
            }))
            .chain(env.episode.path_shift.iter())
            .chain(std::iter::once(&env.episode.flow_scale));
        for x in numbers {
            if !(x.is_finite() && x.abs() <= 10.0 * big) {
                return bad(f("*"), "a value is not finite or beyond ±1e7".into());
            }
        }
        for c in env.ctrl.iter().chain(&env.shadow).chain(&env.shadow_next) {
            let mut values: Vec<f64> = c
                .integral
                .iter()
                .chain(&c.f_est)
                .chain(&c.mpc_residual)
                .copied()
                .collect();
            values.push(c.depth_integral);
            if let Some((a, b)) = c.mpc_last {
                values.extend(a.iter().chain(&b));
            }
            if values.iter().any(|x| !(x.is_finite() && x.abs() <= 1e9)) {
                return bad(
                    f("ctrl"),
                    "a controller memory value is not finite or beyond ±1e9".into(),
                );
            }
        }
        // The errors name the saved key, `gm` (`EnvState::flow_state`).
        if let Some(g) = sc.flow.grid() {
            let i = env.flow_state[3];
            if !(i >= 0.0 && i.fract() == 0.0 && (i as usize) < g.fields.len()) {
                return bad(
                    f("gm"),
                    format!("field index {i} is not one of the {} files", g.fields.len()),
                );
            }
        } else if env.flow_state[3] != 0.0 {
            return bad(f("gm"), "a fourth number only with a gridded flow".into());
        }
        if env.episode.flow_scale < 0.0 {
            return bad(f("episode.flow_scale"), "must be ≥ 0".into());
        }
        if env
            .episode
            .model_error
            .is_some_and(|m| !(m > -0.9 && m < 0.9))
        {
            return bad(
                f("episode.model_error"),
                "must be within (−0.9, 0.9)".into(),
            );
        }
    }
    Ok(())
}
