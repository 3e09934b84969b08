//! The ocean tier in the core: the per-parameter model error is drawn as configured (each
//! parameter group separately, per vehicle and episode, within its bound, the same after a
//! saved state is restored), and the `ocean` preset's closed loop flies.

use shoal_core::{Scenario, Session, World};

fn scenario(text: &str) -> Scenario {
    Scenario::from_toml(text, "test", None).unwrap()
}

#[test]
fn per_parameter_model_error_is_drawn_as_configured() {
    let sc = scenario(
        "base = \"paper\"\n[randomize.parameter_error]\nmass = 0.3\nadded_mass = 0.1\n\
         damping = 0.2\nbuoyancy = 0.0\n",
    );
    let mut w = World::new(sc, 64, None).unwrap();
    let seeds: Vec<u64> = (0..64).collect();
    w.reset(&seeds).unwrap();
    let bounds = [0.3, 0.1, 0.2, 0.0];
    let mut spread = [0.0f64; 4];
    for env in w.envs() {
        let errs = &env.episode.parameter_errors;
        assert_eq!(errs.len(), 3, "one draw per vehicle");
        for e in errs {
            for k in 0..4 {
                assert!(e[k].abs() <= bounds[k], "{e:?}");
                spread[k] = spread[k].max(e[k].abs());
            }
        }
        // Drawn separately: the groups of one vehicle differ.
        assert_ne!(errs[0][0] / 0.3, errs[0][2] / 0.2);
        assert_ne!(errs[0], errs[1]);
    }
    // 192 draws of each group reach near their bound (uniform ±): > 90 % of it.
    for k in 0..3 {
        assert!(spread[k] > 0.9 * bounds[k], "{spread:?}");
    }
    assert_eq!(spread[3], 0.0);
    // The nominal model follows the draw: the mass × (1 + e₀), buoyancy × (1 + e₃).
    let e = w.envs()[5].episode.parameter_errors[1];
    let plant = &w.scenario().models[1].params;
    let nominal = shoal_core::control::gains::nominal_params_per_parameter(plant, e);
    assert!((nominal.mass - plant.mass * (1.0 + e[0])).abs() < 1e-12);
    assert!((nominal.added_mass[1] - plant.added_mass[1] * (1.0 + e[1])).abs() < 1e-12);
    assert!(
        (nominal.quadratic_damping[0] - plant.quadratic_damping[0] * (1.0 + e[2])).abs() < 1e-12
    );
    assert_eq!(nominal.buoyancy, plant.buoyancy);
    // Restored from its saved state, the world keeps the draws and flies the same.
    let zeros = vec![0.0; w.num_envs() * w.num_vehicles() * w.action_dim()];
    let mut a = Session::new(w);
    let mut b = Session::from_state_json(
        Scenario::from_toml(&a.world().scenario().to_toml(), "saved", None).unwrap(),
        &a.state_json(),
        None,
    )
    .unwrap();
    assert_eq!(b.world().envs()[5].episode.parameter_errors[1], e);
    for _ in 0..20 {
        a.world_mut().step(&zeros).unwrap();
        b.world_mut().step(&zeros).unwrap();
    }
    assert_eq!(a.world().vehicles(), b.world().vehicles());
}

#[test]
fn the_ocean_preset_flies_its_followers_into_formation() {
    // Seed 0, 60 s: every vehicle keeps flying (no divergence), the fins stay within their
    // limit, and from 1–2 m and up to 30° off, the followers close on their true slots.
    let sc = Scenario::load("ocean").unwrap();
    let mut w = World::new(sc, 1, None).unwrap();
    w.reset(&[0]).unwrap();
    let zeros = vec![0.0; w.num_vehicles() * w.action_dim()];
    let start: Vec<f64> = (1..3).map(|v| distance(&w, v)).collect();
    let mut late: f64 = 0.0;
    for k in 0..600 {
        w.step(&zeros).unwrap();
        if k >= 400 {
            late = late.max(distance(&w, 1)).max(distance(&w, 2));
        }
        for v in w.vehicles() {
            assert!(
                v.fins.iter().all(|d| d.abs() <= 0.4363 + 1e-12),
                "{:?}",
                v.fins
            );
        }
    }
    assert_eq!(w.envs()[0].status, shoal_core::Status::Running);
    assert!(start.iter().all(|d| *d > 1.0), "{start:?}");
    assert!(late < 2.0, "max slot distance over 40–60 s: {late}");
}

fn distance(w: &World, v: usize) -> f64 {
    let p = &w.vehicles()[v].eta;
    let r = &w.envs()[0].true_references()[v].eta;
    ((p[0] - r[0]).powi(2) + (p[1] - r[1]).powi(2) + (p[2] - r[2]).powi(2)).sqrt()
}
