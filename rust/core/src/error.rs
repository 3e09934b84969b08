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
    /// A field with a value the model cannot accept. The message says what the field must be;
    /// the offending value itself (a trailing `, got …`) is dropped, so an error never quotes
    /// a file's contents (docs/robustness.md) — only a non-finite number is named.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        let mut message = message.into();
        if let Some(i) = message.find(", got ") {
            let value = message[i + ", got ".len()..].trim();
            let non_finite = matches!(value, "NaN" | "inf" | "-inf");
            if !non_finite {
                message.truncate(i);
            }
        }
        Self::Invalid {
            field: field.into(),
            message,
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

/// A deserialisation path as Shoal's errors name fields (`a.b[2].c`), `None` when empty. Every
/// key on a path was matched to a field of Shoal's schema (its structs deny unknown fields;
/// its only map, a gridded flow's `sha256`, sits inside the tagged `[flow]` that serde reads
/// whole), so the path quotes Shoal's names, not a file's; as a guard, it stops before any key
/// not of their form (lower-case snake case).
pub(crate) fn schema_path(path: &serde_path_to_error::Path) -> Option<String> {
    use serde_path_to_error::Segment;
    use std::fmt::Write;
    let mut out = String::new();
    for segment in path {
        match segment {
            Segment::Seq { index } => {
                let _ = write!(out, "[{index}]");
            }
            Segment::Map { key } if is_schema_name(key) => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(key);
            }
            _ => break,
        }
    }
    (!out.is_empty()).then_some(out)
}

fn is_schema_name(key: &str) -> bool {
    key.len() <= 64
        && key.as_bytes().first().is_some_and(u8::is_ascii_lowercase)
        && key
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
}
