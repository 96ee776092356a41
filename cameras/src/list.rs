//! What the V4L2 devices of this machine offer: capture nodes, their
//! formats, sizes and frame rates (`neat-rt cameras list`).

use serde::Serialize;
use v4l::capability::Flags as Caps;
use v4l::framesize::FrameSizeEnum;
use v4l::video::Capture as _;
use v4l::Device;

/// One size of a format and its frame rates.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SizeInfo {
    /// Width, px (the minimum for a stepwise range).
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// A stepwise range up to this size (`None`: a discrete size).
    pub max_px: Option<(u32, u32)>,
    /// Discrete frame rates, Hz.
    pub rates_hz: Vec<f64>,
}

/// One pixel format of a device.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FormatInfo {
    /// Four-character code.
    pub fourcc: String,
    /// The driver's description.
    pub description: String,
    /// Whether `[cameras] format` can name it.
    pub supported: bool,
    /// Sizes.
    pub sizes: Vec<SizeInfo>,
}

/// One video device node.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeviceInfo {
    /// Device path.
    pub path: String,
    /// Card name.
    pub card: String,
    /// Driver.
    pub driver: String,
    /// Bus.
    pub bus: String,
    /// A single-planar streaming capture node (usable as a camera).
    pub capture: bool,
    /// An output node (a loop-back source in HIL).
    pub output: bool,
    /// Capture formats (empty for other nodes).
    pub formats: Vec<FormatInfo>,
    /// Why the node could not be queried, if it could not.
    pub error: Option<String>,
}

/// Every `/dev/video*` node, in index order.
pub fn list_devices() -> Vec<DeviceInfo> {
    let mut nodes = v4l::context::enum_devices();
    nodes.sort_by_key(|n| n.index());
    nodes
        .iter()
        .map(|n| describe(&n.path().display().to_string()))
        .collect()
}

/// Describes one device node.
pub fn describe(path: &str) -> DeviceInfo {
    let mut info = DeviceInfo {
        path: path.to_string(),
        card: String::new(),
        driver: String::new(),
        bus: String::new(),
        capture: false,
        output: false,
        formats: Vec::new(),
        error: None,
    };
    let dev = match Device::with_path(path) {
        Ok(d) => d,
        Err(e) => {
            info.error = Some(format!("cannot open: {e}"));
            return info;
        }
    };
    match dev.query_caps() {
        Ok(c) => {
            info.card = c.card;
            info.driver = c.driver;
            info.bus = c.bus;
            info.capture = c
                .capabilities
                .contains(Caps::VIDEO_CAPTURE | Caps::STREAMING);
            info.output = c.capabilities.contains(Caps::VIDEO_OUTPUT);
        }
        Err(e) => {
            info.error = Some(format!("VIDIOC_QUERYCAP: {e}"));
            return info;
        }
    }
    if !info.capture {
        return info;
    }
    let formats = match dev.enum_formats() {
        Ok(f) => f,
        Err(e) => {
            info.error = Some(format!("VIDIOC_ENUM_FMT: {e}"));
            return info;
        }
    };
    for f in formats {
        let mut sizes = Vec::new();
        for s in dev.enum_framesizes(f.fourcc).unwrap_or_default() {
            let (w, h, max_px) = match s.size {
                FrameSizeEnum::Discrete(d) => (d.width, d.height, None),
                FrameSizeEnum::Stepwise(r) => {
                    (r.min_width, r.min_height, Some((r.max_width, r.max_height)))
                }
            };
            let rates_hz = dev
                .enum_frameintervals(f.fourcc, w, h)
                .unwrap_or_default()
                .into_iter()
                .filter_map(|i| match i.interval {
                    v4l::frameinterval::FrameIntervalEnum::Discrete(fr) if fr.numerator > 0 => {
                        Some(fr.denominator as f64 / fr.numerator as f64)
                    }
                    _ => None,
                })
                .collect();
            sizes.push(SizeInfo {
                width_px: w,
                height_px: h,
                max_px,
                rates_hz,
            });
        }
        info.formats.push(FormatInfo {
            fourcc: f.fourcc.str().unwrap_or("????").to_string(),
            description: f.description,
            supported: crate::PixelFormat::from_fourcc(f.fourcc.repr).is_some(),
            sizes,
        });
    }
    info
}
