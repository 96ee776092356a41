//! `neat-rt cameras list | snap --out DIR | monitor`: the V4L2 cameras by
//! hand. `list` shows every video node with its formats, sizes and rates;
//! `snap` takes one synchronised frame set (the `[cameras]` table of
//! `--config`, or the built-in defaults) and writes the three 400x300
//! network inputs as PNGs plus `snap.json` with the exposure times and the
//! skew; `monitor` prints per-second frame-set rates, dropped buffers, skew
//! and faults.

use super::args;
use crate::exit;
use anyhow::Context;
use neat_cameras::{CamerasConfig, V4l2Source, CAMERAS};
use neat_perception::{CameraFrame, FrameSource};
use std::path::PathBuf;
use std::time::Instant;

/// Subcommands of `neat-rt cameras`.
#[derive(clap::Subcommand)]
pub enum Args {
    /// Video devices, their formats, sizes and frame rates.
    List {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// One synchronised frame set as PNGs plus the timestamps and skew.
    Snap {
        /// Runtime configuration whose `[cameras]` table is used.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Output directory (created).
        #[arg(long)]
        out: PathBuf,
    },
    /// Frame-set rate, dropped buffers, skew and faults, once a second.
    Monitor {
        /// Runtime configuration whose `[cameras]` table is used.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Stop after this many seconds (default: until interrupted).
        #[arg(long)]
        duration_s: Option<f64>,
    },
}

fn cameras_config(config: &Option<PathBuf>) -> anyhow::Result<CamerasConfig> {
    let cfg = match config {
        Some(p) => neat_runtime::config::RuntimeConfig::from_file(p)?.cameras,
        None => CamerasConfig::default(),
    };
    cfg.validate()
        .map_err(|e| exit::coded(exit::CONFIG, e.to_string()))?;
    Ok(cfg)
}

fn list(json: bool) -> anyhow::Result<()> {
    let devices = neat_cameras::list::list_devices();
    if json {
        println!("{}", serde_json::to_string_pretty(&devices)?);
        return Ok(());
    }
    if devices.is_empty() {
        println!("no video devices (/dev/video*)");
    }
    for d in &devices {
        let kind = match (d.capture, d.output) {
            (true, true) => "capture+output",
            (true, false) => "capture",
            (false, true) => "output",
            _ => "other",
        };
        println!("{}  {} ({}, {})  {kind}", d.path, d.card, d.driver, d.bus);
        if let Some(e) = &d.error {
            println!("    error: {e}");
        }
        for f in &d.formats {
            let mark = if f.supported {
                ""
            } else {
                " (not usable: cameras.format)"
            };
            println!("    {} {}{mark}", f.fourcc, f.description);
            for s in &f.sizes {
                let size = match s.max_px {
                    Some((w, h)) => format!("{}x{}..{w}x{h}", s.width_px, s.height_px),
                    None => format!("{}x{}", s.width_px, s.height_px),
                };
                let rates: Vec<String> = s.rates_hz.iter().map(|r| format!("{r:.3}")).collect();
                println!("        {size} @ {} Hz", rates.join(", "));
            }
        }
    }
    Ok(())
}

fn open(cfg: &CamerasConfig) -> anyhow::Result<V4l2Source> {
    V4l2Source::open(cfg, true).map_err(|e| exit::coded(exit::INPUT, e.to_string()))
}

fn snap(config: &Option<PathBuf>, out: &PathBuf) -> anyhow::Result<()> {
    let cfg = cameras_config(config)?;
    let mut cams = open(&cfg)?;
    std::fs::create_dir_all(out).with_context(|| format!("--out {}", out.display()))?;
    let mut frame = CameraFrame::blank(400, 300);
    // The first sets after stream-on may still be recovering or skewed:
    // try for up to 2 s.
    let t0 = Instant::now();
    let set = loop {
        match cams.grab_set() {
            Ok(set) => break set,
            Err(e) if t0.elapsed().as_secs_f64() > 2.0 => {
                return Err(exit::coded(exit::INPUT, e.to_string()))
            }
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(10)),
        }
    };
    // Fit the set just taken into the network's 400x300 inputs.
    for (img, sensor) in [&mut frame.front, &mut frame.left, &mut frame.right]
        .into_iter()
        .zip(cams.sensor_images())
    {
        neat_cameras::convert::fit_cover(sensor, img);
    }
    let sizes = cams.sizes_px();
    let mut cams_json = serde_json::Map::new();
    for (i, (name, img)) in CAMERAS
        .iter()
        .zip([&frame.front, &frame.left, &frame.right])
        .enumerate()
    {
        let path = out.join(format!("{name}.png"));
        img.save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        cams_json.insert(
            name.to_string(),
            serde_json::json!({
                "device": cfg.devices()[i],
                "sensor_px": sizes[i],
                "exposure_ns": set.ts_ns[i],
                "dropped": set.dropped[i],
                "png": path.display().to_string(),
            }),
        );
    }
    let json = serde_json::json!({
        "clock": "CLOCK_MONOTONIC",
        "skew_ms": set.skew_ns as f64 / 1e6,
        "max_skew_ms": cfg.max_skew_ms,
        "cameras": cams_json,
    });
    let path = out.join("snap.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!("{}", serde_json::to_string(&json)?);
    Ok(())
}

fn monitor(config: &Option<PathBuf>, duration_s: Option<f64>) -> anyhow::Result<()> {
    let cfg = cameras_config(config)?;
    let limit = duration_s
        .map(|s| args::duration_s("--duration-s", s))
        .transpose()?;
    let mut cams =
        V4l2Source::open(&cfg, false).map_err(|e| exit::coded(exit::INPUT, e.to_string()))?;
    let status = cams.status();
    let mut frame = CameraFrame::blank(400, 300);
    let start = Instant::now();
    let mut last = Instant::now();
    let mut last_snap = status.snapshot();
    let mut errors = 0u64;
    let mut last_error = String::new();
    println!("time_s  sets/s  dropped/s  skew_ms  faults(front,left,right)  errors");
    while limit.is_none_or(|l| start.elapsed() < l) {
        if let Err(e) = cams.next_frame(&mut frame) {
            errors += 1;
            last_error = e.to_string();
            // A missing camera fails at once: do not spin.
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        if last.elapsed().as_secs_f64() >= 1.0 {
            let dt = last.elapsed().as_secs_f64();
            let s = status.snapshot();
            let faults: Vec<String> = s
                .faults
                .iter()
                .map(|f| format!("{:#04x}", f.bits()))
                .collect();
            println!(
                "{:6.1}  {:6.2}  {:9.2}  {:7.1}  {}  {errors} {}",
                start.elapsed().as_secs_f64(),
                (s.sets - last_snap.sets) as f64 / dt,
                (s.dropped - last_snap.dropped) as f64 / dt,
                s.skew_01ms as f64 / 10.0,
                faults.join(","),
                last_error
            );
            last_snap = s;
            last = Instant::now();
            errors = 0;
            last_error.clear();
        }
    }
    Ok(())
}

/// Runs `neat-rt cameras`.
pub fn run(a: Args) -> anyhow::Result<()> {
    match a {
        Args::List { json } => list(json),
        Args::Snap { config, out } => snap(&config, &out),
        Args::Monitor { config, duration_s } => monitor(&config, duration_s),
    }
}
