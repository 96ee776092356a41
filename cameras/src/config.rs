//! `[cameras]`: the three capture devices and the limits of a frame set.

use crate::error::CameraError;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Where `by-path` names (a device given without a leading `/`) are looked up.
pub const BY_PATH_DIR: &str = "/dev/v4l/by-path";
/// Largest capture side accepted, px.
pub const MAX_SIDE_PX: u32 = 8192;
/// Smallest capture side accepted, px.
pub const MIN_SIDE_PX: u32 = 16;

/// The pixel format asked of every camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    /// Packed 8-bit RGB (`RGB3`).
    Rgb24,
    /// Packed 4:2:2 YUV, Y0 U Y1 V (`YUYV`), BT.601 limited range.
    Yuyv,
    /// Motion JPEG (`MJPG`), one JPEG per buffer.
    Mjpeg,
}

impl PixelFormat {
    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            Self::Rgb24 => *b"RGB3",
            Self::Yuyv => *b"YUYV",
            Self::Mjpeg => *b"MJPG",
        }
    }

    /// The format of a four-character code, if supported.
    pub fn from_fourcc(code: [u8; 4]) -> Option<Self> {
        [Self::Rgb24, Self::Yuyv, Self::Mjpeg]
            .into_iter()
            .find(|f| f.fourcc() == code)
    }

    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rgb24 => "rgb24",
            Self::Yuyv => "yuyv",
            Self::Mjpeg => "mjpeg",
        }
    }
}

/// `[cameras]` of `neat.toml`, used when `perception.source = "v4l2"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CamerasConfig {
    /// Front camera (yaw 0): a device path, or a name under `/dev/v4l/by-path`.
    pub front: String,
    /// Left camera (yaw -60 deg).
    pub left: String,
    /// Right camera (yaw +60 deg).
    pub right: String,
    /// Pixel format asked of all three.
    pub format: PixelFormat,
    /// Capture width asked, px (the driver may choose the nearest it has;
    /// any size is brought to the network's 400x300).
    pub width_px: u32,
    /// Capture height asked, px.
    pub height_px: u32,
    /// Frame rate asked, Hz.
    pub rate_hz: u32,
    /// Largest spread of the three exposure times in a frame set, ms.
    pub max_skew_ms: f64,
    /// A camera with no frame for this long is stalled, ms.
    pub timeout_ms: u32,
    /// Good frame sets in a row before a set with a fault is used again.
    pub ok_to_recover: u32,
    /// mmap buffers per camera.
    pub buffers: u32,
}

impl Default for CamerasConfig {
    fn default() -> Self {
        Self {
            front: "/dev/video0".into(),
            left: "/dev/video2".into(),
            right: "/dev/video4".into(),
            format: PixelFormat::Yuyv,
            width_px: 640,
            height_px: 480,
            rate_hz: 20,
            max_skew_ms: 20.0,
            timeout_ms: 500,
            ok_to_recover: 10,
            buffers: 4,
        }
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &'static str) -> CameraError {
    CameraError::Config {
        field: format!("cameras.{field}"),
        value: value.to_string(),
        reason,
    }
}

/// The camera names, in frame order.
pub const CAMERAS: [&str; 3] = ["front", "left", "right"];

impl CamerasConfig {
    /// The configured device strings, front, left, right.
    pub fn devices(&self) -> [&str; 3] {
        [&self.front, &self.left, &self.right]
    }

    /// The device node of a configured string: a path as given, a bare
    /// name under [`BY_PATH_DIR`].
    pub fn device_path(device: &str) -> PathBuf {
        if device.starts_with('/') || device.starts_with('.') {
            PathBuf::from(device)
        } else {
            PathBuf::from(BY_PATH_DIR).join(device)
        }
    }

    /// Checks every key; the error names it and its accepted range.
    pub fn validate(&self) -> Result<(), CameraError> {
        let devs = self.devices();
        for (i, (name, dev)) in CAMERAS.iter().zip(devs).enumerate() {
            if dev.is_empty() {
                return Err(invalid(name, "\"\"", "must name a device node"));
            }
            if dev.len() > 4096 || dev.contains('\0') {
                return Err(invalid(
                    name,
                    format!("{dev:?}"),
                    "must be a path of at most 4096 bytes without NUL",
                ));
            }
            if devs[..i].contains(&dev) {
                return Err(invalid(
                    name,
                    format!("{dev:?}"),
                    "names the same device as another camera",
                ));
            }
        }
        for (field, v) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            if !(MIN_SIDE_PX..=MAX_SIDE_PX).contains(&v) {
                return Err(invalid(
                    field,
                    v,
                    "must be in 16..=8192 px (MIN_SIDE_PX, MAX_SIDE_PX)",
                ));
            }
        }
        if !(1..=240).contains(&self.rate_hz) {
            return Err(invalid("rate_hz", self.rate_hz, "must be in 1..=240 Hz"));
        }
        if !(self.max_skew_ms.is_finite() && self.max_skew_ms > 0.0 && self.max_skew_ms <= 1000.0) {
            return Err(invalid(
                "max_skew_ms",
                self.max_skew_ms,
                "must be in (0, 1000] ms",
            ));
        }
        if !(10..=60_000).contains(&self.timeout_ms) {
            return Err(invalid(
                "timeout_ms",
                self.timeout_ms,
                "must be in 10..=60000 ms",
            ));
        }
        if !(1..=10_000).contains(&self.ok_to_recover) {
            return Err(invalid(
                "ok_to_recover",
                self.ok_to_recover,
                "must be in 1..=10000 frame sets",
            ));
        }
        if !(2..=32).contains(&self.buffers) {
            return Err(invalid("buffers", self.buffers, "must be in 2..=32"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_toml_round_trips() {
        let c = CamerasConfig::default();
        c.validate().unwrap();
        let text = toml::to_string(&c).unwrap();
        assert_eq!(toml::from_str::<CamerasConfig>(&text).unwrap(), c);
        let f: CamerasConfig = toml::from_str("format = \"mjpeg\"").unwrap();
        assert_eq!(f.format, PixelFormat::Mjpeg);
        assert!(toml::from_str::<CamerasConfig>("format = \"nv12\"").is_err());
        assert!(toml::from_str::<CamerasConfig>("exposure = 1").is_err());
    }

    #[test]
    fn errors_name_the_key() {
        let bad = |f: fn(&mut CamerasConfig), key: &str| {
            let mut c = CamerasConfig::default();
            f(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(&format!("`cameras.{key}`")), "{e}");
        };
        bad(|c| c.left = String::new(), "left");
        bad(|c| c.right = c.front.clone(), "right");
        bad(|c| c.width_px = 0, "width_px");
        bad(|c| c.height_px = 100_000, "height_px");
        bad(|c| c.rate_hz = 0, "rate_hz");
        bad(|c| c.max_skew_ms = f64::NAN, "max_skew_ms");
        bad(|c| c.max_skew_ms = 0.0, "max_skew_ms");
        bad(|c| c.timeout_ms = 1, "timeout_ms");
        bad(|c| c.ok_to_recover = 0, "ok_to_recover");
        bad(|c| c.buffers = 1, "buffers");
    }

    #[test]
    fn by_path_names_and_fourcc() {
        assert_eq!(
            CamerasConfig::device_path("pci-0000:00:14.0-usb-0:1:1.0-video-index0"),
            PathBuf::from("/dev/v4l/by-path/pci-0000:00:14.0-usb-0:1:1.0-video-index0")
        );
        assert_eq!(
            CamerasConfig::device_path("/dev/video3"),
            PathBuf::from("/dev/video3")
        );
        for f in [PixelFormat::Rgb24, PixelFormat::Yuyv, PixelFormat::Mjpeg] {
            assert_eq!(PixelFormat::from_fourcc(f.fourcc()), Some(f));
        }
        assert_eq!(PixelFormat::from_fourcc(*b"NV12"), None);
    }
}
