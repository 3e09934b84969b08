//! Determinism of the batch: any batch size, any thread count, pickling.

use shoal_core::{Scenario, Session, World};

fn actions(num_envs: usize, nv: usize, na: usize, k: usize, env_offset: usize) -> Vec<f64> {
    // A deterministic, env-dependent command sequence.
    let mut out = Vec::with_capacity(num_envs * nv * na);
    for e in 0..num_envs {
        for v in 0..nv {
            for a in 0..na {
                let x = ((e + env_offset) * 31 + v * 7 + a * 3 + k) as f64;
                out.push(10.0 * (0.37 * x).sin());
            }
        }
    }
    out
}

fn run_batch(sc: &Scenario, seeds: &[u64], steps: usize, threads: Option<usize>) -> World {
    let mut w = World::new(sc.clone(), seeds.len(), threads).unwrap();
    w.reset(seeds).unwrap();
    let (nv, na) = (w.num_vehicles(), w.action_dim());
    for k in 0..steps {
        w.step(&actions(seeds.len(), nv, na, k, 0)).unwrap();
    }
    w
}

fn gm_scenario() -> Scenario {
    let mut cfg = Scenario::load("paper").unwrap().config;
    cfg.flow = toml::from_str(
        "kind = \"gauss_markov\"\nmean = [0.2, 0.1, 0.0]\nstd = [0.1, 0.1, 0.0]\nmax_speed = 0.5",
    )
    .unwrap();
    Scenario::from_config(cfg, None).unwrap()
}

#[test]
fn batch_of_n_equals_n_single_envs_bit_for_bit() {
    for sc in [
        Scenario::load("paper").unwrap(),
        Scenario::load("paper_torpedo").unwrap(),
        gm_scenario(),
    ] {
        let n = 70; // above the parallel threshold
        let seeds: Vec<u64> = (0..n as u64).map(|e| 1000 + e).collect();
        let batch = run_batch(&sc, &seeds, 30, None);
        let nv = batch.num_vehicles();
        let na = batch.action_dim();
        for e in [0usize, 1, 33, 69] {
            let mut single = World::new(sc.clone(), 1, None).unwrap();
            single.reset(&[seeds[e]]).unwrap();
            for k in 0..30 {
                single.step(&actions(1, nv, na, k, e)).unwrap();
            }
            assert_eq!(
                single.vehicles(),
                &batch.vehicles()[e * nv..(e + 1) * nv],
                "env {e} of {}",
                sc.config.name
            );
            assert_eq!(single.envs()[0].flow_state, batch.envs()[e].flow_state);
        }
    }
}

#[test]
fn one_and_two_threads_give_identical_bits() {
    let sc = gm_scenario();
    let seeds: Vec<u64> = (0..256).collect();
    let a = run_batch(&sc, &seeds, 20, Some(1));
    let b = run_batch(&sc, &seeds, 20, Some(2));
    assert_eq!(a.vehicles(), b.vehicles());
    let sc = Scenario::load("paper").unwrap();
    let a = run_batch(&sc, &seeds, 20, Some(1));
    let b = run_batch(&sc, &seeds, 20, Some(2));
    assert_eq!(a.vehicles(), b.vehicles());
}

#[test]
fn saved_state_continues_exactly() {
    let sc = gm_scenario();
    let mut a = Session::new(run_batch(&sc, &[5, 6, 7], 10, None));
    let mut b = Session::from_state_json(
        Scenario::from_toml(&a.world().scenario().to_toml(), "saved", None).unwrap(),
        &a.state_json(),
        None,
    )
    .unwrap();
    let (nv, na) = (a.world().num_vehicles(), a.world().action_dim());
    for k in 10..40 {
        let act = actions(3, nv, na, k, 0);
        a.world_mut().step(&act).unwrap();
        b.world_mut().step(&act).unwrap();
    }
    assert_eq!(a.world().vehicles(), b.world().vehicles());
    assert_eq!(a.state_json(), b.state_json());
}

#[test]
fn the_flow_state_is_saved_under_its_old_name_gm() {
    // `EnvState::flow_state` keeps the key `gm` in the saved state: states and pickles from
    // before the rename read, and the saved state's bytes (tests/data/digests.json) stay.
    let a = Session::new(run_batch(&gm_scenario(), &[5], 10, None));
    let json = a.state_json();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let env = &v["envs"][0];
    let saved: Vec<f64> = serde_json::from_value(env["gm"].clone()).unwrap();
    assert_eq!(saved, a.world().envs()[0].flow_state[..3]);
    assert!(
        saved.iter().any(|x| *x != 0.0),
        "a Gauss–Markov current moves"
    );
    assert!(env.get("flow_state").is_none());
}

#[test]
fn stepping_before_reset_and_bad_actions_are_errors() {
    let sc = Scenario::load("paper_wrench").unwrap();
    let mut w = World::new(sc, 2, None).unwrap();
    assert!(
        w.step(&[0.0; 36])
            .unwrap_err()
            .to_string()
            .contains("reset")
    );
    w.reset(&[0, 1]).unwrap();
    let err = w.step(&[0.0; 35]).unwrap_err().to_string();
    assert!(err.contains("expected 36"), "{err}");
    let mut bad = vec![0.0; 36];
    bad[20] = f64::NAN;
    let err = w.step(&bad).unwrap_err().to_string();
    assert!(err.contains("actions[1, 0, 2]"), "{err}");
}

/// Scenarios that exercise every term of the lane kernel: thrusters with force allocation and
/// fins without Munk terms (paper), the wrench, the torpedo (Munk terms and lag), REMUS 100 (hull
/// lift, cross-flow drag, damping fade) near the free surface in a Gauss–Markov current, and
/// an abrupt uniform current.
fn kernel_scenarios() -> Vec<Scenario> {
    let remus = Scenario::from_toml(
        r#"
name = "remus_surface"
[workspace]
min = [-200.0, -200.0, -5.0]
max = [400.0, 400.0, 50.0]
[[vehicles]]
name = "a"
model = "remus100"
position = [0.0, 0.0, 0.3]
body_velocity = [1.5, 0.0, 0.0, 0.0, 0.0, 0.0]
[[vehicles]]
name = "b"
model = "lauv"
position = [0.0, 10.0, 0.05]
[actuation]
mode = "wrench"
[flow]
kind = "gauss_markov"
mean = [0.2, -0.1, 0.0]
std = [0.1, 0.1, 0.0]
max_speed = 0.6
layer_divisors = [1.0, 2.0]
"#,
        "remus",
        None,
    )
    .unwrap();
    vec![
        Scenario::load("paper").unwrap(),
        Scenario::load("paper_wrench").unwrap(),
        Scenario::load("paper_torpedo").unwrap(),
        Scenario::load("current_step").unwrap(),
        remus,
    ]
}

fn run_kernel(
    sc: &Scenario,
    kernel: shoal_core::kernel::dispatch::Kernel,
    seeds: &[u64],
    steps: usize,
    threads: Option<usize>,
) -> World {
    let mut w = World::new(sc.clone(), seeds.len(), threads).unwrap();
    w.set_kernel(kernel).unwrap();
    w.reset(seeds).unwrap();
    let (nv, na) = (w.num_vehicles(), w.action_dim());
    for k in 0..steps {
        w.step(&actions(seeds.len(), nv, na, k, 0)).unwrap();
    }
    w
}

#[test]
fn every_lane_path_gives_the_same_bits() {
    use shoal_core::kernel::dispatch::Kernel;
    let paths: Vec<Kernel> = [Kernel::Scalar, Kernel::Avx2, Kernel::Avx512]
        .into_iter()
        .filter(|k| k.available())
        .collect();
    assert!(!paths.is_empty());
    for sc in kernel_scenarios() {
        let seeds: Vec<u64> = (0..37).map(|e| 7 + e).collect();
        let base = Session::new(run_kernel(&sc, paths[0], &seeds, 40, Some(1)));
        for &k in &paths {
            for threads in [Some(1), Some(2)] {
                let w = Session::new(run_kernel(&sc, k, &seeds, 40, threads));
                assert_eq!(
                    w.world().vehicles(),
                    base.world().vehicles(),
                    "{} {k:?}",
                    sc.config.name
                );
                assert_eq!(w.state_json(), base.state_json());
            }
            // And any batch size: env 13 alone, and the first five.
            let nv = sc.num_vehicles();
            let one = {
                let mut w = World::new(sc.clone(), 1, None).unwrap();
                w.set_kernel(k).unwrap();
                w.reset(&[seeds[13]]).unwrap();
                let na = w.action_dim();
                for step in 0..40 {
                    w.step(&actions(1, nv, na, step, 13)).unwrap();
                }
                w
            };
            assert_eq!(one.vehicles(), &base.world().vehicles()[13 * nv..14 * nv]);
            let five = run_kernel(&sc, k, &seeds[..5], 40, None);
            assert_eq!(five.vehicles(), &base.world().vehicles()[..5 * nv]);
        }
    }
}

#[test]
fn the_lane_kernel_agrees_with_the_scalar_model() {
    use shoal_core::kernel::dispatch::Kernel;
    for sc in kernel_scenarios() {
        let seeds = [3u64, 4, 5];
        let lanes = run_kernel(&sc, Kernel::Auto, &seeds, 200, None);
        let reference = run_kernel(&sc, Kernel::Reference, &seeds, 200, None);
        let mut worst: f64 = 0.0;
        for (a, b) in lanes.vehicles().iter().zip(reference.vehicles()) {
            for k in 0..6 {
                worst = worst.max((a.eta[k] - b.eta[k]).abs());
                worst = worst.max((a.nu[k] - b.nu[k]).abs());
            }
        }
        assert!(worst < 1e-9, "{}: {worst:e}", sc.config.name);
        let status: Vec<_> = lanes.envs().iter().map(|e| e.status).collect();
        let ref_status: Vec<_> = reference.envs().iter().map(|e| e.status).collect();
        assert_eq!(status, ref_status);
    }
}

#[test]
fn frozen_envs_and_envs_at_different_times_share_a_batch() {
    // Env 1 is reset half-way (its clock restarts), env 2 is driven into the pitch
    // singularity (frozen): every env still equals its own single-env run.
    let sc = Scenario::load("paper_wrench").unwrap();
    let mut w = World::new(sc.clone(), 4, Some(1)).unwrap();
    w.reset(&[1, 2, 3, 4]).unwrap();
    let (nv, na) = (w.num_vehicles(), w.action_dim());
    let mut singles: Vec<World> = (0..4)
        .map(|e| {
            let mut s = World::new(sc.clone(), 1, None).unwrap();
            s.reset(&[e as u64 + 1]).unwrap();
            s
        })
        .collect();
    for k in 0..120 {
        if k == 50 {
            w.reset_env(1, 99).unwrap();
            singles[1].reset(&[99]).unwrap();
        }
        if k == 20 {
            // Env 2, vehicle 1: nose almost straight up and still pitching up.
            let mut eta = w.vehicles()[2 * nv + 1].eta;
            eta[4] = 1.565; // 89.67°: set_vehicle_state refuses ±89.9° and beyond
            let nu = [0.5, 0.0, 0.0, 0.0, 1.0, 0.0];
            w.set_vehicle_state(2, 1, eta, nu).unwrap();
            singles[2].set_vehicle_state(0, 1, eta, nu).unwrap();
        }
        let mut all = Vec::new();
        for (e, s) in singles.iter_mut().enumerate() {
            let a = actions(1, nv, na, k, e);
            s.step(&a).unwrap();
            all.extend(a);
        }
        w.step(&all).unwrap();
    }
    for (e, s) in singles.iter().enumerate() {
        assert_eq!(s.vehicles(), &w.vehicles()[e * nv..(e + 1) * nv], "env {e}");
        assert_eq!(s.envs()[0].status, w.envs()[e].status);
    }
    assert!(
        (w.time(1) - w.time(0)).abs() > 1.0,
        "env 1 runs on its own clock"
    );
    assert_ne!(
        w.envs()[2].status,
        shoal_core::Status::Running,
        "env 2 froze"
    );
}

#[test]
fn mpc_timing_records_stay_bounded() {
    // The MPC's solve-time ring keeps at most MPC_TIMING_WINDOW samples however long the run.
    let sc = Scenario::load("paper").unwrap();
    let mut w = World::new(sc, 1, None).unwrap();
    w.set_controller(1, shoal_core::control::ControllerKind::AdaptiveSmcMpc)
        .unwrap();
    w.reset(&[0]).unwrap();
    let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
    let steps = shoal_core::limits::MPC_TIMING_WINDOW + 200;
    for _ in 0..steps {
        w.step(&zeros).unwrap();
    }
    let env = &w.envs()[0];
    assert_eq!(env.mpc_micros.len(), shoal_core::limits::MPC_TIMING_WINDOW);
    assert_eq!(env.metrics.mpc_solves, steps as u64);
    let m: serde_json::Value = serde_json::from_str(&w.metrics_json(0)).unwrap();
    assert!(m["mpc_median_solve_us"].as_f64().unwrap() > 0.0);
}
