//! `shoal._core`: the PyO3 binding of `shoal-core`, one file per concept — module
//! registration here; the `Scenario` class (`scenario.rs`), the `World` class (`world.rs`), argument conversion (`convert.rs`),
//! output dicts (`outputs.rs`), pickling (`pickle.rs`), errors (`error.rs`), the field reader
//! of gridded flows (`fields.rs`). It converts and
//! validates arrays, releases the GIL while stepping and maps errors; all physics, control and
//! task rules live in `shoal-core`.

// PyO3 hands extracted arguments (arrays, vectors) to #[pymethods] by value.
#![allow(clippy::needless_pass_by_value)]

mod convert;
mod error;
mod fields;
mod outputs;
mod pickle;
mod scenario;
mod world;

use pyo3::prelude::*;
use shoal_core::scenario::{SCENARIO_PRESETS, VEHICLE_PRESETS};

use crate::error::{InternalError, ScenarioError, SimulationError};
use crate::world::World;

/// Names of the scenario presets.
#[pyfunction]
fn scenario_presets() -> Vec<&'static str> {
    SCENARIO_PRESETS.iter().map(|(n, _)| *n).collect()
}

/// Names of the vehicle presets.
#[pyfunction]
fn vehicle_presets() -> Vec<&'static str> {
    VEHICLE_PRESETS.iter().map(|(n, _)| *n).collect()
}

/// TOML text of a scenario or vehicle preset.
#[pyfunction]
fn preset_toml(name: &str) -> PyResult<&'static str> {
    SCENARIO_PRESETS
        .iter()
        .chain(VEHICLE_PRESETS)
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| ScenarioError::new_err(format!("no preset named {name:?}")))
}

/// A preset's episode length in control steps (duration / control_dt, rounded), read from its
/// `[time]` and its bases' without compiling it (no field file is loaded).
#[pyfunction]
fn preset_control_steps(name: &str) -> PyResult<u64> {
    let t = shoal_core::scenario::preset_time(name).map_err(|e| error::scenario_err(&e))?;
    Ok((t.duration / t.control_dt).round() as u64)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<World>()?;
    m.add_class::<scenario::Scenario>()?;
    m.add_function(wrap_pyfunction!(pickle::_world_from_state, m)?)?;
    m.add_function(wrap_pyfunction!(scenario_presets, m)?)?;
    m.add_function(wrap_pyfunction!(vehicle_presets, m)?)?;
    m.add_function(wrap_pyfunction!(preset_toml, m)?)?;
    m.add_function(wrap_pyfunction!(preset_control_steps, m)?)?;
    m.add_function(wrap_pyfunction!(fields::_register_field_reader, m)?)?;
    m.add("ScenarioError", py.get_type::<ScenarioError>())?;
    m.add("SimulationError", py.get_type::<SimulationError>())?;
    m.add("InternalError", py.get_type::<InternalError>())?;
    m.add("STATUS_FAILED", 3u8)?;
    m.add("STATUS_BEYOND_DATA", 4u8)?;
    m.add("STATUS_AGROUND", 5u8)?;
    limits(m)?;
    m.add("STATUS_RUNNING", 0u8)?;
    m.add("STATUS_NON_FINITE", 1u8)?;
    m.add("STATUS_PITCH_SINGULARITY", 2u8)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    facts(m)?;
    task(m)?;
    Ok(())
}

/// Facts the core owns that Python lists would otherwise restate: the controller kinds (in the
/// core's order, `external` last; `ANALYTIC_KINDS` without it), the `[metrics]` defaults, the
/// scenario's sections.
fn facts(m: &Bound<'_, PyModule>) -> PyResult<()> {
    use shoal_core::control::ControllerKind;
    let kinds = ControllerKind::ALL.map(ControllerKind::name);
    m.add(
        "CONTROLLER_KINDS",
        pyo3::types::PyTuple::new(m.py(), kinds)?,
    )?;
    let analytic: Vec<&str> = kinds
        .into_iter()
        .filter(|k| *k != ControllerKind::External.name())
        .collect();
    m.add(
        "ANALYTIC_KINDS",
        pyo3::types::PyTuple::new(m.py(), analytic)?,
    )?;
    let d = shoal_core::metrics::MetricsConfig::default();
    let metrics = pyo3::types::PyDict::new(m.py());
    metrics.set_item("convergence_time", d.convergence_time)?;
    metrics.set_item("score_length", d.score_length)?;
    metrics.set_item("convergence_threshold", d.convergence_threshold)?;
    metrics.set_item("collision_distance", d.collision_distance)?;
    m.add("METRICS_DEFAULTS", metrics)?;
    let sections = shoal_core::scenario::SECTIONS;
    m.add(
        "SCENARIO_SECTIONS",
        pyo3::types::PyTuple::new(m.py(), sections)?,
    )?;
    Ok(())
}

/// The learning task's facts the Python adapters build on (one home: `shoal_core::task`).
fn task(m: &Bound<'_, PyModule>) -> PyResult<()> {
    use shoal_core::task::{RewardWeights, observation as o};
    m.add("OBS_BASE", o::OBS_BASE)?;
    m.add("OBS_LEADER_VELOCITY", o::LEADER_VELOCITY)?;
    m.add("OBS_PREVIOUS_ACTION", o::PREVIOUS_ACTION)?;
    let w = RewardWeights::default();
    let weights = pyo3::types::PyDict::new(m.py());
    weights.set_item("formation", w.formation)?;
    weights.set_item("effort", w.effort)?;
    weights.set_item("smoothness", w.smoothness)?;
    weights.set_item("collision", w.collision)?;
    m.add("REWARD_WEIGHTS", weights)?;
    m.add("OBS_CONTROLLER_STATE", o::CONTROLLER_STATE)?;
    m.add(
        "OBSERVATION_VERSIONS",
        pyo3::types::PyTuple::new(m.py(), o::OBSERVATION_VERSIONS)?,
    )?;
    m.add_function(wrap_pyfunction!(observation_bounds, m)?)?;
    m.add_function(wrap_pyfunction!(observation_layout, m)?)?;
    Ok(())
}

/// The observation's arguments, checked: an action size within [1, 6], 0 or 1 scenario
/// extras, a known version.
fn observation_spec(
    action_dim: usize,
    extras: usize,
    version: u8,
    controller_state: bool,
) -> PyResult<shoal_core::task::ObservationSpec> {
    use pyo3::exceptions::PyValueError;
    if !(1..=6).contains(&action_dim) {
        return Err(PyValueError::new_err(format!(
            "action_dim must be within [1, 6], got {action_dim}"
        )));
    }
    if extras > 1 {
        return Err(PyValueError::new_err(format!(
            "extras must be 0 or 1 (the packet age), got {extras}"
        )));
    }
    let versions = shoal_core::task::observation::OBSERVATION_VERSIONS;
    if !versions.contains(&version) {
        return Err(PyValueError::new_err(format!(
            "version must be one of {versions:?}, got {version}"
        )));
    }
    Ok(shoal_core::task::ObservationSpec {
        version,
        controller_state,
    })
}

type Bounds<'py> = (
    Bound<'py, numpy::PyArray1<f32>>,
    Bound<'py, numpy::PyArray1<f32>>,
);

/// The observation space's lower and upper bounds (float32) for `action_dim` actions,
/// `extras` values after the base block (`World.observation_extras`: the acoustic packet's
/// age) and, with `controller_state`, the controller-state block.
#[pyfunction]
#[pyo3(signature = (action_dim, extras = 0, controller_state = false))]
fn observation_bounds(
    py: Python<'_>,
    action_dim: usize,
    extras: usize,
    controller_state: bool,
) -> PyResult<Bounds<'_>> {
    use numpy::IntoPyArray;
    let spec = observation_spec(action_dim, extras, 2, controller_state)?;
    let (lo, hi) = shoal_core::task::observation::spec_bounds(action_dim, extras, &spec);
    Ok((lo.into_pyarray(py), hi.into_pyarray(py)))
}

/// The observation's layout: one dict per value, in order — "index", "name", "meaning",
/// "unit", "frame", "low", "high" (docs/envs.md's table and an exported policy's contract).
#[pyfunction]
#[pyo3(signature = (action_dim, extras = 0, version = 2, controller_state = false))]
fn observation_layout(
    py: Python<'_>,
    action_dim: usize,
    extras: usize,
    version: u8,
    controller_state: bool,
) -> PyResult<Bound<'_, pyo3::types::PyList>> {
    let spec = observation_spec(action_dim, extras, version, controller_state)?;
    let list = pyo3::types::PyList::empty(py);
    for (i, e) in shoal_core::task::observation::observation_layout(action_dim, extras, &spec)
        .into_iter()
        .enumerate()
    {
        let d = pyo3::types::PyDict::new(py);
        d.set_item("index", i)?;
        d.set_item("name", e.name)?;
        d.set_item("meaning", e.meaning)?;
        d.set_item("unit", e.unit)?;
        d.set_item("frame", e.frame)?;
        d.set_item("low", e.low)?;
        d.set_item("high", e.high)?;
        list.append(d)?;
    }
    Ok(list)
}

/// The documented limits (docs/robustness.md) as module constants.
fn limits(m: &Bound<'_, PyModule>) -> PyResult<()> {
    use shoal_core::limits as l;
    m.add("MAX_VEHICLE_SLOTS", l::MAX_VEHICLE_SLOTS)?;
    m.add("MAX_VEHICLES", l::MAX_VEHICLES)?;
    m.add("MAX_STEP_WORK", l::MAX_STEP_WORK)?;
    m.add("MAX_SUBSTEPS", l::MAX_SUBSTEPS)?;
    m.add("MAX_THREADS", l::MAX_THREADS)?;
    m.add("MAX_LANES", l::MAX_LANES)?;
    m.add("MAX_ARRAY_LEN", l::MAX_ARRAY_LEN)?;
    m.add("MAX_MAGNITUDE", l::MAX_MAGNITUDE)?;
    m.add("MAX_FILE_BYTES", l::MAX_FILE_BYTES)?;
    m.add("MAX_TEXT_BYTES", l::MAX_TEXT_BYTES)?;
    m.add("MAX_STATE_BYTES", l::MAX_STATE_BYTES)?;
    m.add("MAX_GRID_VALUES", shoal_core::grid::MAX_GRID_VALUES)?;
    Ok(())
}
