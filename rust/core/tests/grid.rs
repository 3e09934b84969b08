//! Gridded flows in the core, with a field reader of the test's own (the core reads no NetCDF:
//! the Python package registers the xarray reader): the shipped `gridded` preset loads, the
//! field is interpolated exactly for a linear field, and the batch gives the same bits for any
//! batch size and thread count.

use std::path::PathBuf;
use std::sync::Arc;

use shoal_core::error::ScenarioError;
use shoal_core::grid::{FieldReader, FieldRequest, RawField};
use shoal_core::{Scenario, World};

/// Hands over a field linear in every coordinate, covering the request's region with margin.
struct Linear;

fn span(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
        .collect()
}

fn linear(t: f64, z: f64, x: f64, y: f64) -> [f64; 3] {
    [
        0.1 + 0.002 * x - 0.001 * y + 0.0004 * t,
        -0.05 + 0.001 * x + 0.003 * z - 0.0002 * t,
        0.0001 * z,
    ]
}

impl FieldReader for Linear {
    fn read(&self, r: &FieldRequest<'_>) -> Result<RawField, ScenarioError> {
        let g = r.region;
        let time = span(g.time[0] - 5.0, g.time[1] + 5.0, 9);
        // Uneven depth levels (the binary-search path), even horizontal axes (the step path).
        let depth = vec![0.5, 1.5, 3.0, 6.0, 10.0, 15.0, 21.0, 40.0];
        let north = span(g.north[0] - 3.0, g.north[1] + 3.0, 17);
        let east = span(g.east[0] - 3.0, g.east[1] + 3.0, 13);
        let mut velocity = Vec::new();
        for &t in &time {
            for &z in &depth {
                for &x in &north {
                    for &y in &east {
                        velocity.extend(linear(t, z, x, y).map(|v| v as f32));
                    }
                }
            }
        }
        Ok(RawField {
            time,
            depth,
            north,
            east,
            velocity,
            sha256: "linear".into(),
            description: "a linear test field".into(),
            land: Vec::new(),
        })
    }

    fn data_dir(&self) -> Option<PathBuf> {
        Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../envs/shoal/data"))
    }
}

fn gridded() -> Scenario {
    shoal_core::grid::set_reader(Arc::new(Linear));
    Scenario::load("gridded").unwrap()
}

#[test]
fn the_gridded_preset_loads_and_its_field_is_interpolated_exactly() {
    let sc = gridded();
    let g = sc.flow.grid().expect("a gridded flow");
    assert_eq!(g.fields.len(), 1);
    assert_eq!(g.fields[0].sha256, "linear");
    let mut w = World::new(sc, 1, None).unwrap();
    w.reset(&[3]).unwrap();
    // Env 0's window of the field: (start time, north offset, east offset, file).
    let [t0, dn, de, file] = w.envs()[0].flow_state;
    assert_eq!(file, 0.0);
    assert!(t0 > 0.0 && dn != 0.0 && de != 0.0);
    for (p, t) in [
        ([3.0, 70.0, 4.2], 0.0),
        ([41.3, 12.9, 19.5], 97.25),
        ([80.0, 0.0, 0.7], 120.0),
    ] {
        let v = w.flow_velocity(0, p, t);
        // Above the shallowest level (0.5 m) the top level's value holds.
        let want = linear(t + t0, p[2].max(0.5), p[0] + dn, p[1] + de);
        for k in 0..3 {
            assert!(
                (v[k] - want[k]).abs() < 2e-7,
                "{p:?} {t}: {v:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn any_batch_and_thread_count_gives_the_same_bits() {
    let sc = gridded();
    let seeds: Vec<u64> = (0..70).map(|e| 500 + e).collect();
    let run = |seeds: &[u64], threads: Option<usize>| {
        let mut w = World::new(sc.clone(), seeds.len(), threads).unwrap();
        w.reset(seeds).unwrap();
        let zeros = vec![0.0; seeds.len() * w.num_vehicles() * w.action_dim()];
        for _ in 0..25 {
            w.step(&zeros).unwrap();
        }
        w
    };
    let one = run(&seeds, Some(1));
    let two = run(&seeds, Some(2));
    assert_eq!(one.vehicles(), two.vehicles());
    let nv = one.num_vehicles();
    for e in [0usize, 9, 69] {
        let single = run(&seeds[e..=e], None);
        assert_eq!(single.vehicles(), &one.vehicles()[e * nv..(e + 1) * nv]);
        assert_eq!(single.envs()[0].flow_state, one.envs()[e].flow_state);
    }
    // Every env its own window of the field (start time, offset), drawn from its seed.
    let windows: Vec<_> = one.envs().iter().map(|e| e.flow_state).collect();
    assert!(
        windows
            .iter()
            .all(|w| w[0] >= 0.0 && w[0] <= 450.0 && w[1].abs() <= 40.0)
    );
    assert!(windows.windows(2).all(|p| p[0] != p[1]));
}
