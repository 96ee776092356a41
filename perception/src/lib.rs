//! NEAT perception on tract: camera preprocessing, encoder + field inference,
//! decoding into waypoints and a red-light flag, frame sources and
//! interpretability images.
//!
//! - [`preprocess`]: the official centre crop, channels first, 0..255.
//! - [`engine`]: [`Perception`], plans built once, states reused per frame.
//! - [`encoder_par`]: the encoder as per-camera trunks on worker threads.
//! - [`source`]: [`FrameSource`] with a recorded-drive and a synthetic source.
//! - [`viz`]: BEV semantic map, offset flow colours, attention over the cameras.

#![warn(missing_docs)]

pub mod encoder_par;
pub mod engine;
pub mod error;
mod graph;
pub mod output;
pub mod preprocess;
pub mod source;
pub mod viz;

pub use engine::{
    EncoderMode, FieldMaps, Perception, PerceptionOptions, PerceptionOutput, PlanStart, RawOutputs,
    StageTimings,
};
pub use error::PerceptionError;
/// The `image` crate, re-exported so callers use the same `RgbImage` type.
pub use image;
pub use source::{CameraFrame, DatasetSource, FrameSource, Measurement, SyntheticSource};
