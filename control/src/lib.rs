//! The NEAT control law (official `control_pid` and the agent's
//! post-processing) and its PID controllers, in fixed point: deterministic
//! on every platform, bounded time, no allocation after construction.
//!
//! - [`fx`]: the Q format ([`Q16`] = `I16F16`), boundary conversion, rounded
//!   square root and a CORDIC `atan2`, with their error bounds.
//! - [`pid`]: [`PidController`], official semantics plus optional output
//!   clamp with anti-windup and integrator freeze (off by default).
//! - [`law`]: [`NeatController`], the control law on [`ControlInput`]s.
//! - [`config`]: the law's constants ([`ControllerConfig`], [`PidGains`])
//!   and [`MAX_PRED_LEN`]; `serde` support behind the `serde` feature.
//!
//! The crate is `no_std` and uses no heap: it builds for microcontrollers
//! (CI builds it for `thumbv7em-none-eabihf`).
//!
//! Bad input: a NaN or infinite input is refused with a
//! [`ControlError::NonFinite`] naming the field (the state is untouched);
//! values outside the Q16 range saturate and are reported in
//! [`ControlOutput::flags`].
//!
//! ```
//! use neat_control::{ControlInput, ControllerOptions, NeatController};
//! let cfg = neat_control::ControllerConfig::default();
//! let mut ctl = NeatController::new(&cfg, ControllerOptions::default());
//! // Standing still, waypoints straight ahead (y forward negative), 2 m apart.
//! let waypoints = [[0.0, -2.0], [0.0, -4.0]];
//! let out = ctl
//!     .step(&ControlInput { waypoints_m: &waypoints, speed_mps: 0.0, target_m: [0.0, -20.0], red_light: false })
//!     .expect("finite input");
//! assert!(out.throttle > 0.0 && out.brake == 0.0);
//! assert!(out.steer.abs() < 1e-3);
//! // A NaN is refused, naming the field, and leaves the state untouched.
//! let bad = ControlInput { waypoints_m: &waypoints, speed_mps: f32::NAN, target_m: [0.0, -20.0], red_light: false };
//! assert!(ctl.step(&bad).is_err());
//! ```

#![cfg_attr(not(test), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod config;
pub mod fx;
pub mod law;
pub mod pid;

pub use config::{ControllerConfig, PidGains, Waypoints, MAX_PRED_LEN};
pub use fx::Q16;
pub use law::{
    Axis, ControlError, ControlFlags, ControlInput, ControlMetadata, ControlOutput, ControlRaw,
    ControllerOptions, InputField, NeatController,
};
pub use pid::{PidConfigIssue, PidController, PidOptions, PidStep, MAX_WINDOW};
