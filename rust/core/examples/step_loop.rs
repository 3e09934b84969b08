//! Steps the paper scenario (no disturbance) single-threaded and prints vehicle-steps/s.
//! `cargo run --release -p shoal-core --example step_loop -- [num_envs] [control_steps]`

use std::time::Instant;

use shoal_core::{Scenario, World};

fn main() {
    let mut args = std::env::args().skip(1);
    let num_envs: usize = args.next().map_or(256, |a| a.parse().expect("num_envs"));
    let steps: usize = args
        .next()
        .map_or(200, |a| a.parse().expect("control_steps"));
    let mut cfg = Scenario::load("paper").expect("preset").config;
    cfg.disturbance = None;
    let sc = Scenario::from_config(cfg, None).expect("valid");
    let substeps = sc.substeps;
    let mut world = World::new(sc, num_envs, Some(1)).expect("world");
    let seeds: Vec<u64> = (0..num_envs as u64).collect();
    world.reset(&seeds).expect("reset");
    let n = world.num_vehicles() * world.action_dim();
    let mut actions = vec![0.0; num_envs * n];
    for a in actions.chunks_mut(6) {
        a[0] = 8.34;
    }
    let t0 = Instant::now();
    for _ in 0..steps {
        world.step(&actions).expect("step");
    }
    let secs = t0.elapsed().as_secs_f64();
    let vsteps = (num_envs * world.num_vehicles() * substeps * steps) as f64;
    println!(
        "{num_envs} envs × {} vehicles, {steps} control steps: {:.3} M vehicle-steps/s",
        world.num_vehicles(),
        vsteps / secs / 1e6
    );
}
