//! Three V4L2 cameras (front, left, right) as the NEAT runtime's frame
//! source: mmap streaming through the `v4l` crate, RGB24 / YUYV / MJPEG
//! to RGB, any sensor size fitted to the official 400x300, the kernel's
//! CLOCK_MONOTONIC buffer timestamp as each frame's exposure time.
//!
//! - [`config`]: `[cameras]` of `neat.toml` ([`CamerasConfig`]).
//! - [`convert`]: pixel formats and the scale-to-cover fit.
//! - [`capture`]: one device, newest-frame policy, timestamp checks.
//! - [`source`]: [`V4l2Source`], synchronised frame sets within
//!   `cameras.max_skew_ms`, per-camera faults, reopening, recovery.
//! - [`health`]: fault bits, counts, and the status the CAN message reports.
//! - [`output`]: frames into V4L2 output nodes (vivid's loop-back in HIL).
//! - [`list`]: devices, formats, sizes and rates for `neat-rt cameras list`.
//!
//! Without the default `v4l2` feature only [`config`], [`health`] and
//! [`error`] are built (no V4L2 bindings, no tract): the runtime's control
//! path and its status frame need no more.
//!
//! ```
//! use neat_cameras::{CamFaults, CamerasConfig, Health};
//!
//! CamerasConfig::default().validate()?;
//! // A stalled front camera: the set is not used until two good sets in a row.
//! let mut health = Health::new(2);
//! health.fault(0, CamFaults::STALLED);
//! assert_eq!(health.faults()[0].to_string(), "stalled|recovering");
//! assert!(!health.good_set());
//! assert!(health.good_set());
//! assert!(health.faults()[0].is_empty());
//! # Ok::<(), neat_cameras::CameraError>(())
//! ```

#![warn(missing_docs)]

#[cfg(feature = "v4l2")]
pub mod capture;
pub mod config;
#[cfg(feature = "v4l2")]
pub mod convert;
pub mod error;
pub mod health;
#[cfg(feature = "v4l2")]
pub mod list;
#[cfg(feature = "v4l2")]
pub mod output;
#[cfg(feature = "v4l2")]
pub mod source;

pub use config::{CamerasConfig, PixelFormat, CAMERAS};
pub use error::CameraError;
pub use health::{CamFaults, Health, SharedStatus, StatusSnapshot};
#[cfg(feature = "v4l2")]
pub use output::OutputNode;
#[cfg(feature = "v4l2")]
pub use source::{FrameSet, V4l2Source};
