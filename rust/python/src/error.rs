//! One place where core errors become Python exceptions.

use pyo3::create_exception;
use pyo3::exceptions::{PyMemoryError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use shoal_core::{ScenarioError as CoreScenarioError, SimulationError as CoreSimulationError};

create_exception!(
    shoal,
    ScenarioError,
    PyValueError,
    "A scenario or vehicle description that cannot be used (the message names the field)."
);
create_exception!(
    shoal,
    SimulationError,
    PyRuntimeError,
    "The world cannot carry out the request in its current state (e.g. step before reset)."
);

create_exception!(
    shoal,
    InternalError,
    SimulationError,
    "An internal error (a bug in Shoal): the call failed without harming the process."
);

thread_local! {
    /// A Python exception that must reach the caller as it is (Ctrl-C, `SystemExit`,
    /// `MemoryError` in a field reader), raised instead of the core error it ended in.
    static PENDING: std::cell::RefCell<Option<PyErr>> = const { std::cell::RefCell::new(None) };
}

/// Keep `err` to be raised by the next [`scenario_err`] on this thread.
pub(crate) fn stash(err: PyErr) {
    PENDING.with(|p| *p.borrow_mut() = Some(err));
}

pub fn scenario_err(e: &CoreScenarioError) -> PyErr {
    if let Some(err) = PENDING.with(|p| p.borrow_mut().take()) {
        return err;
    }
    match e {
        CoreScenarioError::Memory(_) => PyMemoryError::new_err(e.to_string()),
        _ => ScenarioError::new_err(e.to_string()),
    }
}

pub fn simulation_err(e: &CoreSimulationError) -> PyErr {
    match e {
        CoreSimulationError::NotReset(_) => SimulationError::new_err(e.to_string()),
        CoreSimulationError::Memory(_) => PyMemoryError::new_err(e.to_string()),
        CoreSimulationError::Internal(_) => InternalError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// The message of a caught panic.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// Panics of a call that has no world yet (construction, unpickling) as `InternalError`.
pub fn catch<R>(f: impl FnOnce() -> PyResult<R>) -> PyResult<R> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|payload| {
        Err(InternalError::new_err(format!(
            "internal error (a bug in Shoal, please report it): {}",
            panic_message(payload.as_ref())
        )))
    })
}
