//! One V4L2 capture device: format negotiation, mmap streaming (the `v4l`
//! crate), the newest-frame policy and the exposure timestamp.

use crate::config::{CamerasConfig, PixelFormat};
use crate::convert::{self, ConvertError};
use crate::error::CameraError;
use image::RgbImage;
use std::mem::ManuallyDrop;
use std::sync::Arc;
use std::time::Duration;
use v4l::buffer::{Flags, Metadata, Type};
use v4l::capability::Flags as Caps;
use v4l::device::Handle;
use v4l::io::mmap::Stream;
use v4l::io::traits::{CaptureStream, Stream as _};
use v4l::video::Capture as _;
use v4l::{Device, Format, FourCC};

/// Queued buffers skipped at most per grab (more than any buffer count the
/// config allows, so a full queue is always drained).
const MAX_DRAIN: u32 = 64;

/// One grabbed frame's metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Grab {
    /// Exposure time (the kernel buffer timestamp), CLOCK_MONOTONIC ns.
    pub ts_ns: u64,
    /// The driver's frame sequence number.
    pub sequence: u32,
    /// Stale buffers dropped unprocessed to reach this, the newest.
    pub dropped: u32,
}

/// An open, configured capture device; streaming starts at the first grab.
pub struct Capture {
    camera: &'static str,
    device: String,
    handle: Arc<Handle>,
    stream: ManuallyDrop<Stream<'static>>,
    format: PixelFormat,
    width_px: u32,
    height_px: u32,
    stride: u32,
    timeout_ms: u32,
}

/// The timestamp type a buffer's flags name.
pub fn timestamp_kind(flags: u32) -> &'static str {
    match flags & Flags::TIMESTAMP_MASK.bits() {
        f if f == Flags::TIMESTAMP_MONOTONIC.bits() => "monotonic",
        f if f == Flags::TIMESTAMP_COPY.bits() => "copied from the output side",
        _ => "of unknown clock",
    }
}

/// A buffer timestamp in ns, when its flags say CLOCK_MONOTONIC.
pub fn monotonic_ns(flags: u32, sec: i64, usec: i64) -> Option<u64> {
    if flags & Flags::TIMESTAMP_MASK.bits() != Flags::TIMESTAMP_MONOTONIC.bits() {
        return None;
    }
    let ns = (sec as i128) * 1_000_000_000 + (usec as i128) * 1000;
    u64::try_from(ns).ok()
}

fn is_gone(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENODEV) | Some(libc::EIO) | Some(libc::ENXIO) | Some(libc::EPIPE)
    )
}

impl Capture {
    /// Opens `device` for camera `camera`, asks for `cfg`'s format, size
    /// and rate, and maps `cfg.buffers` buffers.
    pub fn open(
        camera: &'static str,
        device: &str,
        cfg: &CamerasConfig,
    ) -> Result<Self, CameraError> {
        let path = CamerasConfig::device_path(device);
        let device_s = path.display().to_string();
        let io = |what: &'static str| {
            let d = device_s.clone();
            move |source| CameraError::Io {
                camera,
                device: d,
                what,
                source,
            }
        };
        let refused = |message: String| CameraError::Refused {
            camera,
            device: device_s.clone(),
            message,
        };
        let dev = Device::with_path(&path).map_err(|source| CameraError::Missing {
            camera,
            device: device_s.clone(),
            source,
        })?;
        let caps = dev.query_caps().map_err(io("VIDIOC_QUERYCAP"))?;
        if !caps
            .capabilities
            .contains(Caps::VIDEO_CAPTURE | Caps::STREAMING)
        {
            return Err(refused(format!(
                "{} ({}) is not a single-planar streaming capture device (cameras.{camera})",
                caps.card, caps.driver
            )));
        }
        let fourcc = FourCC::new(&cfg.format.fourcc());
        let want = Format::new(cfg.width_px, cfg.height_px, fourcc);
        let got = dev.set_format(&want).map_err(io("VIDIOC_S_FMT"))?;
        if got.fourcc != fourcc {
            return Err(refused(format!(
                "does not offer {} (cameras.format = \"{}\"); it chose {}",
                fourcc,
                cfg.format.name(),
                got.fourcc
            )));
        }
        if got.width < crate::config::MIN_SIDE_PX || got.height < crate::config::MIN_SIDE_PX {
            return Err(refused(format!(
                "chose {}x{} px for cameras.width_px x height_px = {}x{}",
                got.width, got.height, cfg.width_px, cfg.height_px
            )));
        }
        // A driver without frame-rate control keeps its own rate; the
        // timestamps and `cameras.timeout_ms` still hold it to account.
        let _ = dev.set_params(&v4l::video::capture::Parameters::with_fps(cfg.rate_hz));
        let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, cfg.buffers)
            .map_err(io("VIDIOC_REQBUFS / mmap"))?;
        stream.set_timeout(Duration::from_millis(cfg.timeout_ms as u64));
        Ok(Self {
            camera,
            device: device_s,
            handle: dev.handle(),
            stream: ManuallyDrop::new(stream),
            format: cfg.format,
            width_px: got.width,
            height_px: got.height,
            stride: got.stride,
            timeout_ms: cfg.timeout_ms,
        })
    }

    /// The negotiated size, px.
    pub fn size_px(&self) -> (u32, u32) {
        (self.width_px, self.height_px)
    }

    /// The device path.
    pub fn device(&self) -> &str {
        &self.device
    }

    /// Waits at most `cameras.timeout_ms` for a frame, then drops every
    /// older queued one unprocessed and converts the newest into `out`
    /// (resized to the negotiated size when it is not).
    pub fn grab(&mut self, out: &mut RgbImage) -> Result<Grab, CameraError> {
        if out.dimensions() != (self.width_px, self.height_px) {
            *out = RgbImage::new(self.width_px, self.height_px);
        }
        let (camera, device) = (self.camera, &self.device);
        let mut dropped = 0u32;
        loop {
            let (data, meta) = match CaptureStream::next(&mut *self.stream) {
                Ok(x) => x,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    return Err(CameraError::Stalled {
                        camera,
                        device: device.clone(),
                        timeout_ms: self.timeout_ms,
                    })
                }
                Err(source) if is_gone(&source) => {
                    return Err(CameraError::Gone {
                        camera,
                        device: device.clone(),
                        source,
                    })
                }
                Err(source) => {
                    return Err(CameraError::Io {
                        camera,
                        device: device.clone(),
                        what: "VIDIOC_QBUF / VIDIOC_DQBUF",
                        source,
                    })
                }
            };
            let meta: Metadata = *meta;
            let newer_queued = self.handle.poll(libc::POLLIN, 0).unwrap_or(0) > 0;
            let corrupt = meta.flags.contains(Flags::ERROR);
            if (newer_queued || corrupt) && dropped < MAX_DRAIN {
                dropped += 1;
                continue;
            }
            let flags = meta.flags.bits();
            let ts_ns = monotonic_ns(flags, meta.timestamp.sec, meta.timestamp.usec).ok_or(
                CameraError::Clock {
                    camera,
                    device: device.clone(),
                    found: timestamp_kind(flags),
                },
            )?;
            let used = (meta.bytesused as usize).min(data.len());
            let data = if used == 0 { data } else { &data[..used] };
            if let Some(n) = convert::frame_bytes(self.format, self.stride, self.height_px) {
                if used != 0 && used < n {
                    return Err(CameraError::FormatChanged {
                        camera,
                        device: device.clone(),
                        message: format!(
                            "{used} bytes in a buffer, the negotiated {}x{} {} frame has {n}",
                            self.width_px,
                            self.height_px,
                            self.format.name()
                        ),
                    });
                }
            }
            convert::to_rgb(self.format, data, self.stride, out).map_err(|e| match e {
                ConvertError::Size(message) => CameraError::FormatChanged {
                    camera,
                    device: device.clone(),
                    message,
                },
                ConvertError::Decode(message) => CameraError::Decode {
                    camera,
                    device: device.clone(),
                    message,
                },
            })?;
            return Ok(Grab {
                ts_ns,
                sequence: meta.sequence,
                dropped,
            });
        }
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        // `v4l`'s stream panics in its drop when VIDIOC_STREAMOFF fails for
        // any reason but ENODEV; stop it here first and leak the mapping of a
        // device that refuses (rare, bounded by the reopen rate) rather than
        // panic on the perception thread. STREAMOFF on a stopped stream is a
        // no-op, so the stream's own drop then succeeds.
        match self.stream.stop() {
            Ok(()) => {}
            Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {}
            Err(_) => return,
        }
        // SAFETY: dropped once, here; the field is not used afterwards.
        unsafe { ManuallyDrop::drop(&mut self.stream) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_monotonic_timestamps_are_taken() {
        let mono = Flags::TIMESTAMP_MONOTONIC.bits() | Flags::DONE.bits();
        assert_eq!(monotonic_ns(mono, 12, 345_678), Some(12_345_678_000));
        assert_eq!(monotonic_ns(Flags::TIMESTAMP_COPY.bits(), 12, 0), None);
        assert_eq!(monotonic_ns(0, 12, 0), None);
        assert_eq!(monotonic_ns(mono, -1, 0), None);
        assert_eq!(
            timestamp_kind(Flags::TIMESTAMP_COPY.bits()),
            "copied from the output side"
        );
        assert_eq!(timestamp_kind(0), "of unknown clock");
        assert_eq!(timestamp_kind(mono), "monotonic");
    }

    #[test]
    fn a_missing_device_names_camera_and_key() {
        let cfg = CamerasConfig::default();
        let e = Capture::open("left", "/nonexistent/video9", &cfg)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("camera left (/nonexistent/video9, cameras.left)"),
            "{e}"
        );
        assert!(e.contains("cannot open"), "{e}");
    }
}
