//! `neat-rt infer`: one frame (three camera images, speed, target point) or a
//! recorded drive through the model, printing waypoints, the red-light count,
//! the control law's commands and per-stage timings.

use anyhow::{bail, Context};
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_perception::preprocess::{check_crop, load_rgb};
use neat_perception::{
    CameraFrame, DatasetSource, FrameSource, Perception, PerceptionOptions, PerceptionOutput,
    PlanStart,
};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Arguments of `neat-rt infer`.
#[derive(clap::Args)]
pub struct Args {
    /// Model directory (encoder.onnx, field.onnx, manifest.json).
    #[arg(long)]
    pub model: PathBuf,
    /// Front camera image (PNG or JPEG, 8-bit RGB).
    #[arg(long, requires_all = ["left", "right", "speed", "target"], conflicts_with = "dataset")]
    pub front: Option<PathBuf>,
    /// Left camera image (yaw -60 deg).
    #[arg(long)]
    pub left: Option<PathBuf>,
    /// Right camera image (yaw +60 deg).
    #[arg(long)]
    pub right: Option<PathBuf>,
    /// Ego speed, m/s.
    #[arg(long, allow_hyphen_values = true)]
    pub speed: Option<String>,
    /// Route target point `X,Y` in metres, NEAT ego convention (x right, forward negative y).
    #[arg(long, allow_hyphen_values = true)]
    pub target: Option<String>,
    /// Recorded drive (one route directory in the official NEAT/TransFuser layout).
    #[arg(long, requires = "frames")]
    pub dataset: Option<PathBuf>,
    /// File numbers to run, `A..B` (half-open) or `A..=B`.
    #[arg(long)]
    pub frames: Option<String>,
    /// Print one JSON object (dataset mode always prints one JSON line per frame).
    #[arg(long)]
    pub json: bool,
    /// Add the raw network outputs: plan_occupancy, plan_offsets, light_occupancy.
    #[arg(long)]
    pub raw: bool,
    /// Threads of tract's executor (fixed; results are reproducible for a given count).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Dataset mode: keep the refined plan grid between frames (official agent
    /// behaviour; the control state is then also carried over).
    #[arg(long)]
    pub warm_start: bool,
}

/// Per-stage wall times in milliseconds.
#[derive(Serialize)]
struct TimingMs {
    preprocess: f64,
    encoder: f64,
    field: f64,
    decode: f64,
    control: f64,
    total: f64,
}

/// One line of `infer` output.
#[derive(Serialize)]
struct Record {
    #[serde(skip_serializing_if = "Option::is_none")]
    frame: Option<u64>,
    /// Precision of the model's encoder trunks (manifest).
    precision: neat_models::Precision,
    waypoints: Vec<[f32; 2]>,
    red_light_count: usize,
    red_light: bool,
    steer: f32,
    throttle: f32,
    brake: f32,
    timing_ms: TimingMs,
    #[serde(skip_serializing_if = "Option::is_none")]
    plan_occupancy: Option<Vec<Vec<f32>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    plan_offsets: Option<Vec<Vec<f32>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    light_occupancy: Option<Vec<Vec<f32>>>,
}

/// Parses a finite number; the error names the option.
pub(crate) fn parse_finite(option: &str, text: &str) -> anyhow::Result<f32> {
    let v: f32 = text
        .trim()
        .parse()
        .with_context(|| format!("{option} {text:?}: not a number"))?;
    if !v.is_finite() {
        bail!("{option} {text}: must be finite");
    }
    Ok(v)
}

/// Parses `X,Y` into two finite numbers; the error names the option.
pub(crate) fn parse_point(option: &str, text: &str) -> anyhow::Result<[f32; 2]> {
    let parts: Vec<&str> = text.split(',').collect();
    if parts.len() != 2 {
        bail!("{option} {text:?}: expected X,Y");
    }
    Ok([
        parse_finite(option, parts[0])?,
        parse_finite(option, parts[1])?,
    ])
}

fn parse_frames(text: &str) -> anyhow::Result<std::ops::Range<u64>> {
    let bad = || format!("--frames {text:?}: expected A..B or A..=B (file numbers)");
    let (a, b, inclusive) = if let Some((a, b)) = text.split_once("..=") {
        (a, b, true)
    } else if let Some((a, b)) = text.split_once("..") {
        (a, b, false)
    } else {
        bail!(bad());
    };
    let a: u64 = a.trim().parse().with_context(bad)?;
    let b: u64 = b.trim().parse().with_context(bad)?;
    let end = if inclusive {
        b.checked_add(1).with_context(bad)?
    } else {
        b
    };
    if end <= a {
        bail!("--frames {text:?}: empty range");
    }
    Ok(a..end)
}

/// Parses `--speed` and `--target` and checks them against the plausibility
/// limits (`neat_models::limits`); errors name the option and the limit.
pub(crate) fn ego_inputs(speed: &str, target: &str) -> anyhow::Result<(f32, [f32; 2])> {
    use neat_models::limits;
    let speed_mps = parse_finite("--speed", speed)?;
    let target_point_m = parse_point("--target", target)?;
    limits::check_speed_mps(speed_mps.into()).context("--speed")?;
    limits::check_target_m(target_point_m.map(f64::from)).context("--target")?;
    Ok((speed_mps, target_point_m))
}

/// Loads one camera image and checks it is large enough; errors name the file.
pub(crate) fn load_camera(
    path: &Path,
    crop_px: u32,
) -> anyhow::Result<neat_perception::image::RgbImage> {
    let img = load_rgb(path)?;
    check_crop(&img, crop_px, &path.display().to_string())?;
    Ok(img)
}

/// The three camera images of a single frame.
pub(crate) struct CameraFiles<'a> {
    pub front: &'a Path,
    pub left: &'a Path,
    pub right: &'a Path,
}

/// The single frame of `infer`/`bev` (images, speed, target) and the model
/// for it, built fresh: the cheap inputs (numbers, manifest, images) are
/// checked before the slow model build, which verifies every graph's hash.
pub(crate) fn single_frame_and_model(
    model: &Path,
    threads: usize,
    cameras: CameraFiles<'_>,
    speed: &str,
    target: &str,
) -> anyhow::Result<(CameraFrame, Perception)> {
    let (speed_mps, target_point_m) = ego_inputs(speed, target)?;
    let crop_px = neat_models::Manifest::load(model)?.config.crop_px;
    let frame = CameraFrame {
        index: 0,
        front: load_camera(cameras.front, crop_px)?,
        left: load_camera(cameras.left, crop_px)?,
        right: load_camera(cameras.right, crop_px)?,
        speed_mps,
        target_point_m,
        capture_ns: None,
    };
    let options = PerceptionOptions {
        threads,
        plan_start: PlanStart::Fresh,
    };
    Ok((frame, Perception::load(model, options)?))
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// `[K][Q]` (class-major) to `[Q][K]` rows.
fn rows(data: &[f32], k: usize, q: usize) -> Vec<Vec<f32>> {
    (0..q)
        .map(|i| (0..k).map(|c| data[c * q + i]).collect())
        .collect()
}

fn record(
    perception: &Perception,
    out: &PerceptionOutput,
    frame: &CameraFrame,
    controller: &mut NeatController,
    raw: bool,
    index: Option<u64>,
) -> anyhow::Result<Record> {
    let c0 = std::time::Instant::now();
    let control = controller
        .step(&ControlInput {
            waypoints_m: &out.waypoints_m[..],
            speed_mps: frame.speed_mps,
            target_m: frame.target_point_m,
            red_light: out.red_light,
        })
        .context("control law")?;
    let control_time = c0.elapsed();
    let t = out.timings;
    let k = perception.config().num_class;
    let r = perception.raw();
    Ok(Record {
        frame: index,
        precision: perception.manifest().precision,
        waypoints: out.waypoints_m.iter().copied().collect(),
        red_light_count: out.red_light_count,
        red_light: out.red_light,
        steer: control.steer,
        throttle: control.throttle,
        brake: control.brake,
        timing_ms: TimingMs {
            preprocess: ms(t.preprocess),
            encoder: ms(t.encoder),
            field: ms(t.field),
            decode: ms(t.decode),
            control: ms(control_time),
            total: ms(t.total() + control_time),
        },
        plan_occupancy: raw.then(|| rows(&r.plan_occupancy, k, r.q_plan)),
        plan_offsets: raw.then(|| rows(&r.plan_offsets, 2, r.q_plan)),
        light_occupancy: raw.then(|| rows(&r.light_occupancy, k, r.q_light)),
    })
}

fn print_text(rec: &Record) {
    println!("precision: {}", rec.precision);
    println!("waypoints (m, NEAT ego frame: x right, y forward negative):");
    for (i, w) in rec.waypoints.iter().enumerate() {
        println!("  t+{}: x {:8.4}  y {:8.4}", i + 1, w[0], w[1]);
    }
    println!(
        "red light: {} ({} of the light-grid queries)",
        rec.red_light, rec.red_light_count
    );
    println!(
        "control: steer {:.4}  throttle {:.4}  brake {:.1}",
        rec.steer, rec.throttle, rec.brake
    );
    let t = &rec.timing_ms;
    println!(
        "timing ms: preprocess {:.2}  encoder {:.1}  field {:.1}  decode {:.3}  control {:.3}  total {:.1}",
        t.preprocess, t.encoder, t.field, t.decode, t.control, t.total
    );
}

/// Runs `neat-rt infer`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    if let Some(dataset) = &args.dataset {
        let frames = parse_frames(args.frames.as_deref().unwrap_or_default())?;
        let mut source = DatasetSource::open(dataset, frames)?;
        let plan_start = if args.warm_start {
            PlanStart::Warm
        } else {
            PlanStart::Fresh
        };
        let mut perception = Perception::load(
            &args.model,
            PerceptionOptions {
                threads: args.threads,
                plan_start,
            },
        )?;
        let cfg = perception.config().controller;
        let mut controller = NeatController::new(&cfg, ControllerOptions::default());
        let mut frame = CameraFrame::blank(1, 1);
        while source.next_frame(&mut frame)? {
            let out = perception
                .run(&frame)
                .with_context(|| format!("frame {}", frame.index))?;
            if !args.warm_start {
                controller.reset();
            }
            let rec = record(
                &perception,
                &out,
                &frame,
                &mut controller,
                args.raw,
                Some(frame.index),
            )?;
            let mut lock = stdout.lock();
            serde_json::to_writer(&mut lock, &rec)?;
            writeln!(lock)?;
        }
        return Ok(());
    }
    let (Some(front), Some(left), Some(right), Some(speed), Some(target)) = (
        &args.front,
        &args.left,
        &args.right,
        &args.speed,
        &args.target,
    ) else {
        bail!("give --front, --left, --right, --speed and --target, or --dataset with --frames");
    };
    let cameras = CameraFiles { front, left, right };
    let (frame, mut perception) =
        single_frame_and_model(&args.model, args.threads, cameras, speed, target)?;
    let out = perception.run(&frame)?;
    let cfg = perception.config().controller;
    let mut controller = NeatController::new(&cfg, ControllerOptions::default());
    let rec = record(&perception, &out, &frame, &mut controller, args.raw, None)?;
    if args.json || args.raw {
        let mut lock = stdout.lock();
        serde_json::to_writer(&mut lock, &rec)?;
        writeln!(lock)?;
    } else {
        print_text(&rec);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsers_name_the_option() {
        assert_eq!(parse_point("--target", "1.5,-12").unwrap(), [1.5, -12.0]);
        let e = parse_point("--target", "nan,1").unwrap_err().to_string();
        assert!(e.contains("--target"), "{e}");
        let e = parse_point("--target", "1").unwrap_err().to_string();
        assert!(e.contains("X,Y"), "{e}");
        let e = parse_finite("--speed", "inf").unwrap_err().to_string();
        assert!(e.contains("--speed"), "{e}");
        assert_eq!(parse_frames("3..5").unwrap(), 3..5);
        assert_eq!(parse_frames("3..=5").unwrap(), 3..6);
        assert!(parse_frames("5..5").is_err());
        assert!(parse_frames("x").is_err());
        assert!(parse_frames("0..=18446744073709551615").is_err());
        let e = format!("{:#}", ego_inputs("-1e30", "0,0").unwrap_err());
        assert!(e.contains("--speed") && e.contains("MAX_SPEED_MPS"), "{e}");
        let e = format!("{:#}", ego_inputs("4.2", "1.5,1e30").unwrap_err());
        assert!(e.contains("--target") && e.contains("MAX_TARGET_M"), "{e}");
        assert_eq!(ego_inputs("4.2", "1.5,-12").unwrap(), (4.2, [1.5, -12.0]));
    }
}
