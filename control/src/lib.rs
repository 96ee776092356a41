//! The NEAT control law (official `control_pid` and the agent's
//! post-processing) and its PID controllers, in fixed point: deterministic
//! on every platform, bounded time, no allocation after construction.
//!
//! - [`fx`]: the Q format ([`Q16`] = `I16F16`), boundary conversion, rounded
//!   square root and a CORDIC `atan2`, with their error bounds.
//! - [`pid`]: [`PidController`], official semantics plus optional output
//!   clamp with anti-windup and integrator freeze (off by default).
//! - [`law`]: [`NeatController`], the control law on [`ControlInput`]s.
//!
//! Bad input: a NaN or infinite input is refused with a
//! [`ControlError::NonFinite`] naming the field (the state is untouched);
//! values outside the Q16 range saturate and are reported in
//! [`ControlOutput::flags`].

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod fx;
pub mod law;
pub mod pid;

pub use fx::Q16;
pub use law::{
    Axis, ControlError, ControlFlags, ControlInput, ControlMetadata, ControlOutput, ControlRaw,
    ControllerOptions, InputField, NeatController,
};
pub use pid::{PidConfigIssue, PidController, PidOptions, PidStep, MAX_WINDOW};
