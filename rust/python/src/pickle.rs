//! Pickling: a World is saved as its resolved scenario TOML and the session's state JSON
//! (`World.__reduce__`), and rebuilt from them here.

use std::sync::Mutex;
use std::sync::atomic::AtomicBool;

use pyo3::prelude::*;
use shoal_core::{Scenario, Session};

use crate::convert::usize_arg;
use crate::error::{catch, scenario_err};
use crate::world::World;

/// Unpickling helper: rebuild a World from its scenario TOML and state JSON.
#[pyfunction]
#[pyo3(signature = (scenario_toml, state_json, threads = None))]
pub(crate) fn _world_from_state(
    scenario_toml: &str,
    state_json: &str,
    threads: Option<&Bound<'_, PyAny>>,
) -> PyResult<World> {
    // As `World(threads=…)`: a non-negative int (TypeError, ValueError naming `threads`).
    let threads = threads
        .filter(|t| !t.is_none())
        .map(|t| usize_arg(t, "threads", usize::MAX))
        .transpose()?;
    let inner = catch(|| {
        let sc = Scenario::from_toml(scenario_toml, "pickled scenario", None)
            .map_err(|e| scenario_err(&e))?;
        Session::from_state_json(sc, state_json, threads).map_err(|e| scenario_err(&e))
    })?;
    Ok(World {
        inner: Mutex::new(inner),
        poisoned: AtomicBool::new(false),
    })
}
