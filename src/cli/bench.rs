//! `neat-rt bench`: per-stage timing of the perception and control path over
//! N synthetic frames (issue 8 item 1, perception part): min, p50, p99, p99.9
//! and max of preprocess, encoder, field, decode, the whole frame and the
//! control step. Background load, allocation counts and wake-up latency are
//! not measured here yet.

use anyhow::bail;
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_perception::{
    CameraFrame, FrameSource, Perception, PerceptionOptions, PlanStart, SyntheticSource,
};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `neat-rt bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Model directory (encoder.onnx, field.onnx, manifest.json).
    #[arg(long)]
    pub model: PathBuf,
    /// Timed frames.
    #[arg(long, default_value_t = 1000)]
    pub frames: usize,
    /// Untimed warm-up frames before the timed ones.
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Threads of tract's executor.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Order statistics of one stage.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Stats {
    min: f64,
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
}

impl Stats {
    /// Nearest-rank percentiles of `v` (sorted in place).
    fn of(v: &mut [f64]) -> Stats {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let n = v.len();
            let rank = ((p * n as f64).ceil() as usize).clamp(1, n);
            v[rank - 1]
        };
        Stats {
            min: v[0],
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max: v[v.len() - 1],
        }
    }
}

#[derive(Serialize)]
struct Report {
    frames: usize,
    threads: usize,
    cpu: String,
    model: String,
    frame_ms: Stats,
    preprocess_ms: Stats,
    encoder_ms: Stats,
    field_ms: Stats,
    decode_ms: Stats,
    control_us: Stats,
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".to_string())
}

/// Runs `neat-rt bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.frames == 0 {
        bail!("--frames must be >= 1");
    }
    let mut perception = Perception::load(
        &args.model,
        PerceptionOptions {
            threads: args.threads,
            plan_start: PlanStart::Warm,
        },
    )?;
    let ctrl_cfg = perception.config().controller;
    let mut controller = NeatController::new(&ctrl_cfg, ControllerOptions::default());
    let mut source = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let n = args.frames;
    let mut cols: [Vec<f64>; 6] = std::array::from_fn(|_| Vec::with_capacity(n));
    for i in 0..args.warmup + n {
        source.next_frame(&mut frame)?;
        let t0 = Instant::now();
        let out = perception.run(&frame)?;
        let c0 = Instant::now();
        controller.step(&ControlInput {
            waypoints_m: &out.waypoints_m[..],
            speed_mps: frame.speed_mps,
            target_m: frame.target_point_m,
            red_light: out.red_light,
        })?;
        let c1 = Instant::now();
        if i < args.warmup {
            continue;
        }
        let t = out.timings;
        let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
        cols[0].push(ms(c1 - t0));
        cols[1].push(ms(t.preprocess));
        cols[2].push(ms(t.encoder));
        cols[3].push(ms(t.field));
        cols[4].push(ms(t.decode));
        cols[5].push((c1 - c0).as_secs_f64() * 1e6);
    }
    let [mut f, mut p, mut e, mut fi, mut d, mut c] = cols;
    let report = Report {
        frames: n,
        threads: args.threads,
        cpu: cpu_model(),
        model: args.model.display().to_string(),
        frame_ms: Stats::of(&mut f),
        preprocess_ms: Stats::of(&mut p),
        encoder_ms: Stats::of(&mut e),
        field_ms: Stats::of(&mut fi),
        decode_ms: Stats::of(&mut d),
        control_us: Stats::of(&mut c),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{} frames, {} thread(s), {}",
            report.frames, report.threads, report.cpu
        );
        println!(
            "{:<14} {:>10} {:>10} {:>10} {:>10} {:>10}",
            "stage", "min", "p50", "p99", "p99.9", "max"
        );
        for (name, s) in [
            ("frame ms", report.frame_ms),
            ("preprocess ms", report.preprocess_ms),
            ("encoder ms", report.encoder_ms),
            ("field ms", report.field_ms),
            ("decode ms", report.decode_ms),
            ("control us", report.control_us),
        ] {
            println!(
                "{name:<14} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
                s.min, s.p50, s.p99, s.p999, s.max
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = Stats::of(&mut v);
        assert_eq!(
            (s.min, s.p50, s.p99, s.p999, s.max),
            (1.0, 50.0, 99.0, 100.0, 100.0)
        );
    }
}
