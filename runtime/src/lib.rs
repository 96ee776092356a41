//! neat-runtime: the real-time part of neat-rt.
//!
//! A fixed-period control task (absolute-deadline sleeps, SCHED_FIFO when
//! permitted) consumes the latest perception result, runs the NEAT controller,
//! and sends actuation frames through a supervisor that enforces limits and
//! safe stop. Tasks share data only through lock-free, allocation-free
//! channels ([`cell`]). See ARCHITECTURE.md, "Runtime tasks and channels".
//!
//! - [`control`]: one control tick (inputs, perception age, controller,
//!   supervisor, frames, telemetry), shared by real time and lockstep.
//! - [`supervisor`]: state machine and transmit-path limits.
//! - [`link`]: the CAN contract side (E2E receivers, sealed frames).
//! - [`perception`]: results, sources (scripted), ego-motion compensation.
//! - [`model`]: the NEAT network (`neat-perception`) as a perception source.
//! - [`rt`]: SCHED_FIFO/mlockall/pinning, absolute-deadline timer, overruns.
//! - [`tasks`]: the task set as data (thread, scheduling, CPU, start order).
//! - [`realtime`], [`supervise`]: the real-time task set and its supervision
//!   (task death, watchdog, safe-stop frames of a dead control task).
//! - [`lockstep`]: simulated-clock mode.
//! - [`notify`]: systemd readiness and watchdog keep-alives from the control task's progress.
//! - [`rtlog`], [`telemetry`]: binary logging and per-tick records.
//! - [`framing`], [`recorder`], [`canlog`]: crash-safe framing, run header,
//!   the recorder task (files per run, sync, rotation, write-error health)
//!   and its candump log of the bus.
//! - [`startup`]: a run from a config, with the gates of `neat-rt run`
//!   (warm-up and freshness limit, perception, route, bus).
//! - [`stats`]: fixed-size latency histograms and the percentile definition.
//!
//! ```
//! use neat_runtime::Faults;
//! // The status frame's fault bits, named as telemetry and logs name them.
//! let faults = Faults(Faults::SPEED_TIMEOUT.0 | Faults::PERCEPTION_STALE.0);
//! assert_eq!(faults.to_string(), "speed_timeout|perception_stale");
//! assert_eq!(Faults::NONE.to_string(), "none");
//! ```

#![warn(missing_docs)]

mod can_io;
pub mod canlog;
pub mod cell;
pub mod config;
pub mod control;
mod control_task;
pub mod faults;
pub mod framing;
pub mod gnss;
pub mod gnss_task;
pub mod link;
pub mod lockstep;
#[cfg(feature = "model")]
pub mod model;
pub mod notify;
pub mod perception;
mod perception_task;
pub mod realtime;
pub mod recorder;
pub mod rt;
pub mod rtlog;
mod segments;
pub mod startup;
pub mod stats;
pub mod supervise;
pub mod supervisor;
pub mod tasks;
pub mod telemetry;
#[cfg(test)]
mod test_support;

pub use control::{ControlCore, ControlParams, TickInput};
pub use faults::Faults;
pub use lockstep::Lockstep;
#[cfg(feature = "model")]
pub use model::{ModelPerception, OnFrames, ScriptedOnFrames};
pub use perception::{EgoState, Perceived, PerceptionResult, PerceptionSource, ScriptedPerception};
pub use startup::StartupError;
pub use supervise::{PanicInjection, RuntimeError, Task};
pub use supervisor::{Actuation, State, Supervisor, SupervisorConfig};
pub use telemetry::TickRecord;
