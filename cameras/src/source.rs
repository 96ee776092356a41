//! The three cameras as one [`FrameSource`]: synchronised frame sets with
//! their exposure time, per-camera faults, reopening, and recovery.

use crate::capture::{Capture, Grab};
use crate::config::{CamerasConfig, CAMERAS};
use crate::convert::{fit_cover, NET_HEIGHT_PX, NET_WIDTH_PX};
use crate::error::CameraError;
use crate::health::{CamFaults, Health, SharedStatus};
use image::RgbImage;
use neat_perception::{CameraFrame, FrameSource, PerceptionError};
use std::sync::Arc;

/// Extra grabs of the lagging camera(s) before a set counts as skewed.
const SKEW_RETRIES: u32 = 2;

/// Newest minus oldest of three timestamps, and the index of the one
/// farthest from the median.
pub fn skew(ts_ns: [u64; 3]) -> (u64, usize) {
    let lo = *ts_ns.iter().min().unwrap_or(&0);
    let hi = *ts_ns.iter().max().unwrap_or(&0);
    let mut sorted = ts_ns;
    sorted.sort_unstable();
    let median = sorted[1];
    let far = (0..3)
        .max_by_key(|&i| ts_ns[i].abs_diff(median))
        .unwrap_or(0);
    (hi - lo, far)
}

/// One synchronised frame set (sensor-size images stay in the source).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSet {
    /// Exposure times of front, left, right, CLOCK_MONOTONIC ns.
    pub ts_ns: [u64; 3],
    /// Newest minus oldest, ns.
    pub skew_ns: u64,
    /// Stale buffers dropped to reach these frames, per camera.
    pub dropped: [u32; 3],
}

struct Slot {
    device: String,
    capture: Option<Capture>,
    sensor: RgbImage,
    last: Option<Grab>,
}

/// Front, left and right V4L2 cameras.
pub struct V4l2Source {
    cfg: CamerasConfig,
    slots: [Slot; 3],
    health: Health,
    status: Arc<SharedStatus>,
    last_open_try_ns: u64,
    sets: u64,
}

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl V4l2Source {
    /// Opens the three cameras of a validated config. With `require_all`,
    /// a camera that cannot be opened is an error (the `cameras` commands);
    /// without, it is a counted `missing` fault and reopened while running
    /// (the runtime, which then stays in safe stop until it is back).
    pub fn open(cfg: &CamerasConfig, require_all: bool) -> Result<Self, CameraError> {
        cfg.validate()?;
        let mut health = Health::new(cfg.ok_to_recover);
        let mut slots = cfg.devices().map(|d| Slot {
            device: d.to_string(),
            capture: None,
            sensor: RgbImage::new(1, 1),
            last: None,
        });
        for (i, slot) in slots.iter_mut().enumerate() {
            match Capture::open(CAMERAS[i], &slot.device, cfg) {
                Ok(c) => slot.capture = Some(c),
                Err(e) if require_all => return Err(e),
                Err(CameraError::Missing { .. }) => health.fault(i, CamFaults::MISSING),
                Err(e) => return Err(e),
            }
        }
        let status = Arc::new(SharedStatus::default());
        status.set_faults(health.faults());
        Ok(Self {
            cfg: cfg.clone(),
            slots,
            health,
            status,
            last_open_try_ns: now_ns(),
            sets: 0,
        })
    }

    /// The status shared with the control task and `monitor`.
    pub fn status(&self) -> Arc<SharedStatus> {
        self.status.clone()
    }

    /// The faults and counts.
    pub fn health(&self) -> &Health {
        &self.health
    }

    /// The last sensor-size image of each camera.
    pub fn sensor_images(&self) -> [&RgbImage; 3] {
        [
            &self.slots[0].sensor,
            &self.slots[1].sensor,
            &self.slots[2].sensor,
        ]
    }

    /// Negotiated sizes (`None` for a camera not open).
    pub fn sizes_px(&self) -> [Option<(u32, u32)>; 3] {
        [0, 1, 2].map(|i| self.slots[i].capture.as_ref().map(Capture::size_px))
    }

    fn reopen(&mut self) {
        let now = now_ns();
        if now.saturating_sub(self.last_open_try_ns) < self.cfg.timeout_ms as u64 * 1_000_000 {
            return;
        }
        self.last_open_try_ns = now;
        for (i, slot) in self.slots.iter_mut().enumerate() {
            if slot.capture.is_none() {
                if let Ok(c) = Capture::open(CAMERAS[i], &slot.device, &self.cfg) {
                    slot.capture = Some(c);
                    self.health.clear(i, CamFaults::MISSING | CamFaults::GONE);
                }
            }
        }
    }

    fn grab_one(&mut self, i: usize) -> Result<Grab, CameraError> {
        let slot = &mut self.slots[i];
        let Some(cap) = slot.capture.as_mut() else {
            return Err(CameraError::Missing {
                camera: CAMERAS[i],
                device: slot.device.clone(),
                source: std::io::Error::from_raw_os_error(libc::ENODEV),
            });
        };
        match cap.grab(&mut slot.sensor) {
            Ok(g) => {
                slot.last = Some(g);
                self.status.add_dropped(g.dropped as u64);
                Ok(g)
            }
            Err(e) => {
                let kind = match &e {
                    CameraError::Stalled { .. } => CamFaults::STALLED,
                    CameraError::FormatChanged { .. } | CameraError::Decode { .. } => {
                        CamFaults::FORMAT
                    }
                    _ => CamFaults::GONE,
                };
                // The stream's state after a failed dequeue is unknown (a
                // timed-out wait leaves a buffer queued twice over): the
                // device is closed and reopened, whatever the fault.
                slot.capture = None;
                self.health.fault(i, kind);
                Err(e)
            }
        }
    }

    /// Takes one frame set whose exposure times lie within
    /// `cameras.max_skew_ms`: the newest frame of each camera, the oldest
    /// re-grabbed up to [`SKEW_RETRIES`] times while the set is too wide.
    pub fn grab_set(&mut self) -> Result<FrameSet, CameraError> {
        let r = self.grab_set_inner();
        self.status.set_faults(self.health.faults());
        r
    }

    fn grab_set_inner(&mut self) -> Result<FrameSet, CameraError> {
        self.reopen();
        let mut ts = [0u64; 3];
        let mut dropped = [0u32; 3];
        for i in 0..3 {
            let g = self.grab_one(i)?;
            ts[i] = g.ts_ns;
            dropped[i] = g.dropped;
        }
        let max_skew_ns = (self.cfg.max_skew_ms * 1e6) as u64;
        let mut tries = 0;
        let (mut skew_ns, mut far) = skew(ts);
        while skew_ns > max_skew_ns && tries < SKEW_RETRIES {
            // The oldest frame is the one a newer exposure can bring closer.
            let oldest = (0..3).min_by_key(|&i| ts[i]).unwrap_or(0);
            let g = self.grab_one(oldest)?;
            ts[oldest] = g.ts_ns;
            dropped[oldest] += g.dropped;
            (skew_ns, far) = skew(ts);
            tries += 1;
        }
        self.status.set_skew_ns(skew_ns);
        if skew_ns > max_skew_ns {
            self.health.fault(far, CamFaults::SKEW);
            return Err(CameraError::Skew {
                camera: CAMERAS[far],
                skew_ms: skew_ns as f64 / 1e6,
                max_skew_ms: self.cfg.max_skew_ms,
            });
        }
        if !self.health.good_set() {
            let (good, needed) = self.health.recovery();
            return Err(CameraError::Recovering { good, needed });
        }
        self.sets += 1;
        self.status.add_set();
        Ok(FrameSet {
            ts_ns: ts,
            skew_ns,
            dropped,
        })
    }
}

impl FrameSource for V4l2Source {
    fn next_frame(&mut self, frame: &mut CameraFrame) -> Result<bool, PerceptionError> {
        let set = self.grab_set()?;
        for (img, slot) in [&mut frame.front, &mut frame.left, &mut frame.right]
            .into_iter()
            .zip(self.slots.iter())
        {
            if img.dimensions() != (NET_WIDTH_PX, NET_HEIGHT_PX) {
                *img = RgbImage::new(NET_WIDTH_PX, NET_HEIGHT_PX);
            }
            fit_cover(&slot.sensor, img);
        }
        frame.index = self.sets;
        // Perception age runs from the oldest exposure of the set.
        frame.capture_ns = set.ts_ns.iter().min().copied();
        Ok(true)
    }

    fn remaining(&self) -> Option<usize> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skew_and_the_camera_farthest_out() {
        assert_eq!(skew([100, 100, 100]).0, 0);
        assert_eq!(skew([100, 130, 105]), (30, 1));
        assert_eq!(skew([50, 100, 101]), (51, 0));
    }

    #[test]
    fn three_missing_devices_are_faults_not_errors_at_run_time() {
        let cfg = CamerasConfig {
            front: "/nonexistent/a".into(),
            left: "/nonexistent/b".into(),
            right: "/nonexistent/c".into(),
            ..Default::default()
        };
        assert!(matches!(
            V4l2Source::open(&cfg, true),
            Err(CameraError::Missing {
                camera: "front",
                ..
            })
        ));
        let mut s = V4l2Source::open(&cfg, false).unwrap();
        assert!(s
            .health()
            .faults()
            .iter()
            .all(|f| f.contains(CamFaults::MISSING)));
        let snap = s.status().snapshot();
        assert!(snap.faults[2].contains(CamFaults::MISSING | CamFaults::RECOVERING));
        let mut frame = CameraFrame::blank(400, 300);
        let e = s.next_frame(&mut frame).unwrap_err().to_string();
        assert!(e.contains("camera front (/nonexistent/a"), "{e}");
        assert_eq!(frame.capture_ns, None);
    }
}
