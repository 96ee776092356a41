//! The exporter's error type.

/// Everything that can make an export fail. Every variant names the file,
/// key or setting at fault so that the user can fix the input.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file concerned.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A checkpoint or safetensors file is corrupt or not in the expected format.
    #[error("{path}: cannot read weights: {message}")]
    Unreadable {
        /// The weights file.
        path: String,
        /// What the reader reported.
        message: String,
    },
    /// A parameter the network needs is absent.
    #[error("{source_file}: missing key `{key}` (expected shape {expected:?})")]
    MissingKey {
        /// The weights file (or `seed`).
        source_file: String,
        /// Official state_dict key.
        key: String,
        /// Shape the configuration implies.
        expected: Vec<usize>,
    },
    /// A parameter has a shape the configuration does not allow.
    #[error("{source_file}: key `{key}` has shape {found:?}, expected {expected:?}")]
    Shape {
        /// The weights file.
        source_file: String,
        /// Official state_dict key.
        key: String,
        /// Shape the configuration implies.
        expected: Vec<usize>,
        /// Shape found in the file.
        found: Vec<usize>,
    },
    /// A parameter is not float32.
    #[error("{source_file}: key `{key}` has dtype {found}, expected f32 (shape {shape:?})")]
    Dtype {
        /// The weights file.
        source_file: String,
        /// Official state_dict key.
        key: String,
        /// Element type found.
        found: String,
        /// Shape of the offending tensor.
        shape: Vec<usize>,
    },
    /// A parameter holds NaN or an infinity.
    #[error("{source_file}: key `{key}` holds a non-finite value at index {index}")]
    NonFinite {
        /// The weights file.
        source_file: String,
        /// Official state_dict key.
        key: String,
        /// First offending flat index.
        index: usize,
    },
    /// The file holds a key the configuration does not know (e.g. a checkpoint
    /// trained with another `n_layer`).
    #[error("{source_file}: unexpected key `{key}` (shape {shape:?}); wrong config for this checkpoint?")]
    UnexpectedKey {
        /// The weights file.
        source_file: String,
        /// The unknown key.
        key: String,
        /// Its shape.
        shape: Vec<usize>,
    },
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] neat_models::ConfigError),
    /// The configuration is valid but this exporter cannot build it.
    #[error("unsupported configuration: {0}")]
    Unsupported(String),
    /// Writing or hashing the manifest failed.
    #[error(transparent)]
    Manifest(#[from] neat_models::ManifestError),
    /// The output path cannot be used.
    #[error("output {path}: {reason}")]
    Output {
        /// The output directory.
        path: String,
        /// Why it is refused.
        reason: String,
    },
    /// An exported graph does not load or optimise in tract.
    #[error("graph {graph} fails in tract: {message}")]
    Tract {
        /// Graph file name.
        graph: String,
        /// tract's error chain.
        message: String,
    },
    /// A reduced-precision export misses its accuracy contract against fp32;
    /// nothing was written.
    #[error(
        "{precision} export refused, accuracy contract missed: {violations} (measured {figures})"
    )]
    AccuracyContract {
        /// The precision asked for.
        precision: &'static str,
        /// The figures measured against fp32.
        figures: String,
        /// Each bound missed.
        violations: String,
    },
    /// Measuring a reduced-precision export against fp32 failed.
    #[error("measuring the {precision} export against fp32: {message}")]
    Evaluation {
        /// The precision asked for.
        precision: &'static str,
        /// What failed.
        message: String,
    },
}

impl ExportError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.display().to_string(),
            source,
        }
    }
}
