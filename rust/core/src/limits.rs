//! Hard limits on what a scenario or a world may ask for (docs/robustness.md). Past them the
//! request is refused with an error that names the limit, instead of an allocation that aborts
//! the process, a loop that never ends or a number that overflows to infinity.

use crate::error::ScenarioError;

/// Envs × vehicles in one world (the batch's vehicle slots).
pub const MAX_VEHICLE_SLOTS: usize = 1 << 18;
/// Vehicle physics steps in one `step` call (`num_envs × vehicles × substeps`): about a second
/// on one core, so no call runs for minutes.
pub const MAX_STEP_WORK: usize = 1 << 22;
/// Bytes a world is assumed to need per vehicle slot when it is built (probed up front, so a
/// world the system cannot hold is a `MemoryError`, not an abort).
pub const BYTES_PER_SLOT: usize = 3072;
/// Vehicles in one scenario (leader and followers).
pub const MAX_VEHICLES: usize = 64;
/// Physics steps per control step (`control_dt / physics_dt`).
pub const MAX_SUBSTEPS: usize = 10_000;
/// Physics steps in an episode (`duration / physics_dt`).
pub const MAX_EPISODE_STEPS: f64 = 1e10;
/// Smallest physics step (s).
pub const MIN_PHYSICS_DT: f64 = 1e-5;
/// Threads of a world's private pool.
pub const MAX_THREADS: usize = 256;
/// Lanes of a lawnmower path.
pub const MAX_LANES: usize = 1_000;
/// Points of a waypoint or sampled path, or entries of any other array in a scenario.
pub const MAX_ARRAY_LEN: usize = 100_000;
/// A vehicle state component beyond ±this has diverged: the env ends with the non-finite flag
/// (positions stay within 10 × [`MAX_MAGNITUDE`], speeds far below it), so every state that a
/// world holds can be saved and loaded again.
pub const DIVERGED: f64 = 1e7;
/// Points of a waypoint path (its arc-length table holds 64 entries per segment).
pub const MAX_PATH_POINTS: usize = 10_000;
/// Control steps of delay: the leader's broadcast log, the task's leader-velocity delay.
pub const MAX_DELAY_STEPS: usize = 10_000;
/// Largest magnitude of any number in a scenario (SI units: 1000 km, 11.6 days, 1000 t, …).
pub const MAX_MAGNITUDE: f64 = 1e6;
/// Largest water or vehicle speed in a scenario (m/s).
pub const MAX_SPEED: f64 = 50.0;
/// Largest angular rate of a vehicle's initial state (rad/s).
pub const MAX_RATE: f64 = 20.0;
/// Smallest length that a path divides by (radius, lane length and spacing, cell sizes) (m).
pub const MIN_LENGTH: f64 = 1e-3;
/// Largest scenario or vehicle file read (bytes).
pub const MAX_FILE_BYTES: u64 = 1 << 20;
/// Largest scenario TOML text parsed (`World.from_toml`, a pickle's scenario): 4 files' worth,
/// room for a resolved scenario (its `base` files merged, vehicle models inline) written back
/// out. The parsed tree takes a few tens of bytes per byte of text, so this bounds a parse to
/// about 100 MB.
pub const MAX_TEXT_BYTES: usize = 4 << 20;
/// JSON bytes of saved state allowed per vehicle slot: the paper preset's state is about
/// 3.1 KB per slot, so the largest world fits with room.
pub const STATE_BYTES_PER_SLOT: usize = 4096;
/// Largest saved-state JSON read (a pickle's state): [`MAX_VEHICLE_SLOTS`] ×
/// [`STATE_BYTES_PER_SLOT`] = 1 GiB, the state of the largest world a pickle can hold.
pub const MAX_STATE_BYTES: usize = MAX_VEHICLE_SLOTS * STATE_BYTES_PER_SLOT;
/// Samples kept for the MPC's solve-time statistics (a ring of the latest solves per env).
pub const MPC_TIMING_WINDOW: usize = 4096;

/// Every number in a TOML tree finite and within ±[`MAX_MAGNITUDE`], every array at most
/// [`MAX_ARRAY_LEN`] long; the error names the field (`flow.center[1]`).
pub fn check_tree(value: &toml::Value, field: &str) -> Result<(), ScenarioError> {
    match value {
        toml::Value::Float(x) => {
            if !x.is_finite() || x.abs() > MAX_MAGNITUDE {
                return Err(ScenarioError::invalid(
                    field,
                    // Only a non-finite value is shown: numbers of a file are its contents.
                    if x.is_finite() {
                        format!("must be finite and within ±{MAX_MAGNITUDE:e}")
                    } else {
                        format!("must be finite and within ±{MAX_MAGNITUDE:e}, got {x}")
                    },
                ));
            }
        }
        toml::Value::Integer(i) => {
            if i.unsigned_abs() as f64 > MAX_MAGNITUDE {
                return Err(ScenarioError::invalid(
                    field,
                    format!("must be within ±{MAX_MAGNITUDE:e}"),
                ));
            }
        }
        toml::Value::Array(items) => {
            if items.len() > MAX_ARRAY_LEN {
                return Err(ScenarioError::invalid(
                    field,
                    format!(
                        "has {} entries, more than the limit of {MAX_ARRAY_LEN}",
                        items.len()
                    ),
                ));
            }
            for (i, item) in items.iter().enumerate() {
                check_tree(item, &format!("{field}[{i}]"))?;
            }
        }
        toml::Value::Table(t) => {
            for (k, v) in t {
                let name = if field.is_empty() {
                    k.clone()
                } else {
                    format!("{field}.{k}")
                };
                check_tree(v, &name)?;
            }
        }
        toml::Value::String(_) | toml::Value::Boolean(_) | toml::Value::Datetime(_) => {}
    }
    Ok(())
}

/// `|x| ≤ bound`, false for NaN.
#[inline]
pub fn within(x: f64, bound: f64) -> bool {
    x.abs() <= bound
}

/// [`check_tree`] of anything that serialises (a configuration built in Rust).
pub fn check_serialised<T: serde::Serialize>(value: &T, field: &str) -> Result<(), ScenarioError> {
    match toml::Value::try_from(value) {
        Ok(v) => check_tree(&v, field),
        // Only non-finite or out-of-range numbers fail to serialise here.
        Err(e) => Err(ScenarioError::invalid(field, e.to_string())),
    }
}

/// `x` within `[lo, hi]` (and finite), else an error naming `field` and the unit.
pub fn check_range(field: &str, x: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ScenarioError> {
    if x.is_finite() && x >= lo && x <= hi {
        Ok(())
    } else {
        Err(ScenarioError::invalid(
            field,
            format!("must be within [{lo}, {hi}]{unit}, got {x}"),
        ))
    }
}

/// Check that a noise level is a finite standard deviation of physical size.
pub fn check_std(field: &str, v: f64, max: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && (0.0..=max).contains(&v) {
        Ok(())
    } else {
        Err(ScenarioError::invalid(
            field,
            format!("must be a standard deviation in [0, {max}], got {v}"),
        ))
    }
}
