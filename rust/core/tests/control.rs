//! Closed-loop behaviour of the controllers and the formation.

use shoal_core::control::ControllerKind;
use shoal_core::{Scenario, Session, Status, World};

fn scenario(text: &str) -> Scenario {
    Scenario::from_toml(text, "test", None).unwrap()
}

/// Fly every follower with `kind` for `seconds`; return the world.
fn fly(sc: Scenario, kind: ControllerKind, seconds: f64) -> World {
    let mut w = World::new(sc, 1, None).unwrap();
    for v in 1..w.num_vehicles() {
        w.set_controller(v, kind).unwrap();
    }
    w.reset(&[0]).unwrap();
    let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
    for _ in 0..(seconds / w.scenario().control_dt()).round() as usize {
        w.step(&zeros).unwrap();
    }
    assert_eq!(w.envs()[0].status, Status::Running);
    w
}

fn slot_distance(w: &World, v: usize) -> f64 {
    let r = &w.envs()[0].refs[v];
    let p = &w.vehicles()[v].eta;
    (0..3)
        .map(|i| (p[i] - r.eta[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

const STILL: &str =
    "base = \"paper\"\n[flow]\nkind = \"none\"\n[disturbance]\nbound = [0.0, 0.0, 0.0]\n";

/// The paper's vehicles with the followers started off their slots.
const OFFSET_STARTS: &str = r#"
[[vehicles]]
name = "leader"
model = "lauv_paper"
position = [40.0, 20.0, 4.0]
[[vehicles]]
name = "follower_0"
model = "lauv_paper"
position = [34.5, 15.0, 5.0]
[[vehicles]]
name = "follower_1"
model = "lauv_paper"
position = [35.0, 25.5, 3.2]
"#;

#[test]
fn adaptive_smc_converges_from_offset_starts_with_and_without_flow() {
    for base in [STILL, "base = \"paper\"\n"] {
        let text = format!("{base}{OFFSET_STARTS}");
        let text = text.as_str();
        let w = fly(scenario(text), ControllerKind::AdaptiveSmc, 30.0);
        for v in 1..3 {
            let d = slot_distance(&w, v);
            assert!(d < 0.1, "{text:?}: follower {v} is {d} m off its slot");
        }
        // The leader tracks its path too.
        assert!(slot_distance(&w, 0) < 0.1);
    }
}

#[test]
fn every_analytic_controller_converges_in_the_paper_flow() {
    for kind in [
        ControllerKind::AdaptiveSmcMpc,
        ControllerKind::TraditionalSmc,
        ControllerKind::Pid,
    ] {
        let w = fly(Scenario::load("paper").unwrap(), kind, 30.0);
        for v in 1..3 {
            let d = slot_distance(&w, v);
            assert!(d < 0.6, "{kind:?}: follower {v} is {d} m off its slot");
        }
    }
}

#[test]
fn robust_to_thirty_percent_model_error() {
    for err in [-0.3, 0.3] {
        let text = format!("base = \"paper\"\n[controller]\nmodel_error = {err}\n");
        let w = fly(scenario(&text), ControllerKind::AdaptiveSmc, 40.0);
        let m = w.envs()[0].metrics.followers[0].summary(40.0, 0.1);
        for i in 0..3 {
            assert!(
                m.position_max[i] < 0.1,
                "model error {err}: axis {i} max {}",
                m.position_max[i]
            );
        }
    }
}

#[test]
fn three_thruster_formation_converges() {
    let w = fly(
        Scenario::load("paper_torpedo").unwrap(),
        ControllerKind::AdaptiveSmc,
        120.0,
    );
    for (f, stats) in w.envs()[0].metrics.followers.iter().enumerate() {
        let s = stats.summary(120.0, 0.1);
        assert!(
            s.mean_distance_after < 0.5,
            "follower {f}: {} m",
            s.mean_distance_after
        );
    }
}

#[test]
fn mpc_never_violates_actuator_bounds() {
    for preset in ["paper", "paper_torpedo", "current_step"] {
        let sc = Scenario::load(preset).unwrap();
        let limit = sc.actuator.bounds();
        let mut w = World::new(sc, 1, None).unwrap();
        for v in 0..w.num_vehicles() {
            w.set_controller(v, ControllerKind::AdaptiveSmcMpc).unwrap();
        }
        w.reset(&[0]).unwrap();
        let na = w.action_dim();
        let zeros = vec![0.0; w.num_vehicles() * na];
        for _ in 0..300 {
            w.step(&zeros).unwrap();
            for d in &w.envs()[0].diag {
                assert!(d.mpc_attempted);
                for j in 0..na {
                    assert!(
                        d.command[j].abs() <= limit[j] + 1e-12,
                        "{preset}: {:?}",
                        d.command
                    );
                }
            }
        }
        assert!(w.envs()[0].metrics.mpc_solves >= 900);
    }
}

#[test]
fn mpc_falls_back_to_the_smc_command_when_the_solver_fails() {
    // One interior-point iteration cannot solve the constrained QP: every solve in which a
    // bound binds (the start-up from rest saturates the thrusters) fails and the shell applies
    // the SMC command; the others take the dense path. The formation still converges.
    let text = "base = \"paper\"\n[controller.mpc]\nmax_iterations = 1\n";
    let a = fly(scenario(text), ControllerKind::AdaptiveSmcMpc, 30.0);
    let m = &a.envs()[0].metrics;
    assert_eq!(m.mpc_solves, 600);
    assert!(m.mpc_constrained > 0);
    assert_eq!(m.mpc_fallbacks, m.mpc_constrained);
    for v in 1..3 {
        assert!(slot_distance(&a, v) < 0.1);
    }
    // With enough iterations none falls back.
    let b = fly(
        Scenario::load("paper").unwrap(),
        ControllerKind::AdaptiveSmcMpc,
        30.0,
    );
    assert_eq!(b.envs()[0].metrics.mpc_fallbacks, 0);
    assert!(b.envs()[0].metrics.mpc_constrained > 0);
}

#[test]
fn expert_action_is_what_the_adaptive_smc_would_do() {
    // Follower 0 external and fed the expert action every step flies exactly like follower 0
    // flown by the adaptive SMC inside the world.
    let sc = Scenario::load("paper").unwrap();
    let mut ext = World::new(sc.clone(), 1, None).unwrap();
    ext.set_controller(1, ControllerKind::External).unwrap();
    // Not asked for, the expert does not follow an external vehicle: reading it is an error.
    let err = ext.expert_actions().unwrap_err().to_string();
    assert!(err.contains("does not follow vehicle 1"), "{err}");
    ext.follow_expert(1, true).unwrap();
    let mut own = World::new(sc, 1, None).unwrap();
    ext.reset(&[4]).unwrap();
    own.reset(&[4]).unwrap();
    for _ in 0..150 {
        let actions = ext.expert_actions().unwrap();
        ext.step(&actions).unwrap();
        own.step(&vec![0.0; actions.len()]).unwrap();
    }
    assert_eq!(ext.vehicles(), own.vehicles());
    assert_eq!(ext.expert_actions().unwrap(), own.expert_actions().unwrap());
}

#[test]
fn an_expert_nobody_reads_changes_nothing_observable_and_starts_fresh_when_asked() {
    // Every vehicle external, seeded commands: with and without the expert following them
    // every output is the same bits; only the unread memory differs.
    let sc = Scenario::load("ocean").unwrap();
    let make = |expert: bool| {
        let mut w = World::new(sc.clone(), 2, None).unwrap();
        for v in 0..3 {
            w.set_controller(v, ControllerKind::External).unwrap();
            w.follow_expert(v, expert).unwrap();
        }
        w.reset(&[3, 4]).unwrap();
        w
    };
    let (mut on, mut off) = (make(true), make(false));
    let actions: Vec<f64> = (0..2 * 3 * on.action_dim())
        .map(|i| [20.0, -5.0, 3.0, 0.0, 2.0][i % 5] * 0.3)
        .collect();
    for _ in 0..80 {
        on.step(&actions).unwrap();
        off.step(&actions).unwrap();
        assert_eq!(on.vehicles(), off.vehicles());
    }
    for e in 0..2 {
        assert_eq!(on.metrics_json(e), off.metrics_json(e));
        assert_eq!(on.envs()[e].measured, off.envs()[e].measured);
        assert_ne!(on.expert_memory(e, 1), off.expert_memory(e, 1));
    }
    // Asked for mid-episode, the expert starts from a fresh memory (one step's update from
    // zero, not the history the other world's expert flew).
    assert!(off.expert_action(0, 1).is_err());
    off.follow_expert(1, true).unwrap();
    assert!(off.expert_action(0, 1).is_ok());
    let (fresh, long) = (off.expert_memory(0, 1), on.expert_memory(0, 1));
    assert_ne!(fresh, long);
    assert!(
        fresh
            .integral
            .iter()
            .zip(&long.integral)
            .any(|(a, b)| a.abs() < b.abs())
    );
    assert!(off.expert_action(0, 2).is_err());
}

#[test]
fn controlled_batches_are_deterministic_across_batch_sizes_and_threads() {
    let sc = Scenario::load("paper").unwrap();
    let run = |n: usize, threads: Option<usize>| {
        let mut w = World::new(sc.clone(), n, threads).unwrap();
        for v in 1..3 {
            w.set_controller(v, ControllerKind::AdaptiveSmcMpc).unwrap();
        }
        let seeds: Vec<u64> = (0..n as u64).map(|e| 50 + e).collect();
        w.reset(&seeds).unwrap();
        let zeros = vec![0.0; n * w.num_vehicles() * w.action_dim()];
        for _ in 0..20 {
            w.step(&zeros).unwrap();
        }
        w
    };
    let a = run(40, Some(1));
    let b = run(40, Some(2));
    assert_eq!(a.vehicles(), b.vehicles());
    let single = run(1, None);
    assert_eq!(&a.vehicles()[..3], single.vehicles());
}

#[test]
fn sliding_surface_and_reference_acceleration_follow_eq_15_16() {
    use shoal_core::control::guidance::surface;
    use shoal_core::control::{ControlInput, ControllerState, GuidanceConfig, Reference};
    let sc = Scenario::load("paper").unwrap();
    let model = &sc.nominal[1];
    let reference = Reference::default();
    // At rest, 1 m ahead in x and 0.5 m deep of the reference, ∫ε = 0 before this step.
    let eta = [1.0, 0.0, 0.5, 0.0, 0.0, 0.0];
    let nu = [0.0; 6];
    let input = ControlInput {
        model,
        actuator: &sc.actuator,
        eta: &eta,
        nu: &nu,
        reference: &reference,
        dt: 0.1,
        previous: &[0.0; 6],
        forecast: None,
        current: None,
    };
    let mut st = ControllerState::default();
    let s = surface(&input, &GuidanceConfig::default(), &mut st, &[1.0; 6]);
    assert_eq!(s.eps[0], 1.0);
    assert_eq!(s.eps[2], 0.5);
    assert_eq!(s.eps_dot, [0.0; 6]);
    // The integral took one step: ∫ε = ε dt.
    assert!((s.integral[0] - 0.1).abs() < 1e-15 && (st.integral[2] - 0.05).abs() < 1e-15);
    // Anti-windup: it stays within its limit however long the error lasts.
    let mut st = ControllerState::default();
    for _ in 0..1000 {
        surface(&input, &GuidanceConfig::default(), &mut st, &[1.0; 6]);
    }
    assert_eq!(st.integral[0], 1.0);
}

#[test]
fn randomisation_is_seeded_per_env_and_changes_the_episode() {
    let text = r#"
base = "paper"
[randomize]
flow_speed = [0.5, 1.5]
disturbance = [0.0, 1.0]
model_error = [0.0, 0.3]
start_offset = 1.0
path_shift = 5.0
"#;
    let sc = scenario(text);
    let run = |seeds: &[u64]| {
        let mut w = World::new(sc.clone(), seeds.len(), None).unwrap();
        w.reset(seeds).unwrap();
        let zeros = vec![0.0; seeds.len() * w.num_vehicles() * w.action_dim()];
        for _ in 0..50 {
            w.step(&zeros).unwrap();
        }
        w
    };
    let a = run(&[1, 2]);
    let b = run(&[2]);
    // Env 1 of a batch equals a single env with the same seed.
    assert_eq!(&a.vehicles()[3..], b.vehicles());
    let (e0, e1) = (&a.envs()[0].episode, &a.envs()[1].episode);
    assert_ne!(e0, e1);
    assert!((0.5..=1.5).contains(&e0.flow_scale));
    assert!(e0.path_shift.iter().all(|s| s.abs() <= 5.0));
    assert!(e0.model_error.is_some_and(|m| (0.0..=0.3).contains(&m)));
    // The flow query sees the episode's scale; the reference the episode's path shift.
    let plain = World::new(Scenario::load("paper").unwrap(), 1, None).unwrap();
    let p = [40.5, 40.5, 2.0];
    let (u, v) = (a.flow_velocity(0, p, 3.0), plain.flow_velocity(0, p, 3.0));
    assert!((u[0] - e0.flow_scale * v[0]).abs() < 1e-12);
    // The randomised controllers still fly the formation.
    let w = fly(sc, ControllerKind::AdaptiveSmc, 40.0);
    for v in 1..3 {
        assert!(
            slot_distance(&w, v) < 0.2,
            "follower {v}: {}",
            slot_distance(&w, v)
        );
    }
    // Pickling keeps the episode (and its nominal models).
    let a = Session::new(a);
    let again = Session::from_state_json(
        Scenario::from_toml(&a.world().scenario().to_toml(), "again", None).unwrap(),
        &a.state_json(),
        None,
    )
    .unwrap();
    assert_eq!(
        again.world().expert_actions().unwrap(),
        a.world().expert_actions().unwrap()
    );
}

/// Fly the paper's formation with the slots anchored on the leader as it is flown.
fn leader_anchored(extra: &str) -> World {
    let text = format!("base = \"paper\"\n[formation]\nanchor = \"leader_state\"\n{extra}");
    let mut w = World::new(scenario(&text), 1, None).unwrap();
    w.reset(&[3]).unwrap();
    w
}

fn slot_of_leader(leader: ([f64; 3], [f64; 3], f64), offset: [f64; 3]) -> [f64; 3] {
    let (p, _, psi) = leader;
    let (s, c) = psi.sin_cos();
    [
        p[0] + c * offset[0] - s * offset[1],
        p[1] + s * offset[0] + c * offset[1],
        p[2] + offset[2],
    ]
}

#[test]
fn leader_state_anchor_puts_the_slots_on_the_leader_as_flown() {
    let mut w = leader_anchored("");
    let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
    for _ in 0..150 {
        w.step(&zeros).unwrap();
    }
    let l = w.vehicles()[0];
    let want = slot_of_leader(
        ([l.eta[0], l.eta[1], l.eta[2]], [0.0; 3], l.eta[5]),
        [-4.0, -4.0, 0.0],
    );
    let got = w.envs()[0].refs[1].eta;
    for k in 0..3 {
        assert!((got[k] - want[k]).abs() < 1e-12, "{got:?} vs {want:?}");
    }
    // The leader's own disturbance response moves the slots: they differ from the path's.
    let path_anchored = fly(
        Scenario::load("paper").unwrap(),
        ControllerKind::AdaptiveSmc,
        15.0,
    );
    let p = path_anchored.envs()[0].refs[1].eta;
    assert!((0..3).map(|k| (p[k] - got[k]).abs()).fold(0.0, f64::max) > 1e-4);
    // And the followers still converge on them.
    let m = w.envs()[0].metrics.followers[0].summary(15.0, 0.1);
    assert!(
        m.position_max.iter().all(|x| *x < 0.1),
        "{:?}",
        m.position_max
    );
}

#[test]
fn delayed_broadcast_is_dead_reckoned() {
    // 0.5 s of delay: the slot at step k comes from the leader's state at step k − 5.
    let mut w = leader_anchored("comm_delay = 0.5\n");
    let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
    let mut history = Vec::new();
    for _ in 0..80 {
        w.step(&zeros).unwrap();
        let l = w.vehicles()[0];
        let r = nalgebra::Rotation3::from_euler_angles(l.eta[3], l.eta[4], l.eta[5]);
        let v = r * nalgebra::Vector3::new(l.nu[0], l.nu[1], l.nu[2]);
        history.push(([l.eta[0], l.eta[1], l.eta[2]], [v.x, v.y, v.z], l.eta[5]));
    }
    assert_eq!(w.envs()[0].leader_log.len(), 6);
    let (p, v, psi) = history[history.len() - 6];
    let age = 0.5;
    let b = w.envs()[0].leader_log.front().unwrap();
    let psi_now = psi + b.yaw_rate * age;
    let dead = [p[0] + v[0] * age, p[1] + v[1] * age, p[2] + v[2] * age];
    let want = slot_of_leader((dead, v, psi_now), [-4.0, 4.0, 0.0]);
    let got = w.envs()[0].refs[2].eta;
    for k in 0..3 {
        assert!((got[k] - want[k]).abs() < 1e-9, "{got:?} vs {want:?}");
    }
    // Communication settings need the leader_state anchor.
    let err = Scenario::from_toml(
        "base = \"paper\"\n[formation]\ncomm_delay = 0.2\n",
        "t",
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("formation.comm_delay"), "{err}");
}

#[test]
fn sensor_noise_is_seeded_and_has_the_stated_spread() {
    let text = "base = \"paper\"\n[sensors]\nposition_noise = 0.05\nvelocity_noise = 0.02\n";
    let run = |seed: u64| {
        let mut w = World::new(scenario(text), 1, None).unwrap();
        w.reset(&[seed]).unwrap();
        let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
        let mut dev = Vec::new();
        for _ in 0..400 {
            w.step(&zeros).unwrap();
            let (t, m) = (w.vehicles()[1], w.envs()[0].measured[1]);
            dev.push((m.eta[0] - t.eta[0], m.nu[0] - t.nu[0], m.eta[3] - t.eta[3]));
        }
        (w, dev)
    };
    let (a, dev) = run(5);
    let (b, _) = run(5);
    assert_eq!(a.vehicles(), b.vehicles(), "same seed, same noisy run");
    let sd = |f: &dyn Fn(&(f64, f64, f64)) -> f64| {
        (dev.iter().map(|d| f(d).powi(2)).sum::<f64>() / dev.len() as f64).sqrt()
    };
    assert!((sd(&|d| d.0) - 0.05).abs() < 0.008, "{}", sd(&|d| d.0));
    assert!((sd(&|d| d.1) - 0.02).abs() < 0.004, "{}", sd(&|d| d.1));
    assert_eq!(sd(&|d| d.2), 0.0, "no attitude noise configured");
    // The controllers fly on the noisy fix, so the trajectory differs from the noiseless one,
    // while the metrics use the truth and stay small.
    let (c, _) = run(6);
    assert_ne!(a.vehicles(), c.vehicles());
    let quiet = fly(
        Scenario::load("paper").unwrap(),
        ControllerKind::AdaptiveSmc,
        40.0,
    );
    assert_ne!(quiet.vehicles()[1].eta, a.vehicles()[1].eta);
    let m = a.envs()[0].metrics.followers[0].summary(40.0, 0.1);
    assert!(
        m.position_max.iter().all(|x| *x < 0.25),
        "{:?}",
        m.position_max
    );
    // Without [sensors] the measurement is the true state.
    assert_eq!(quiet.envs()[0].measured, quiet.vehicles().to_vec());
}

/// Peak slot distance of the followers and their commands' total variation per second in the
/// 20 s after `current_step`'s change, for env 0 flown by `kind`.
fn after_the_change(extra: &str, kind: ControllerKind, seed: u64) -> (f64, f64) {
    let sc = scenario(&format!("base = \"current_step\"\n{extra}"));
    let mut w = World::new(sc, 1, None).unwrap();
    for v in 1..3 {
        w.set_controller(v, kind).unwrap();
    }
    w.reset(&[seed]).unwrap();
    let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
    let (mut peak, mut tv, mut last): (f64, f64, Option<Vec<f64>>) = (0.0, 0.0, None);
    for _ in 0..500 {
        w.step(&zeros).unwrap();
        let t = w.time(0);
        if !(30.0..50.0).contains(&t) {
            continue;
        }
        let e = &w.envs()[0];
        for v in 1..3 {
            peak = peak.max(slot_distance(&w, v));
        }
        let cmd = e.previous[3..].to_vec();
        if let Some(prev) = &last {
            tv += cmd
                .iter()
                .zip(prev)
                .map(|(a, b)| (a - b).abs())
                .sum::<f64>();
        }
        last = Some(cmd);
    }
    (peak, tv / 2.0 / 20.0)
}

#[test]
fn mpc_with_the_flow_forecast_beats_the_smc_through_an_abrupt_current_change() {
    for seed in [0, 7] {
        let (smc_peak, smc_chat) = after_the_change("", ControllerKind::AdaptiveSmc, seed);
        let (mpc_peak, mpc_chat) = after_the_change("", ControllerKind::AdaptiveSmcMpc, seed);
        assert!(
            smc_peak >= 1.5 * mpc_peak,
            "seed {seed}: peak {smc_peak} vs {mpc_peak}"
        );
        // The implicit SMC no longer chatters (docs/control.md), so the MPC's smoothness is
        // no longer a 1.5× margin on every seed (1.97 ± 0.39× over 20 seeds in
        // benchmarks/results/control.json); it is never rougher.
        assert!(
            smc_chat >= mpc_chat,
            "seed {seed}: chattering {smc_chat} vs {mpc_chat}"
        );
        // The forecast is what anticipates the change: without flow knowledge the MPC's peak
        // error is larger.
        let blind = "[controller.mpc]\nforecast = \"none\"\n";
        let (blind_peak, _) = after_the_change(blind, ControllerKind::AdaptiveSmcMpc, seed);
        assert!(
            blind_peak > 1.5 * mpc_peak,
            "seed {seed}: {blind_peak} vs {mpc_peak}"
        );
    }
}

#[test]
fn paper_table2_targets_on_seed_0() {
    // The paper preset (eq. 24 thrusters, force allocation), left follower, the paper's gains:
    // max |e| after 11 s ≤ the paper's Table 2 (0.05, 0.08, 0.06 m), RMSE from t = 0 ≤ 1.5× the
    // paper's (0.20, 0.05, 0.10 m), the adaptive SMC beats the traditional one on RMSE with at
    // least 5× less chattering.
    let paper_max = [0.05, 0.08, 0.06];
    let paper_rmse = [0.20, 0.05, 0.10];
    let adaptive = fly(
        Scenario::load("paper").unwrap(),
        ControllerKind::AdaptiveSmc,
        120.0,
    );
    let traditional = fly(
        Scenario::load("paper").unwrap(),
        ControllerKind::TraditionalSmc,
        120.0,
    );
    let a = adaptive.envs()[0].metrics.followers[0].summary(120.0, 0.1);
    let t = traditional.envs()[0].metrics.followers[0].summary(120.0, 0.1);
    for i in 0..3 {
        assert!(
            a.position_max[i] <= paper_max[i],
            "axis {i}: {:?}",
            a.position_max
        );
        assert!(
            a.position_rmse[i] <= 1.5 * paper_rmse[i],
            "axis {i}: {:?}",
            a.position_rmse
        );
        assert!(
            a.position_rmse[i] < t.position_rmse[i],
            "{:?} vs {:?}",
            a.position_rmse,
            t.position_rmse
        );
    }
    assert!(
        t.chattering_index >= 5.0 * a.chattering_index,
        "{} vs {}",
        t.chattering_index,
        a.chattering_index
    );
}
