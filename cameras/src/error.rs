//! Errors of the camera crate; each names the camera, its device and, for a
//! configuration error, the key.

/// Everything that can go wrong between a V4L2 device and a frame set.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A `[cameras]` key holds an unusable value.
    #[error("config field `{field}` = {value}: {reason}")]
    Config {
        /// Dotted key, e.g. `cameras.max_skew_ms`.
        field: String,
        /// The value found.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The device node does not exist or cannot be opened.
    #[error("camera {camera} ({device}, cameras.{camera}): cannot open: {source}")]
    Missing {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The device refuses what `[cameras]` asks of it.
    #[error("camera {camera} ({device}): {message}")]
    Refused {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// What was refused, naming the key.
        message: String,
    },
    /// An ioctl failed.
    #[error("camera {camera} ({device}): {what}: {source}")]
    Io {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// The operation.
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// No frame arrived within `cameras.timeout_ms`.
    #[error("camera {camera} ({device}): no frame for {timeout_ms} ms (cameras.timeout_ms)")]
    Stalled {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// The timeout.
        timeout_ms: u32,
    },
    /// The device disappeared while streaming (unplugged, driver unloaded).
    #[error("camera {camera} ({device}): device gone: {source}")]
    Gone {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// The cause (ENODEV, EIO, ...).
        source: std::io::Error,
    },
    /// A frame no longer matches the negotiated format.
    #[error("camera {camera} ({device}): format changed: {message}")]
    FormatChanged {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// What no longer matches.
        message: String,
    },
    /// A buffer's timestamp is not from CLOCK_MONOTONIC.
    #[error("camera {camera} ({device}): buffer timestamps are {found}, not CLOCK_MONOTONIC: exposure times cannot be compared with the control clock")]
    Clock {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// The timestamp type the buffer flags name.
        found: &'static str,
    },
    /// A compressed frame could not be decoded.
    #[error("camera {camera} ({device}): cannot decode frame: {message}")]
    Decode {
        /// `front`, `left` or `right`.
        camera: &'static str,
        /// The device path.
        device: String,
        /// The decoder's message.
        message: String,
    },
    /// The newest frames of the three cameras lie too far apart.
    #[error("camera set: exposure times {skew_ms:.1} ms apart ({camera} farthest), above cameras.max_skew_ms = {max_skew_ms} ms")]
    Skew {
        /// The camera farthest from the others.
        camera: &'static str,
        /// Newest minus oldest exposure time, ms.
        skew_ms: f64,
        /// The limit.
        max_skew_ms: f64,
    },
    /// The set had a fault and has not yet delivered `cameras.ok_to_recover`
    /// good frame sets in a row.
    #[error("camera set recovering: {good} of {needed} good frame sets (cameras.ok_to_recover)")]
    Recovering {
        /// Good sets since the last fault.
        good: u32,
        /// Sets needed.
        needed: u32,
    },
}

impl CameraError {
    /// The camera the error is about (`set` for set-level errors).
    pub fn camera(&self) -> &'static str {
        match self {
            Self::Missing { camera, .. }
            | Self::Refused { camera, .. }
            | Self::Io { camera, .. }
            | Self::Stalled { camera, .. }
            | Self::Gone { camera, .. }
            | Self::FormatChanged { camera, .. }
            | Self::Clock { camera, .. }
            | Self::Decode { camera, .. }
            | Self::Skew { camera, .. } => camera,
            Self::Config { .. } => "config",
            Self::Recovering { .. } => "set",
        }
    }
}

#[cfg(feature = "v4l2")]
impl From<CameraError> for neat_perception::PerceptionError {
    fn from(e: CameraError) -> Self {
        neat_perception::PerceptionError::Camera {
            camera: e.camera().to_string(),
            message: e.to_string(),
        }
    }
}
