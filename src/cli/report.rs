//! `neat-rt report FILE --out DIR`: PNG plots from a telemetry file (latency
//! histogram; steer/throttle/brake and speed traces; a text summary).
//! The drawing is `crate::plot`'s.

use crate::plot::{self, Trace};
use anyhow::Context;
use neat_runtime::telemetry::TickRecord;
use std::path::{Path, PathBuf};

/// Arguments of `neat-rt report`.
#[derive(clap::Args)]
pub struct Args {
    /// Telemetry file written by `neat-rt run` (`[logging] telemetry = ...`;
    /// every file of its run is read).
    pub file: PathBuf,
    /// Output directory for the PNGs.
    #[arg(long)]
    pub out: PathBuf,
}

/// Wake-up latency histogram (us, 50 bins up to the max).
pub fn latency_histogram(recs: &[TickRecord], path: &Path) -> anyhow::Result<()> {
    let lat: Vec<f64> = recs
        .iter()
        .map(|r| r.wake_latency_ns() as f64 / 1e3)
        .collect();
    let spec = plot::Histogram {
        title: "control wake-up latency",
        x_desc: "latency (us)",
        y_desc: "ticks",
        bins: 50,
        log_counts: false,
    };
    plot::histogram_png(&spec, &lat, path)
}

const RED: [u8; 3] = [255, 0, 0];
const GREEN: [u8; 3] = [0, 255, 0];
const BLUE: [u8; 3] = [0, 0, 255];
const MAGENTA: [u8; 3] = [255, 0, 255];
const BLACK: [u8; 3] = [0, 0, 0];

/// Text summary of a telemetry series.
pub fn summary(recs: &[TickRecord]) -> String {
    let lat: Vec<u64> = recs.iter().map(|r| r.wake_latency_ns()).collect();
    let comp: Vec<u64> = recs.iter().map(|r| r.compute_ns()).collect();
    let [a, b, c, d, e] = neat_runtime::stats::percentiles(&lat);
    let [f, g, h, i, j] = neat_runtime::stats::percentiles(&comp);
    let mut faults = neat_runtime::Faults::NONE;
    for r in recs {
        faults.insert(r.faults);
    }
    let us = |v: u64| v as f64 / 1e3;
    format!(
        "ticks {}\nwake-up latency us: min {:.1} p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}\n\
         tick compute us: min {:.1} p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}\n\
         overruns {}\nfaults seen {}\n",
        recs.len(),
        us(a),
        us(b),
        us(c),
        us(d),
        us(e),
        us(f),
        us(g),
        us(h),
        us(i),
        us(j),
        recs.last().map(|r| r.overruns).unwrap_or(0),
        faults
    )
}

/// Writes every plot of `recs` into `out`; returns the files written.
pub fn write_report(recs: &[TickRecord], out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if recs.is_empty() {
        anyhow::bail!("telemetry holds no tick record: nothing to plot");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating --out {}", out.display()))?;
    let t0 = recs[0].deadline_ns;
    let t: Vec<f64> = recs
        .iter()
        .map(|r| (r.deadline_ns - t0) as f64 * 1e-9)
        .collect();
    let col = |f: fn(&TickRecord) -> f32| recs.iter().map(|r| f(r) as f64).collect::<Vec<_>>();
    let files = [
        out.join("latency_histogram.png"),
        out.join("actuation.png"),
        out.join("speed.png"),
        out.join("summary.txt"),
    ];
    latency_histogram(recs, &files[0])?;
    let trace = |name, rgb, values| Trace { name, rgb, values };
    plot::traces_png(
        "actuation sent (controller steer dashed-out where not run)",
        &t,
        &[
            trace("steer", RED, col(|r| r.steer)),
            trace("throttle", GREEN, col(|r| r.throttle)),
            trace("brake", BLUE, col(|r| r.brake)),
            trace("controller steer", MAGENTA, col(|r| r.ctrl_steer)),
        ],
        &files[1],
    )?;
    plot::traces_png(
        "speed",
        &t,
        &[
            trace("speed (m/s)", BLUE, col(|r| r.speed_mps)),
            trace("desired speed (m/s)", GREEN, col(|r| r.desired_speed_mps)),
            trace(
                "state (0 init,1 standby,2 engaged,3 safe stop)",
                BLACK,
                col(|r| r.state as f32),
            ),
        ],
        &files[2],
    )?;
    neat_models::manifest::write_atomic(&files[3], summary(recs).as_bytes())?;
    Ok(files.to_vec())
}

/// Runs `neat-rt report`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut rec = crate::logexport::Recording::default();
    crate::logexport::load_telemetry(&args.file, &mut rec)?;
    for w in &rec.warnings {
        eprintln!("warning: {w}");
    }
    let recs: Vec<TickRecord> = rec.ticks.into_iter().map(|t| t.rec).collect();
    let files = write_report(&recs, &args.out)?;
    print!("{}", summary(&recs));
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
