//! Error types of the core. Every message names what is wrong and where.

use thiserror::Error;

/// A scenario (or vehicle) description that cannot be used.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum ScenarioError {
    /// The TOML could not be parsed into the scenario schema (syntax, unknown field, wrong type).
    #[error("scenario {origin}: {message}")]
    Parse { origin: String, message: String },
    /// A field has a value the model cannot accept.
    #[error("scenario field `{field}`: {message}")]
    Invalid { field: String, message: String },
    /// A preset or file that does not exist.
    #[error("{0}")]
    NotFound(String),
    /// An allocation sized by the input that the system refused.
    #[error("out of memory: {0}")]
    Memory(String),
}

impl ScenarioError {
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// A request the world cannot carry out (bad action buffer, stepping before reset, ...).
#[derive(Debug, Clone, Error, PartialEq)]
pub enum SimulationError {
    /// A call (its name) that needs a reset world.
    #[error("{0}() called before reset(): call reset(seed) first")]
    NotReset(&'static str),
    #[error("actions: expected {expected} values (num_envs × vehicles × {per_vehicle}), got {got}")]
    ActionLength {
        expected: usize,
        got: usize,
        per_vehicle: usize,
    },
    #[error("actions[{env}, {vehicle}, {index}] is not finite ({value})")]
    NonFiniteAction {
        env: usize,
        vehicle: usize,
        index: usize,
        value: f64,
    },
    #[error("env index {index} out of range (num_envs = {num_envs})")]
    EnvIndex { index: usize, num_envs: usize },
    #[error("{0}")]
    Invalid(String),
    /// An allocation the system refused.
    #[error("out of memory allocating {0}")]
    Memory(String),
    /// An internal error (a bug) confined to some envs, or a world left unusable by one.
    #[error("internal error: {0}")]
    Internal(String),
}
