//! Output dicts: the world's state and the task's outputs as fresh NumPy arrays.

use numpy::IntoPyArray;
use numpy::ndarray::{Array1, Array2, Array3};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use shoal_core::task::TaskOutputs;
use shoal_core::{Session, VehicleState, World as CoreWorld};

pub(crate) fn observation<'py>(py: Python<'py>, w: &CoreWorld) -> PyResult<Bound<'py, PyDict>> {
    let (e, n) = (w.num_envs(), w.num_vehicles());
    let vs = w.vehicles();
    let take = |k: usize, f: &dyn Fn(&VehicleState) -> &[f64]| {
        let mut out = Vec::with_capacity(e * n * k);
        for v in vs {
            out.extend_from_slice(f(v));
        }
        Array3::from_shape_vec((e, n, k), out).expect("shape matches")
    };
    let d = PyDict::new(py);
    d.set_item("position", take(3, &|v| &v.eta[..3]).into_pyarray(py))?;
    d.set_item("attitude", take(3, &|v| &v.eta[3..]).into_pyarray(py))?;
    d.set_item("body_velocity", take(6, &|v| &v.nu).into_pyarray(py))?;
    d.set_item("thrust", take(3, &|v| &v.thrust).into_pyarray(py))?;
    d.set_item("applied_wrench", take(6, &|v| &v.tau).into_pyarray(py))?;
    if w.scenario().actuator.has_fins() {
        d.set_item("fins", take(4, &|v| &v.fins).into_pyarray(py))?;
    }
    let time: Array1<f64> = (0..e).map(|i| w.time(i)).collect();
    d.set_item("time", time.into_pyarray(py))?;
    let status: Array1<u8> = w.envs().iter().map(|s| s.status as u8).collect();
    d.set_item("status", status.into_pyarray(py))?;
    Ok(d)
}

/// The task's outputs as a dict of fresh arrays; with `state`, the world's state dict too
/// (`"state"`; an adapter that reads it only now and then asks `World.state()` instead).
/// The keys of the vector env's info, in order: the present values, then the step's.
const VECTOR_KEYS: [&str; 10] = [
    "expert_action",
    "slot_distance",
    "time",
    "reward_formation",
    "reward_effort",
    "reward_smoothness",
    "reward_collision",
    "collision",
    "out_of_workspace",
    "diverged",
];

/// Their masks' keys.
const VECTOR_MASKS: [&str; 10] = [
    "_expert_action",
    "_slot_distance",
    "_time",
    "_reward_formation",
    "_reward_effort",
    "_reward_smoothness",
    "_reward_collision",
    "_collision",
    "_out_of_workspace",
    "_diverged",
];

/// The Gymnasium vector env's info of a step every env took (one learned follower): every
/// value as a fresh array, each with its `_key` mask (all true), the masks rows of one fresh
/// block — what `FormationVectorEnv` hands out, built here in one pass.
fn vector_info<'py>(
    py: Python<'py>,
    out: &TaskOutputs,
    e: usize,
    a: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item(
        VECTOR_KEYS[0],
        Array2::from_shape_vec((e, a), out.expert.clone())
            .expect("shape")
            .into_pyarray(py),
    )?;
    for (key, v) in VECTOR_KEYS[1..7].iter().zip([
        &out.slot_distance,
        &out.time,
        &out.reward_formation,
        &out.reward_effort,
        &out.reward_smoothness,
        &out.reward_collision,
    ]) {
        d.set_item(*key, Array1::from(v.clone()).into_pyarray(py))?;
    }
    for (key, v) in
        VECTOR_KEYS[7..]
            .iter()
            .zip([&out.collision, &out.out_of_workspace, &out.diverged])
    {
        d.set_item(*key, Array1::from(v.clone()).into_pyarray(py))?;
    }
    let masks = Array2::from_elem((VECTOR_KEYS.len(), e), true).into_pyarray(py);
    for (i, key) in VECTOR_MASKS.iter().enumerate() {
        d.set_item(*key, masks.get_item(i)?)?;
    }
    Ok(d)
}

pub(crate) fn task_dict<'py>(
    py: Python<'py>,
    s: &Session,
    out: TaskOutputs,
    state: bool,
    vector: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let w = s.world();
    let e = w.num_envs();
    let l = s.task().map_or(1, |t| t.config.learned.len());
    let a = w.action_dim();
    let dim = out.obs.len() / (e * l).max(1);
    let d = PyDict::new(py);
    if vector && l == 1 {
        d.set_item("vector_info", vector_info(py, &out, e, a)?)?;
    }
    d.set_item(
        "obs",
        Array3::from_shape_vec((e, l, dim), out.obs)
            .expect("shape")
            .into_pyarray(py),
    )?;
    for (key, v) in [
        ("reward", out.reward),
        ("reward_formation", out.reward_formation),
        ("reward_effort", out.reward_effort),
        ("reward_smoothness", out.reward_smoothness),
        ("reward_collision", out.reward_collision),
        ("slot_distance", out.slot_distance),
    ] {
        d.set_item(
            key,
            Array2::from_shape_vec((e, l), v)
                .expect("shape")
                .into_pyarray(py),
        )?;
    }
    d.set_item(
        "expert",
        Array3::from_shape_vec((e, l, a), out.expert)
            .expect("shape")
            .into_pyarray(py),
    )?;
    for (key, v) in [
        ("terminated", out.terminated),
        ("truncated", out.truncated),
        ("collision", out.collision),
        ("out_of_workspace", out.out_of_workspace),
        ("diverged", out.diverged),
    ] {
        d.set_item(key, Array1::from(v).into_pyarray(py))?;
    }
    d.set_item("time", Array1::from(out.time).into_pyarray(py))?;
    if state {
        d.set_item("state", observation(py, w)?)?;
    }
    Ok(d)
}
