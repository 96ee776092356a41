//! Frames for calibrating and measuring a reduced-precision export: frame
//! sets read from a recorded drive or from rendered views, their camera
//! crops (the encoder's input), and the comparison of a model with the fp32
//! export of the same weights on the same frames
//! ([`neat_models::precision::AccuracyTally`]).

use crate::error::PerceptionError;
use crate::preprocess::{crop_into, load_rgb};
use crate::source::{CameraFrame, DatasetSource, FrameSource};
use crate::Perception;
use neat_models::precision::{AccuracyFigures, AccuracyTally, FrameOutputs};
use neat_models::NeatConfig;
use std::path::Path;

/// Ego speed given to rendered views, which carry no measurement, m/s.
pub const RENDERED_SPEED_MPS: f32 = 0.0;
/// Route target given to rendered views (straight ahead, NEAT ego
/// convention: forward is negative y), metres.
pub const RENDERED_TARGET_M: [f32; 2] = [0.0, -12.0];

fn set_err(path: &Path, message: impl Into<String>) -> PerceptionError {
    PerceptionError::Dataset {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Reads a frame set: a recorded drive (the official layout, see
/// [`DatasetSource`]), a directory of rendered views (`front-STEM.png`,
/// `left-STEM.png`, `right-STEM.png`, as `neat-rt plant --render-out` writes
/// them; speed [`RENDERED_SPEED_MPS`], target [`RENDERED_TARGET_M`]), or a
/// text file naming such directories one a line (relative to the file).
pub fn read_frame_set(path: &Path) -> Result<Vec<CameraFrame>, PerceptionError> {
    if path.is_file() {
        let text = std::fs::read_to_string(path).map_err(|e| set_err(path, e.to_string()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let mut frames = Vec::new();
        for line in text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
        {
            frames.extend(read_frame_dir(&base.join(line))?);
        }
        if frames.is_empty() {
            return Err(set_err(path, "names no frames"));
        }
        return Ok(frames);
    }
    read_frame_dir(path)
}

fn read_frame_dir(dir: &Path) -> Result<Vec<CameraFrame>, PerceptionError> {
    if !dir.is_dir() {
        return Err(set_err(dir, "is neither a directory nor a list file"));
    }
    let mut frames = Vec::new();
    if dir.join("measurements").is_dir() {
        let range = DatasetSource::recorded_frames(dir)?;
        let mut src = DatasetSource::open(dir, range)?;
        let mut f = CameraFrame::blank(0, 0);
        while src.next_frame(&mut f)? {
            frames.push(f.clone());
        }
        return Ok(frames);
    }
    let mut stems: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| set_err(dir, e.to_string()))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.strip_prefix("front-")
                .and_then(|s| s.strip_suffix(".png"))
                .map(str::to_string)
        })
        .collect();
    stems.sort();
    if stems.is_empty() {
        return Err(set_err(
            dir,
            "holds neither a recorded drive (measurements/) nor rendered views (front-*.png)",
        ));
    }
    for (i, stem) in stems.iter().enumerate() {
        let view = |name: &str| load_rgb(&dir.join(format!("{name}-{stem}.png")));
        frames.push(CameraFrame {
            index: i as u64,
            front: view("front")?,
            left: view("left")?,
            right: view("right")?,
            speed_mps: RENDERED_SPEED_MPS,
            target_point_m: RENDERED_TARGET_M,
            capture_ns: None,
        });
    }
    Ok(frames)
}

/// The encoder's camera crops of `frames` (`[3][crop][crop]`, 0..255), the
/// cameras of each frame in the official order (front, left, right).
pub fn camera_crops(
    frames: &[CameraFrame],
    cfg: &NeatConfig,
) -> Result<Vec<Vec<f32>>, PerceptionError> {
    let c = cfg.crop_px as usize;
    let mut crops = Vec::new();
    for f in frames {
        let cams = [
            (&f.front, "front camera"),
            (&f.left, "left camera"),
            (&f.right, "right camera"),
        ];
        for (img, name) in cams.iter().take(cfg.num_camera) {
            let mut crop = vec![0.0; 3 * c * c];
            crop_into(img, cfg.crop_px, name, &mut crop)?;
            crops.push(crop);
        }
    }
    Ok(crops)
}

/// The BEV occupancy of the last frame, class major over the plan grid's
/// queries followed by the light grid's.
fn occupancy(p: &Perception) -> Vec<f32> {
    let r = p.raw();
    let k = p.config().num_class;
    let mut out = Vec::with_capacity(r.plan_occupancy.len() + r.light_occupancy.len());
    for c in 0..k {
        out.extend_from_slice(&r.plan_occupancy[c * r.q_plan..(c + 1) * r.q_plan]);
        out.extend_from_slice(&r.light_occupancy[c * r.q_light..(c + 1) * r.q_light]);
    }
    out
}

/// Runs `frames` through `reference` (the fp32 export) and `other` (the same
/// weights in another form), both reset first, and measures `other` against
/// `reference`: waypoint deviation, red-light decisions, BEV class argmax.
pub fn compare_with_reference(
    reference: &mut Perception,
    other: &mut Perception,
    frames: &[CameraFrame],
) -> Result<AccuracyFigures, PerceptionError> {
    reference.reset();
    other.reset();
    let classes = reference.config().num_class;
    let mut tally = AccuracyTally::new();
    for f in frames {
        let a = reference.run(f)?;
        let b = other.run(f)?;
        let (occ_a, occ_b) = (occupancy(reference), occupancy(other));
        tally
            .add(
                FrameOutputs {
                    waypoints_m: &a.waypoints_m[..],
                    red_light: a.red_light,
                    occupancy: &occ_a,
                    classes,
                },
                FrameOutputs {
                    waypoints_m: &b.waypoints_m[..],
                    red_light: b.red_light,
                    occupancy: &occ_b,
                    classes: other.config().num_class,
                },
            )
            .map_err(|m| PerceptionError::run("accuracy comparison", m))?;
    }
    Ok(tally.figures())
}
