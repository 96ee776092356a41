//! Start-up of a run from a [`RuntimeConfig`]: the gates and the
//! construction that come before the task set, so that a library user gets
//! the same checks as `neat-rt run`.
//!
//! - [`network`] (feature `model`): the network loaded on the perception
//!   core, its warm-up, and the freshness limit checked against it.
//! - [`perception`]: the configured perception source (network, scripted,
//!   cameras, recorded drive) and the controller constants it brings.
//! - [`gnss`]: the route file and planner of `[route]`.
//! - [`options`]: the run options and recorder options of a config.
//! - [`run`]: all of it in order, the bus opened, and the task set run.
//!
//! Every refusal is a [`StartupError`] naming the config key or file.

use crate::config::RuntimeConfigError;
use crate::supervise::RuntimeError;
use std::path::PathBuf;

pub mod gnss;
#[cfg(feature = "model")]
pub mod network;
pub mod options;
pub mod perception;
pub mod run;

pub use gnss::gnss_from_config;
#[cfg(feature = "model")]
pub use network::{check_perception_age, load_perception, warm_up, WarmUp};
pub use options::{options_from_config, recording_options};
pub use perception::{perception_from_config, straight_script};
pub use run::run_from_config;

/// Why a run did not start, or how it ended in error.
#[derive(Debug, thiserror::Error)]
pub enum StartupError {
    /// A configuration value (or a log path) refused.
    #[error(transparent)]
    Config(#[from] RuntimeConfigError),
    /// Real-time scheduling refused under `realtime.require = true`.
    #[error(transparent)]
    RealtimeRefused(#[from] crate::rt::RealtimeRefused),
    /// The shutdown signal handlers could not be installed.
    #[error("installing the shutdown signal handlers")]
    Signals(#[source] std::io::Error),
    /// The SIGUSR1 trigger of an armed panic injection could not be installed.
    #[error("installing the SIGUSR1 trigger of the fault injection")]
    InjectionTrigger(#[source] std::io::Error),
    /// The systemd notification could not be set up.
    #[error(transparent)]
    Notify(#[from] crate::notify::NotifyError),
    /// `route.file` could not be read.
    #[error("route.file: {0}")]
    RouteFile(neat_route::RouteError),
    /// `route.file` holds no route the planner takes.
    #[error("route.file {}: {source}", path.display())]
    RoutePlanner {
        /// The route file.
        path: PathBuf,
        /// What the planner refused.
        source: neat_route::RouteError,
    },
    /// `perception.neat_config` could not be read.
    #[error("perception.neat_config {}", path.display())]
    NeatConfig {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: neat_models::ConfigError,
    },
    /// The controller constants are invalid.
    #[error("controller configuration: {0}")]
    Controller(neat_control::ControlError),
    /// The network or the V4L2 cameras asked of a build without the
    /// `model` feature.
    #[error("{what}: this build of neat-runtime has no `model` feature (network, V4L2 cameras)")]
    NoModel {
        /// The setting that asks for it.
        what: &'static str,
    },
    /// The network in `perception.model_dir` could not be loaded.
    #[cfg(feature = "model")]
    #[error("perception.model_dir {}", dir.display())]
    Model {
        /// The model directory.
        dir: PathBuf,
        /// Why.
        #[source]
        source: neat_perception::PerceptionError,
    },
    /// A warm-up frame failed.
    #[cfg(feature = "model")]
    #[error("perception warm-up frame")]
    WarmUp(#[source] neat_perception::PerceptionError),
    /// `control.max_perception_age_ms` is shorter than one perception frame.
    #[error(
        "control.max_perception_age_ms = {limit_ms} ms is shorter than one perception frame on \
         this machine ({fastest_ms:.0} ms, the fastest of two warm-up frames): every result would \
         arrive stale and the vehicle would stay in safe stop; raise the limit or give perception \
         more threads or faster compute"
    )]
    PerceptionAge {
        /// The configured limit, ms.
        limit_ms: f64,
        /// The fastest warm-up frame, ms.
        fastest_ms: f64,
    },
    /// A camera of `[cameras]` refused its configuration.
    #[cfg(feature = "model")]
    #[error("{0}")]
    Cameras(neat_cameras::CameraError),
    /// `perception.source` names no readable recorded drive.
    #[cfg(feature = "model")]
    #[error("perception.source {source_name}: {error}")]
    Replay {
        /// The configured source.
        source_name: String,
        /// Why it cannot be read.
        error: neat_perception::PerceptionError,
    },
    /// The bus of `can.interface` could not be opened.
    #[error("can.interface {interface}")]
    Bus {
        /// The interface.
        interface: String,
        /// The bus error.
        #[source]
        source: RuntimeError,
    },
    /// The run ended in error (a task died, a thread did not start).
    #[error(transparent)]
    Run(RuntimeError),
}
