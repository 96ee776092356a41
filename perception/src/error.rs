//! Errors of the perception crate; each names the input or file that is wrong.

use neat_models::decode::DecodeError;
use neat_models::ManifestError;

/// Everything that can go wrong between a camera image and decoded waypoints.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// An image file could not be opened or read.
    #[error("image {path}: cannot read: {source}")]
    ImageIo {
        /// The image file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An image file is not a decodable PNG or JPEG.
    #[error("image {path}: cannot decode: {message}")]
    ImageDecode {
        /// The image file.
        path: String,
        /// Decoder message.
        message: String,
    },
    /// An image is not 8-bit, 3-channel RGB (the official agent feeds RGB only).
    #[error("image {name}: pixel format {found}, expected 8-bit RGB (3 channels); convert RGBA/grey images to RGB first")]
    PixelFormat {
        /// The image file or camera.
        name: String,
        /// The pixel format found, e.g. `Rgba8` or `L8`.
        found: String,
    },
    /// An image is smaller than the centre crop.
    #[error("image {name}: {width_px}x{height_px} px is smaller than the {crop_px}x{crop_px} centre crop")]
    TooSmall {
        /// The image file or camera.
        name: String,
        /// Image width.
        width_px: u32,
        /// Image height.
        height_px: u32,
        /// Side of the crop.
        crop_px: u32,
    },
    /// An image header claims a size above the decoding bound; nothing was allocated for it.
    #[error("image {name}: header claims {width_px}x{height_px} px, above the limit of {max_side_px}x{max_side_px} px and {max_pixels} pixels (MAX_IMAGE_SIDE_PX, MAX_IMAGE_PIXELS)")]
    TooLarge {
        /// The image file.
        name: String,
        /// Width from the header.
        width_px: u32,
        /// Height from the header.
        height_px: u32,
        /// Largest side accepted.
        max_side_px: u32,
        /// Largest pixel count accepted.
        max_pixels: u64,
    },
    /// A scalar input is NaN or infinite.
    #[error("input `{name}` = {value}: must be finite")]
    NonFinite {
        /// The input, e.g. `speed_mps` or `target_point_m.x`.
        name: &'static str,
        /// The value received.
        value: f32,
    },
    /// A configuration the runtime does not implement.
    #[error("unsupported configuration `{field}` = {value}: {reason}")]
    Unsupported {
        /// The config field.
        field: &'static str,
        /// Its value.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The model directory's manifest is missing, invalid or does not match the graphs.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// A graph does not follow the ONNX contract of the manifest.
    #[error("graph {file}: {message}")]
    Contract {
        /// The graph file.
        file: String,
        /// What does not match.
        message: String,
    },
    /// tract could not load, type or optimise a graph.
    #[error("graph {file}: tract cannot load it: {message}")]
    Load {
        /// The graph file.
        file: String,
        /// tract's error chain.
        message: String,
    },
    /// tract failed while running a graph.
    #[error("running {graph}: {message}")]
    Run {
        /// `encoder`, `encoder head`, `encoder tail`, `encoder fusion` or `field`.
        graph: &'static str,
        /// tract's error chain.
        message: String,
    },
    /// The network emitted non-finite or wrongly sized outputs.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// A recorded drive is missing files or holds invalid measurements.
    #[error("dataset {path}: {message}")]
    Dataset {
        /// The file or directory concerned.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A live camera source failed (device missing or gone, stalled,
    /// skewed set, format change, undecodable frame).
    #[error("{message}")]
    Camera {
        /// `front`, `left`, `right` or `set`.
        camera: String,
        /// The camera crate's message (names the device and the key).
        message: String,
    },
}

impl PerceptionError {
    /// Whether the error is the model's (manifest, integrity, contract,
    /// graph load, unsupported model configuration) rather than an input's:
    /// the `neat-rt` binary exits with the model-error code for these.
    pub fn is_model_error(&self) -> bool {
        match self {
            Self::Manifest(_) | Self::Contract { .. } | Self::Load { .. } => true,
            // `threads` is a caller's option, not a property of the model.
            Self::Unsupported { field, .. } => *field != "threads",
            _ => false,
        }
    }

    pub(crate) fn run(graph: &'static str, e: impl std::fmt::Display) -> Self {
        Self::Run {
            graph,
            message: format!("{e:#}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_errors_are_told_from_input_errors() {
        let manifest = PerceptionError::Manifest(ManifestError::Missing { dir: "m".into() });
        assert!(manifest.is_model_error());
        let scale = PerceptionError::Unsupported {
            field: "scale",
            value: "2".into(),
            reason: "",
        };
        assert!(scale.is_model_error());
        let threads = PerceptionError::Unsupported {
            field: "threads",
            value: "0".into(),
            reason: "",
        };
        assert!(!threads.is_model_error());
        let image = PerceptionError::TooLarge {
            name: "f.png".into(),
            width_px: 1,
            height_px: 1,
            max_side_px: 1,
            max_pixels: 1,
        };
        assert!(!image.is_model_error());
    }
}
