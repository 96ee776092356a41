//! The NEAT model contract shared by the exporter and the runtime.
//!
//! Everything both sides must agree on lives here: the network configuration
//! ([`NeatConfig`]), the bird's-eye-view (BEV) coordinate conventions ([`bev`]),
//! the official query grids ([`grid`]), the decoding of network outputs into
//! waypoints and a red-light count ([`decode`]), the ONNX input/output contract
//! ([`contract`]), the manifest written next to exported graphs ([`manifest`])
//! and the plausibility limits of the physical inputs ([`limits`], the bus
//! contract's `neat_can_contract::limits`). The controller constants
//! ([`ControllerConfig`], [`PidGains`]) and [`MAX_PRED_LEN`] belong to the
//! control law (`neat-control`) and are re-exported here.
//!
//! ```
//! use neat_models::NeatConfig;
//! let cfg = NeatConfig::default();
//! // Three cameras, an 8x8 token grid each from the 256x256 crops.
//! assert_eq!(cfg.num_images(), 3);
//! assert_eq!(cfg.num_tokens(), 192);
//! // The official plan (5 time steps) and light (16x32) query grids.
//! assert_eq!((cfg.plan_queries(), cfg.light_queries()), (5, 512));
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod bev;
pub mod check;
pub mod config;
pub mod contract;
pub mod decode;
pub mod grid;
pub mod manifest;
pub mod precision;

pub use neat_can_contract::limits;

pub use config::{ConfigError, ControllerConfig, NeatConfig, PidGains};
pub use contract::{ModelContract, TensorSpec};
pub use decode::{Waypoints, MAX_PRED_LEN};
pub use limits::LimitError;
pub use manifest::{Manifest, ManifestError};
pub use precision::Precision;
