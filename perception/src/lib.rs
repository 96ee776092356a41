//! NEAT perception on tract: camera preprocessing, encoder + field inference,
//! decoding into waypoints and a red-light flag, frame sources and
//! interpretability images.
//!
//! - [`preprocess`]: the official centre crop, channels first, 0..255.
//! - [`engine`]: [`Perception`], plans built once, states reused per frame.
//! - [`encoder_par`]: the encoder as per-camera trunks on worker threads.
//! - [`kernels`]: the instruction set and matrix-product kernels tract runs here.
//! - [`tuning`]: `tuning.json`, the trunk forms measured fastest on this machine.
//! - [`tune`]: the measurement that writes it (`neat-rt tune`).
//! - [`source`]: [`FrameSource`] with a recorded-drive and a synthetic source.
//! - [`accuracy`]: calibration and evaluation frame sets, a model measured against fp32.
//! - [`viz`]: BEV semantic map, offset flow colours, attention over the cameras.
//!
//! ```no_run
//! use neat_perception::{CameraFrame, Perception, PerceptionOptions};
//! // A model directory written by `neat-rt export` (manifest verified at load).
//! let mut engine = Perception::load(std::path::Path::new("model"), PerceptionOptions::default())?;
//! let mut frame = CameraFrame::blank(400, 300);
//! frame.speed_mps = 4.0;
//! frame.target_point_m = [1.5, -12.0];
//! let out = engine.run(&frame)?;
//! println!("waypoints {:?}, red light {}", out.waypoints_m, out.red_light);
//! # Ok::<(), neat_perception::PerceptionError>(())
//! ```

#![warn(missing_docs)]

pub mod accuracy;
pub mod encoder_par;
pub mod engine;
pub mod error;
mod graph;
pub mod kernels;
pub mod output;
pub mod preprocess;
pub mod source;
pub mod tune;
pub mod tuning;
pub mod viz;

pub use engine::{
    EncoderMode, FieldMaps, Perception, PerceptionOptions, PerceptionOutput, PlanStart, RawOutputs,
    StageTimings,
};
pub use error::PerceptionError;
/// The `image` crate, re-exported so callers use the same `RgbImage` type.
pub use image;
pub use kernels::{KernelUse, TractMachine};
pub use source::{CameraFrame, DatasetSource, FrameSource, Measurement, SyntheticSource};
pub use tuning::{CpuSignature, Tuning, TuningReport};
