//! `neat-rt report FILE --out DIR`: PNG plots from a telemetry file (latency
//! histogram; steer/throttle/brake and speed traces; a text summary).
//!
//! Text needs a TrueType font; plotters' `ab_glyph` backend gets the system's
//! DejaVu Sans (Debian `fonts-dejavu-core`) if present, else plots are drawn
//! without labels and a warning says so.

use anyhow::Context;
use neat_runtime::telemetry::TickRecord;
use plotters::prelude::*;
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

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers the system's DejaVu Sans for plotters' text; false when none is found.
pub(crate) fn register_font() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                // The font must live for the process: leaked once.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        tracing::warn!(
            "no TrueType font found ({}); plots are drawn without labels",
            FONT_PATHS.join(", ")
        );
        false
    })
}

const W: u32 = 1000;
const H: u32 = 600;

fn save_png(path: &Path, buf: Vec<u8>) -> anyhow::Result<()> {
    let img = image::RgbImage::from_raw(W, H, buf).context("plot buffer size")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    neat_models::manifest::write_atomic(path, &png)?;
    Ok(())
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plotting: {e:?}")
}

/// Wake-up latency histogram (µs, 50 bins up to the p99.9 or max).
pub fn latency_histogram(recs: &[TickRecord], path: &Path) -> anyhow::Result<()> {
    let text = register_font();
    let lat: Vec<f64> = recs
        .iter()
        .map(|r| r.wake_latency_ns() as f64 / 1e3)
        .collect();
    let max = lat.iter().cloned().fold(1.0, f64::max);
    let bins = 50usize;
    let bw = max / bins as f64;
    let mut counts = vec![0u32; bins];
    for v in &lat {
        counts[((v / bw) as usize).min(bins - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut b = ChartBuilder::on(&root);
        b.margin(20);
        if text {
            b.caption("control wake-up latency", ("sans-serif", 24))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = b
            .build_cartesian_2d(0.0..max * 1.02, 0u32..(top + top / 10 + 1))
            .map_err(plot_err)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("latency (us)")
                .y_desc("ticks")
                .draw()
                .map_err(plot_err)?;
        }
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = i as f64 * bw;
                Rectangle::new([(x0, 0), (x0 + bw, c)], BLUE.filled())
            }))
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    save_png(path, buf)
}

/// Time traces of `series` (name, colour, values) against time in seconds.
fn traces(
    title: &str,
    t: &[f64],
    series: &[(&str, RGBColor, Vec<f64>)],
    path: &Path,
) -> anyhow::Result<()> {
    let text = register_font();
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for (_, _, v) in series {
        for x in v.iter().filter(|x| x.is_finite()) {
            lo = lo.min(*x);
            hi = hi.max(*x);
        }
    }
    if lo > hi {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(0.05);
    let t1 = t.last().copied().unwrap_or(1.0).max(1e-3);
    let t0 = t.first().copied().unwrap_or(0.0).min(t1 - 1e-3);
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut b = ChartBuilder::on(&root);
        b.margin(20);
        if text {
            b.caption(title, ("sans-serif", 24))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = b
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))
            .map_err(plot_err)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .draw()
                .map_err(plot_err)?;
        }
        for (name, colour, v) in series {
            let pts = t
                .iter()
                .zip(v)
                .filter(|(_, y)| y.is_finite())
                .map(|(x, y)| (*x, *y));
            let s = chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                .map_err(plot_err)?;
            if text {
                let c = *colour;
                s.label(*name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
            }
        }
        if text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(plot_err)?;
        }
        root.present().map_err(plot_err)?;
    }
    save_png(path, buf)
}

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
    traces(
        "actuation sent (controller steer dashed-out where not run)",
        &t,
        &[
            ("steer", RED, col(|r| r.steer)),
            ("throttle", GREEN, col(|r| r.throttle)),
            ("brake", BLUE, col(|r| r.brake)),
            ("controller steer", MAGENTA, col(|r| r.ctrl_steer)),
        ],
        &files[1],
    )?;
    traces(
        "speed",
        &t,
        &[
            ("speed (m/s)", BLUE, col(|r| r.speed_mps)),
            ("desired speed (m/s)", GREEN, col(|r| r.desired_speed_mps)),
            (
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
