//! Errors of the plant model.

use neat_models::check::{check_keys, Rule};

/// Everything the plant refuses, each naming the offending thing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// A vehicle or plant parameter is out of its valid range.
    #[error("plant parameter `{field}` = {value}: {reason}")]
    Param {
        /// Name of the parameter.
        field: &'static str,
        /// The value found, as text.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// An actuation command is not finite or outside its range.
    #[error("actuation `{field}` = {value} is outside {range}")]
    Actuation {
        /// `steer`, `throttle` or `brake`.
        field: &'static str,
        /// The value received.
        value: f32,
        /// The accepted range, as text.
        range: &'static str,
    },
    /// A route cannot be built from the given points or spec.
    #[error("route: {0}")]
    Route(String),
    /// A light schedule is not usable.
    #[error("traffic light: {0}")]
    Light(String),
    /// A camera view cannot be rendered into the given buffer.
    #[error("render: {0}")]
    Render(String),
    /// Time was asked to go backwards.
    #[error("plant time cannot go back: now {now_ns} ns, asked for {asked_ns} ns")]
    TimeBackwards {
        /// Current plant time, ns.
        now_ns: u64,
        /// The time asked for, ns.
        asked_ns: u64,
    },
}

pub(crate) fn param(field: &'static str, value: impl ToString, reason: &'static str) -> PlantError {
    PlantError::Param {
        field,
        value: value.to_string(),
        reason,
    }
}

/// Checks `(field, value, rule)` rows in order; the first broken rule
/// becomes a [`PlantError::Param`] (see [`neat_models::check`]).
pub(crate) fn check_params(keys: &[(&'static str, f64, Rule)]) -> Result<(), PlantError> {
    check_keys(keys, param)
}
