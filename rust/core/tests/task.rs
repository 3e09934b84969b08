//! The learning task over a world: its rules, its observation, reward and episode end, the
//! residual action mode, and its saved state (docs/envs.md).

use shoal_core::control::ControllerKind;
use shoal_core::task::observation::{LEADER_VELOCITY, OBS_BASE, PREVIOUS_ACTION};
use shoal_core::task::{ObservationSpec, RewardWeights, TaskConfig, observation_bounds};
use shoal_core::{Scenario, Session, SimulationError, World};

fn config(learned: Vec<usize>) -> TaskConfig {
    TaskConfig {
        learned,
        residual: None,
        max_episode_steps: 5,
        observation_noise: 0.0,
        leader_delay: 0,
        weights: RewardWeights::default(),
        expert: true,
        observation: ObservationSpec::default(),
        reward_length: None,
    }
}

fn session(envs: usize, cfg: TaskConfig) -> Session {
    let world = World::new(Scenario::load("paper").unwrap(), envs, None).unwrap();
    let mut s = Session::new(world);
    s.configure_task(cfg).unwrap();
    s
}

fn invalid(cfg: &TaskConfig) -> String {
    match cfg.validate(3) {
        Err(SimulationError::Invalid(m)) => m,
        other => panic!("expected an invalid-config error, got {other:?}"),
    }
}

#[test]
fn the_rules_refuse_what_cannot_be_a_task() {
    assert!(config(vec![1, 2]).validate(3).is_ok());
    assert!(invalid(&config(vec![])).contains("at least one learned follower"));
    assert!(invalid(&config(vec![0])).contains("not a follower"));
    assert!(invalid(&config(vec![3])).contains("not a follower"));
    assert!(invalid(&config(vec![1, 1])).contains("listed twice"));
    let mut c = config(vec![1]);
    c.max_episode_steps = 0;
    assert!(invalid(&c).contains("max_episode_steps"));
    let mut c = config(vec![1]);
    c.observation_noise = -1.0;
    assert!(invalid(&c).contains("observation_noise"));
    let mut c = config(vec![1]);
    c.weights.effort = f64::NAN;
    assert!(invalid(&c).contains("weights[1]"));
    let mut c = config(vec![1]);
    c.residual = Some(0.0);
    assert!(invalid(&c).contains("residual_scale"));
    let mut c = config(vec![1]);
    c.leader_delay = usize::MAX;
    assert!(invalid(&c).contains("leader_delay"));
    // The session refuses it too, and the learned followers keep their controllers.
    let world = World::new(Scenario::load("paper").unwrap(), 1, None).unwrap();
    let mut s = Session::new(world);
    assert!(s.configure_task(config(vec![1, 1])).is_err());
    assert!(s.task().is_none());
    assert_eq!(s.world().scenario().kinds[1], ControllerKind::AdaptiveSmc);
}

#[test]
fn outputs_have_the_documented_shapes_bounds_and_reward() {
    let mut s = session(2, config(vec![1, 2]));
    assert_eq!(s.world().scenario().kinds[1], ControllerKind::External);
    let a = s.world().action_dim();
    let dim = OBS_BASE + a;
    let out = s.task_reset(&[3, 4], None).unwrap();
    assert_eq!(out.obs.len(), 2 * 2 * dim);
    assert!(
        out.reward.iter().all(|&r| r == 0.0),
        "a reset has no reward"
    );
    let (lo, hi) = observation_bounds(a, 0);
    assert_eq!(lo.len(), dim);
    // Zero actions: the previous action block reads zero, everything lies in its bounds.
    let out = s.task_step(&vec![0.0; 2 * 2 * a]).unwrap();
    for row in out.obs.chunks(dim) {
        assert!(
            row.iter()
                .zip(&lo)
                .zip(&hi)
                .all(|((x, l), h)| l <= x && x <= h)
        );
        assert!(
            row[PREVIOUS_ACTION..PREVIOUS_ACTION + a]
                .iter()
                .all(|&x| x == 0.0)
        );
        assert!(
            row[LEADER_VELOCITY..PREVIOUS_ACTION]
                .iter()
                .any(|&x| x != 0.0)
        );
    }
    // The reward is the sum of its terms; the formation term is exp(-(d / ℓ)²).
    let ell = s.world().scenario().config.metrics.score_length;
    for i in 0..4 {
        let d = out.slot_distance[i];
        let formation = (-(d / ell).powi(2)).exp();
        assert!((out.reward_formation[i] - formation).abs() < 1e-12);
        let sum = out.reward_formation[i]
            + out.reward_effort[i]
            + out.reward_smoothness[i]
            + out.reward_collision[i];
        assert_eq!(out.reward[i], sum);
    }
    // A clipped action is what the next observation reports as the previous one.
    let out = s.task_step(&vec![5.0; 2 * 2 * a]).unwrap();
    for row in out.obs.chunks(dim) {
        assert!(
            row[PREVIOUS_ACTION..PREVIOUS_ACTION + a]
                .iter()
                .all(|&x| x == 1.0)
        );
    }
    assert!(out.reward_effort.iter().all(|&r| r < 0.0));
}

#[test]
fn episodes_truncate_at_their_length_and_nan_actions_are_refused() {
    let mut s = session(1, config(vec![1]));
    s.task_reset(&[0], None).unwrap();
    let a = s.world().action_dim();
    for k in 1..=5 {
        let out = s.task_step(&vec![0.0; a]).unwrap();
        assert_eq!(out.truncated[0], k == 5, "step {k}");
        assert!(!out.terminated[0]);
    }
    let err = s.task_step(&vec![f64::NAN; a]).unwrap_err();
    assert!(matches!(err, SimulationError::NonFiniteAction { .. }));
}

#[test]
fn a_zero_residual_flies_the_expert() {
    let mut cfg = config(vec![1]);
    cfg.residual = Some(0.5);
    let mut s = session(1, cfg);
    s.task_reset(&[9], None).unwrap();
    // The same scenario with follower 1 flown by the adaptive SMC itself.
    let mut w = World::new(Scenario::load("paper").unwrap(), 1, None).unwrap();
    w.reset(&[9]).unwrap();
    let (n, a) = (w.num_vehicles(), w.action_dim());
    for _ in 0..20 {
        s.task_step(&vec![0.0; a]).unwrap();
        w.step(&vec![0.0; n * a]).unwrap();
    }
    assert_eq!(s.world().vehicles(), w.vehicles());
}

#[test]
fn a_saved_task_continues_exactly_and_a_tampered_one_is_refused() {
    let mut cfg = config(vec![1, 2]);
    cfg.observation_noise = 0.05;
    cfg.leader_delay = 2;
    let mut a = session(2, cfg);
    a.task_reset(&[1, 2], None).unwrap();
    let na = a.world().action_dim();
    let act: Vec<f64> = (0..2 * 2 * na).map(|i| (i as f64 * 0.3).sin()).collect();
    for _ in 0..4 {
        a.task_step(&act).unwrap();
    }
    let toml = a.world().scenario().to_toml();
    let sc = || Scenario::from_toml(&toml, "saved", None).unwrap();
    let json = a.state_json();
    let mut b = Session::from_state_json(sc(), &json, None).unwrap();
    assert_eq!(b.state_json(), json);
    let (oa, ob) = (a.task_step(&act).unwrap(), b.task_step(&act).unwrap());
    assert_eq!(oa.obs, ob.obs);
    assert_eq!(oa.reward, ob.reward);
    // A learned vehicle that is the leader: the task does not fit the scenario.
    let tampered = json.replace("\"learned\":[1,2]", "\"learned\":[0,2]");
    assert_ne!(tampered, json);
    let err = Session::from_state_json(sc(), &tampered, None).unwrap_err();
    assert!(err.to_string().contains("state.task"), "{err}");
}

fn ocean_session(cfg: TaskConfig) -> Session {
    let world = World::new(Scenario::load("ocean").unwrap(), 1, None).unwrap();
    let mut s = Session::new(world);
    s.configure_task(cfg).unwrap();
    s
}

#[test]
fn the_honest_observation_reads_the_followers_belief_not_the_leaders_state() {
    // Version 2 in a tier with a link: the leader's velocity is the follower's reckoned one,
    // the nearest vehicle the nearest of the reckoned leader and the teammates' believed slots;
    // the rest of the observation is version 1's, bit for bit.
    let mut v1 = config(vec![1, 2]);
    v1.max_episode_steps = 100;
    let mut v2 = v1.clone();
    v2.observation.version = 2;
    let (mut a, mut b) = (ocean_session(v1), ocean_session(v2));
    a.task_reset(&[5], None).unwrap();
    b.task_reset(&[5], None).unwrap();
    let na = a.world().action_dim();
    let dim = OBS_BASE + na + 1;
    for _ in 0..30 {
        let (oa, ob) = (
            a.task_step(&vec![0.0; 2 * na]).unwrap(),
            b.task_step(&vec![0.0; 2 * na]).unwrap(),
        );
        assert_eq!(a.world().vehicles(), b.world().vehicles());
        for (ra, rb) in oa.obs.chunks(dim).zip(ob.obs.chunks(dim)) {
            let tail = PREVIOUS_ACTION + na;
            for k in (0..dim).filter(|k| !(LEADER_VELOCITY..PREVIOUS_ACTION).contains(k)) {
                if !(tail..tail + 3).contains(&k) {
                    assert_eq!(ra[k], rb[k], "index {k}");
                }
            }
        }
    }
    // The belief: the follower's own slot on it is its reference.
    let w = b.world();
    for v in [1, 2] {
        let f = w
            .believed_formation(0, v)
            .expect("the ocean's slots ride on the link");
        let r = &w.envs()[0].refs[v];
        for k in 0..3 {
            assert!(
                (f.slots[v - 1][k] - r.eta[k]).abs() < 1e-9,
                "follower {v} axis {k}"
            );
        }
        assert_eq!(f.slots.len(), 2);
    }
    assert!(
        w.believed_formation(0, 0).is_none(),
        "the leader has no belief of itself"
    );
    // Where the slots ride on the leader's path there is no belief: the versions agree.
    let world = World::new(Scenario::load("paper").unwrap(), 1, None).unwrap();
    assert!(world.believed_formation(0, 1).is_none());
}

#[test]
fn the_controller_state_is_the_experts_memory_normalised() {
    let mut cfg = config(vec![1]);
    cfg.observation.controller_state = true;
    let mut s = session(1, cfg);
    s.task_reset(&[2], None).unwrap();
    let na = s.world().action_dim();
    let dim = OBS_BASE + na + 12;
    // A few steps off the slot: the integral grows but stays inside its anti-windup limit.
    let mut out = s.task_step(&vec![0.0; na]).unwrap();
    for _ in 0..6 {
        out = s.task_step(&vec![0.1; na]).unwrap();
    }
    assert_eq!(out.obs.len(), dim);
    let w = s.world();
    let memory = w.expert_memory(0, 1);
    let g = &w.scenario().controllers.adaptive.gains;
    let block = &out.obs[dim - 12..];
    // The paper's slots are inertial positions, turned into the body frame: the norms agree.
    let norm = |x: &[f64]| x.iter().map(|v| v * v).sum::<f64>().sqrt();
    let want: Vec<f64> = (0..3)
        .map(|k| memory.integral[k] / g.integral_limit[k])
        .collect();
    let got: Vec<f64> = block[..3].iter().map(|&x| f64::from(x)).collect();
    assert!((norm(&want) - norm(&got)).abs() < 1e-5, "{want:?} {got:?}");
    assert!(norm(&want) > 0.0 && want.iter().all(|x| x.abs() < 1.0));
    assert!(
        block[3..6].iter().all(|&x| x == 0.0),
        "attitude slots unused in paper"
    );
}

#[test]
fn the_new_task_settings_are_checked() {
    let mut c = config(vec![1]);
    c.observation.version = 3;
    assert!(invalid(&c).contains("observation_version"));
    let mut c = config(vec![1]);
    c.reward_length = Some(0.0);
    assert!(invalid(&c).contains("reward_length"));
    // A leader delay needs the leader's navigation velocity: not version 2 with a link.
    let mut c = config(vec![1]);
    c.leader_delay = 2;
    c.observation.version = 2;
    let world = World::new(Scenario::load("ocean").unwrap(), 1, None).unwrap();
    let mut s = Session::new(world);
    assert!(s.configure_task(c.clone()).is_err());
    c.observation.version = 1;
    assert!(s.configure_task(c).is_ok());
    // The reward length sets the formation term's ℓ.
    let mut c = config(vec![1]);
    c.reward_length = Some(0.25);
    let mut s = session(1, c);
    s.task_reset(&[1], None).unwrap();
    let out = s.task_step(&vec![0.3; s.world().action_dim()]).unwrap();
    let d = out.slot_distance[0];
    assert!((out.reward_formation[0] - (-(d / 0.25).powi(2)).exp()).abs() < 1e-12);
}
