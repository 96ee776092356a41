//! `neat-export`: writes the NEAT driving network as ONNX from the official
//! PyTorch checkpoints, a safetensors file or a seeded deterministic init.
//!
//! * [`weights`]: the parameter set keyed by the official state_dict names,
//!   its readers (torch.save checkpoints, safetensors), the seeded init and a
//!   safetensors writer.
//! * [`onnx`]: a small ONNX graph builder over tract's protobuf messages.
//! * [`encoder`], [`field`]: the two graphs of the contract in
//!   `neat_models::contract` (the field with the attention loop unrolled).
//! * [`readers`]: torch.save and safetensors readers, sizes checked before reading.
//! * [`export`]: the model directory (graphs + manifest): created, or updated
//!   in place keeping files the exporter does not own.
//!
//! ```no_run
//! use neat_export::export::{export_from, WeightsInput};
//! // The seeded model of tests and benchmarks; official checkpoints and
//! // safetensors files are other `WeightsInput`s.
//! let cfg = neat_models::NeatConfig::default();
//! let (_weights, manifest) = export_from(
//!     &WeightsInput::Seed(1),
//!     &cfg,
//!     std::path::Path::new("model"),
//!     neat_export::ExportOptions::default(),
//! )?;
//! println!("{} graphs written", manifest.graphs.len());
//! # Ok::<(), neat_export::ExportError>(())
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod calibrate;
pub mod encoder;
pub mod error;
pub mod export;
pub mod field;
mod named;
pub mod onnx;
pub mod quantize;
pub mod readers;
pub mod weights;
pub mod winograd;
pub mod winograd4;

pub use encoder::{ConvForm, TrunkForm};
pub use error::ExportError;
pub use export::{export_model, ExportExtras, ExportOptions, Int8Export};
pub use field::FieldForm;
pub use weights::{WeightSet, WeightTensor};
