//! The NEAT model contract shared by the exporter and the runtime.
//!
//! Everything both sides must agree on lives here: the network configuration
//! ([`NeatConfig`]), the bird's-eye-view (BEV) coordinate conventions ([`bev`]),
//! the official query grids ([`grid`]), the decoding of network outputs into
//! waypoints and a red-light count ([`decode`]), the ONNX input/output contract
//! ([`contract`]), the manifest written next to exported graphs ([`manifest`])
//! and the plausibility limits of the physical inputs ([`limits`]).

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod bev;
pub mod config;
pub mod contract;
pub mod decode;
pub mod grid;
pub mod limits;
pub mod manifest;

pub use config::{ConfigError, ControllerConfig, NeatConfig, PidGains};
pub use contract::{ModelContract, TensorSpec};
pub use decode::{Waypoints, MAX_PRED_LEN};
pub use limits::LimitError;
pub use manifest::{Manifest, ManifestError};
