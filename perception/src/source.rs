//! Frame sources: where camera images, speed and target point come from.
//!
//! [`FrameSource`] is what the runtime pulls frames through. Two sources are
//! provided: [`DatasetSource`], a recorded drive in the official NEAT/TransFuser
//! layout, and [`SyntheticSource`], deterministic moving patterns for the demo and
//! benchmarks.

use crate::error::PerceptionError;
use crate::preprocess::load_rgb_into;
use image::RgbImage;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// One frame of sensor data: three RGB cameras, ego speed and route target.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// Frame number (file number for recorded drives).
    pub index: u64,
    /// Front camera (yaw 0).
    pub front: RgbImage,
    /// Left camera (yaw -60 deg).
    pub left: RgbImage,
    /// Right camera (yaw +60 deg).
    pub right: RgbImage,
    /// Ego speed, m/s.
    pub speed_mps: f32,
    /// Route target `[x, y]`, metres, NEAT ego convention (x right, forward negative y).
    pub target_point_m: [f32; 2],
    /// Exposure time of the frame (the oldest of the three cameras),
    /// CLOCK_MONOTONIC ns, where the source has a sensor clock (V4L2 buffer
    /// timestamps); `None` for recorded and synthetic frames, whose capture
    /// time is when they were read.
    pub capture_ns: Option<u64>,
}

impl CameraFrame {
    /// A black frame of the given camera size (buffers for a source to fill).
    pub fn blank(width_px: u32, height_px: u32) -> Self {
        Self {
            index: 0,
            front: RgbImage::new(width_px, height_px),
            left: RgbImage::new(width_px, height_px),
            right: RgbImage::new(width_px, height_px),
            speed_mps: 0.0,
            target_point_m: [0.0, 0.0],
            capture_ns: None,
        }
    }
}

/// A stream of frames. Implementations fill the caller's frame in place so that
/// image buffers are reused between frames.
pub trait FrameSource {
    /// Fills `frame` with the next frame; `Ok(false)` when the source is exhausted.
    fn next_frame(&mut self, frame: &mut CameraFrame) -> Result<bool, PerceptionError>;

    /// Frames left, when known.
    fn remaining(&self) -> Option<usize>;
}

/// The fields of one `measurements/NNNN.json` the runtime needs.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Measurement {
    /// Ego speed, m/s.
    pub speed: f64,
    /// Ego position x (CARLA world, metres, after the dataset's GPS conversion).
    pub x: f64,
    /// Ego position y.
    pub y: f64,
    /// Ego heading (compass), radians; NaN in some recordings.
    pub theta: f64,
    /// Route target point x (same frame as `x`).
    pub x_command: f64,
    /// Route target point y.
    pub y_command: f64,
}

impl Measurement {
    /// The target point in the NEAT ego frame, as the official dataset computes
    /// it: `R(pi/2 + theta)^T (command - ego)`, with a NaN heading taken as 0.
    pub fn target_point_m(&self) -> [f32; 2] {
        let theta = if self.theta.is_nan() { 0.0 } else { self.theta };
        let a = std::f64::consts::FRAC_PI_2 + theta;
        let (s, c) = a.sin_cos();
        let dx = self.x_command - self.x;
        let dy = self.y_command - self.y;
        // R = [[c, -s], [s, c]]; R^T d = [c dx + s dy, -s dx + c dy]
        [(c * dx + s * dy) as f32, (-s * dx + c * dy) as f32]
    }
}

/// A recorded drive (one route directory) in the official NEAT/TransFuser layout:
/// `rgb_front/` (or `rgb/`), `rgb_left/`, `rgb_right/` with `NNNN.png` and
/// `measurements/NNNN.json`, frames numbered by file.
#[derive(Debug, Clone)]
pub struct DatasetSource {
    front_dir: PathBuf,
    left_dir: PathBuf,
    right_dir: PathBuf,
    meas_dir: PathBuf,
    next: u64,
    end: u64,
}

fn dataset_err(path: &Path, message: impl Into<String>) -> PerceptionError {
    PerceptionError::Dataset {
        path: path.display().to_string(),
        message: message.into(),
    }
}

impl DatasetSource {
    /// Opens a route directory for file numbers `frames` (half-open).
    pub fn open(route: &Path, frames: std::ops::Range<u64>) -> Result<Self, PerceptionError> {
        if !route.is_dir() {
            return Err(dataset_err(route, "is not a directory"));
        }
        let front_dir = ["rgb_front", "rgb"]
            .iter()
            .map(|d| route.join(d))
            .find(|p| p.is_dir())
            .ok_or_else(|| dataset_err(route, "has neither rgb_front/ nor rgb/"))?;
        let sub = |name: &str| -> Result<PathBuf, PerceptionError> {
            let p = route.join(name);
            if p.is_dir() {
                Ok(p)
            } else {
                Err(dataset_err(route, format!("has no {name}/")))
            }
        };
        if frames.is_empty() {
            return Err(dataset_err(
                route,
                format!("empty frame range {}..{}", frames.start, frames.end),
            ));
        }
        Ok(Self {
            front_dir,
            left_dir: sub("rgb_left")?,
            right_dir: sub("rgb_right")?,
            meas_dir: sub("measurements")?,
            next: frames.start,
            end: frames.end,
        })
    }

    /// The frame numbers a recorded drive holds: from the lowest to the
    /// highest `measurements/NNNN.json` (half-open; a gap is a bad frame).
    pub fn recorded_frames(route: &Path) -> Result<std::ops::Range<u64>, PerceptionError> {
        let dir = route.join("measurements");
        let entries =
            std::fs::read_dir(&dir).map_err(|e| dataset_err(&dir, format!("cannot list: {e}")))?;
        let mut range: Option<(u64, u64)> = None;
        for entry in entries {
            let entry = entry.map_err(|e| dataset_err(&dir, format!("cannot list: {e}")))?;
            let name = entry.file_name();
            let Some(i) = name
                .to_str()
                .and_then(|n| n.strip_suffix(".json"))
                .and_then(|n| n.parse::<u64>().ok())
            else {
                continue;
            };
            range = Some(range.map_or((i, i), |(a, b)| (a.min(i), b.max(i))));
        }
        match range {
            Some((first, last)) => Ok(first..last.saturating_add(1)),
            None => Err(dataset_err(&dir, "holds no NNNN.json measurement")),
        }
    }

    /// Reads and validates `measurements/NNNN.json` of frame `index`.
    pub fn measurement(&self, index: u64) -> Result<Measurement, PerceptionError> {
        let path = self.meas_dir.join(format!("{index:04}.json"));
        let text = std::fs::read_to_string(&path)
            .map_err(|e| dataset_err(&path, format!("cannot read: {e}")))?;
        let m: Measurement = serde_json::from_str(&text)
            .map_err(|e| dataset_err(&path, format!("invalid measurement: {e}")))?;
        for (name, v) in [
            ("speed", m.speed),
            ("x", m.x),
            ("y", m.y),
            ("x_command", m.x_command),
            ("y_command", m.y_command),
        ] {
            if !v.is_finite() {
                return Err(dataset_err(
                    &path,
                    format!("field `{name}` = {v} is not finite"),
                ));
            }
        }
        // The plausibility limits of the bus and the CLI (`neat_models::limits`).
        neat_models::limits::check_speed_mps(m.speed)
            .and_then(|()| neat_models::limits::check_target_m(m.target_point_m().map(f64::from)))
            .map_err(|e| dataset_err(&path, format!("implausible measurement: {e}")))?;
        Ok(m)
    }
}

impl FrameSource for DatasetSource {
    fn next_frame(&mut self, frame: &mut CameraFrame) -> Result<bool, PerceptionError> {
        if self.next >= self.end {
            return Ok(false);
        }
        let i = self.next;
        // A bad frame is skipped, not retried: the caller counts the error.
        self.next += 1;
        let name = format!("{i:04}.png");
        let m = self.measurement(i)?;
        load_rgb_into(&self.front_dir.join(&name), &mut frame.front)?;
        load_rgb_into(&self.left_dir.join(&name), &mut frame.left)?;
        load_rgb_into(&self.right_dir.join(&name), &mut frame.right)?;
        frame.index = i;
        frame.speed_mps = m.speed as f32;
        frame.target_point_m = m.target_point_m();
        Ok(true)
    }

    fn remaining(&self) -> Option<usize> {
        Some(self.end.saturating_sub(self.next) as usize)
    }
}

/// Deterministic synthetic frames: textured patterns that drift from frame to
/// frame, a speed ramp and a target point swinging slowly left and right.
/// Filling a frame does not allocate once the buffers have the right size.
#[derive(Debug, Clone)]
pub struct SyntheticSource {
    width_px: u32,
    height_px: u32,
    next: u64,
    end: Option<u64>,
}

impl SyntheticSource {
    /// `frames` frames (None = endless) of `width_px` x `height_px` cameras.
    pub fn new(width_px: u32, height_px: u32, frames: Option<u64>) -> Self {
        Self {
            width_px,
            height_px,
            next: 0,
            end: frames,
        }
    }

    /// The first `n` frames of the sequence at `width_px` x `height_px`, as
    /// owned frames (test and tool inputs; allocates every frame).
    pub fn collect(width_px: u32, height_px: u32, n: u64) -> Vec<CameraFrame> {
        let mut src = Self::new(width_px, height_px, Some(n));
        let mut f = CameraFrame::blank(width_px, height_px);
        let mut out = Vec::with_capacity(n as usize);
        // A synthetic source never fails: it only draws into `f`.
        while let Ok(true) = src.next_frame(&mut f) {
            out.push(f.clone());
        }
        out
    }

    fn fill(img: &mut RgbImage, frame: u64, cam: u32) {
        let shift = (frame as u32).wrapping_mul(3);
        for (x, y, p) in img.enumerate_pixels_mut() {
            let u = x.wrapping_add(shift).wrapping_add(cam * 40);
            let v = y;
            // Road-like lower half, sky-like upper half, with a checker texture.
            let checker = (((u >> 4) ^ (v >> 4)) & 1) * 40;
            let r = (u.wrapping_mul(7) ^ v.wrapping_mul(3)) & 0x3f;
            p.0 = if v > 150 {
                [
                    (80 + checker + r) as u8,
                    (80 + checker) as u8,
                    (90 + r) as u8,
                ]
            } else {
                [
                    (60 + r) as u8,
                    (120 + (v >> 1)) as u8,
                    (200 + (r >> 1)) as u8,
                ]
            };
        }
    }
}

impl FrameSource for SyntheticSource {
    fn next_frame(&mut self, frame: &mut CameraFrame) -> Result<bool, PerceptionError> {
        if self.end.is_some_and(|e| self.next >= e) {
            return Ok(false);
        }
        let i = self.next;
        for img in [&mut frame.front, &mut frame.left, &mut frame.right] {
            if img.width() != self.width_px || img.height() != self.height_px {
                *img = RgbImage::new(self.width_px, self.height_px);
            }
        }
        Self::fill(&mut frame.front, i, 0);
        Self::fill(&mut frame.left, i, 1);
        Self::fill(&mut frame.right, i, 2);
        frame.index = i;
        // Speed ramps 0..8 m/s over 160 frames and repeats; target swings +-3 m.
        frame.speed_mps = (i % 160) as f32 * 0.05;
        let phase = (i % 200) as f32 / 200.0;
        let swing = if phase < 0.5 {
            phase * 4.0 - 1.0
        } else {
            3.0 - phase * 4.0
        };
        frame.target_point_m = [3.0 * swing, -12.0];
        self.next += 1;
        Ok(true)
    }

    fn remaining(&self) -> Option<usize> {
        self.end.map(|e| e.saturating_sub(self.next) as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_point_matches_official_rotation() {
        // Heading 0: R(pi/2)^T d = [dy, -dx].
        let m = Measurement {
            speed: 1.0,
            x: 10.0,
            y: 20.0,
            theta: 0.0,
            x_command: 12.0,
            y_command: 25.0,
        };
        let t = m.target_point_m();
        assert!(
            (t[0] - 5.0).abs() < 1e-5 && (t[1] + 2.0).abs() < 1e-5,
            "{t:?}"
        );
        // NaN heading is taken as 0, as in the official data loader.
        let n = Measurement {
            theta: f64::NAN,
            ..m
        };
        assert_eq!(n.target_point_m(), t);
        // Heading -pi/2: R(0) = I, target = d.
        let r = Measurement {
            theta: -std::f64::consts::FRAC_PI_2,
            ..m
        };
        let t = r.target_point_m();
        assert!(
            (t[0] - 2.0).abs() < 1e-5 && (t[1] - 5.0).abs() < 1e-5,
            "{t:?}"
        );
    }

    fn write_route(dir: &Path, front: &str, n: u64) {
        for d in [front, "rgb_left", "rgb_right", "measurements"] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
        }
        for i in 0..n {
            let img = RgbImage::from_pixel(300, 260, image::Rgb([i as u8, 2, 3]));
            for d in [front, "rgb_left", "rgb_right"] {
                img.save(dir.join(d).join(format!("{i:04}.png"))).unwrap();
            }
            let m = format!(
                r#"{{"x": 1.0, "y": 2.0, "theta": 0.0, "speed": {}, "x_command": 1.0, "y_command": 12.0, "steer": 0.0}}"#,
                i as f64 * 0.5
            );
            std::fs::write(dir.join("measurements").join(format!("{i:04}.json")), m).unwrap();
        }
    }

    /// A route of `n` frames (front camera folder `front`) in a new
    /// directory, opened for `files`, and a frame to read into.
    fn open_route(
        front: &str,
        n: u64,
        files: std::ops::Range<u64>,
    ) -> (tempfile::TempDir, DatasetSource, CameraFrame) {
        let dir = tempfile::tempdir().unwrap();
        write_route(dir.path(), front, n);
        let src = DatasetSource::open(dir.path(), files).unwrap();
        (dir, src, CameraFrame::blank(1, 1))
    }

    #[test]
    fn dataset_reads_frames_in_range() {
        let (_dir, mut src, mut f) = open_route("rgb", 4, 1..3);
        assert_eq!(src.remaining(), Some(2));
        assert!(src.next_frame(&mut f).unwrap());
        assert_eq!(f.index, 1);
        assert_eq!(f.front.get_pixel(0, 0)[0], 1);
        assert_eq!(f.speed_mps, 0.5);
        assert!((f.target_point_m[0] - 10.0).abs() < 1e-5);
        assert!(f.target_point_m[1].abs() < 1e-5);
        assert!(src.next_frame(&mut f).unwrap());
        assert_eq!(f.index, 2);
        assert!(!src.next_frame(&mut f).unwrap());
    }

    #[test]
    fn dataset_errors_name_the_file() {
        let (dir, mut src, mut f) = open_route("rgb_front", 2, 0..5);
        src.next_frame(&mut f).unwrap();
        src.next_frame(&mut f).unwrap();
        let e = src.next_frame(&mut f).unwrap_err().to_string();
        assert!(e.contains("0002.json"), "{e}");

        // The error of reading frame 1 with `json` as its measurements.
        let frame_1_error = |json: &str, f: &mut CameraFrame| {
            std::fs::write(dir.path().join("measurements/0001.json"), json).unwrap();
            DatasetSource::open(dir.path(), 1..2)
                .unwrap()
                .next_frame(f)
                .unwrap_err()
                .to_string()
        };
        let e = frame_1_error(
            r#"{"x": 1.0, "y": 2.0, "theta": 0.0, "speed": 1.0, "x_command": 1.0}"#,
            &mut f,
        );
        assert!(e.contains("0001.json") && e.contains("y_command"), "{e}");
        for (bad, needle) in [
            (r#""speed": -1e30, "x_command": 1.0"#, "MAX_SPEED_MPS"),
            (r#""speed": 1.0, "x_command": 1e30"#, "MAX_TARGET_M"),
        ] {
            let e = frame_1_error(
                &format!(r#"{{"x": 1.0, "y": 2.0, "theta": 0.0, {bad}, "y_command": 12.0}}"#),
                &mut f,
            );
            assert!(e.contains("0001.json") && e.contains(needle), "{e}");
        }

        std::fs::remove_dir_all(dir.path().join("rgb_left")).unwrap();
        let e = DatasetSource::open(dir.path(), 0..1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("rgb_left"), "{e}");
    }

    #[test]
    fn a_recording_has_a_real_range_and_skips_a_bad_frame() {
        let dir = tempfile::tempdir().unwrap();
        write_route(dir.path(), "rgb", 3);
        assert_eq!(DatasetSource::recorded_frames(dir.path()).unwrap(), 0..3);
        std::fs::write(dir.path().join("measurements/0001.json"), "{").unwrap();
        let mut src = DatasetSource::open(dir.path(), 0..3).unwrap();
        let mut f = CameraFrame::blank(1, 1);
        assert!(src.next_frame(&mut f).unwrap());
        assert!(src.next_frame(&mut f).is_err());
        // The bad frame is behind us: the next call reads frame 2, then the end.
        assert!(src.next_frame(&mut f).unwrap());
        assert_eq!(f.index, 2);
        assert!(!src.next_frame(&mut f).unwrap());
        let empty = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(empty.path().join("measurements")).unwrap();
        let e = DatasetSource::recorded_frames(empty.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("measurements") && e.contains("NNNN.json"), "{e}");
    }

    #[test]
    fn synthetic_is_deterministic_and_moves() {
        let mut a = SyntheticSource::new(400, 300, Some(3));
        let mut b = SyntheticSource::new(400, 300, None);
        let mut fa = CameraFrame::blank(400, 300);
        let mut fb = CameraFrame::blank(400, 300);
        a.next_frame(&mut fa).unwrap();
        b.next_frame(&mut fb).unwrap();
        assert_eq!(fa, fb);
        let first = fa.front.clone();
        a.next_frame(&mut fa).unwrap();
        assert_ne!(first, fa.front);
        assert_ne!(fa.front, fa.left);
        a.next_frame(&mut fa).unwrap();
        assert!(!a.next_frame(&mut fa).unwrap());
    }
}
