//! `neat-rt plant`: the vehicle plant model on a CAN interface, for HIL benches.
//!
//! Acts like the vehicle: follows `NEAT_Actuation` while the runtime is
//! engaged (or stopping), publishes speed/yaw rate and the driver heartbeat
//! every 20 ms and the route target every 100 ms, E2E-protected. Prints the
//! route-following figures every `--report-s` seconds to stderr and a JSON
//! summary to stdout at the end. With `--render-out DIR` it also writes the
//! three camera views of its world (`neat_plant::render`) as PNGs every
//! `--every-s` seconds of plant time (`front-t<s>s.png`, `left-...`, `right-...`);
//! with `--v4l2-out FRONT,LEFT,RIGHT` it writes them into three V4L2 output
//! nodes, the newest pose as fast as the nodes take frames.

use super::args;
use crate::views::{SceneSpec, SeenPose, V4l2Out, ViewJob, ViewWriter};
use anyhow::Context;
use neat_plant::can::{run_on_socketcan, NodeConfig, NodeControls, VehicleNode};
use neat_plant::nmea_out::NmeaOut;
use neat_plant::{Plant, PlantConfig, RenderPose, Renderer, Route, TrafficLight, VehicleParams};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

/// Arguments of `neat-rt plant`.
#[derive(clap::Args)]
pub struct Args {
    /// CAN interface (e.g. vcan0, can0).
    #[arg(long, default_value = "vcan0")]
    iface: String,
    /// Route: a file (JSON [[x,y],...] or "x y" lines) or a spec such as
    /// "straight:50,left:20:90,straight:30" (starts at the origin heading north).
    #[arg(
        long,
        default_value = "straight:40,left:30:90,straight:30,right:30:90,straight:100"
    )]
    route: String,
    /// Scripted traffic light: "<stop line m>@red:<s>,green:<s>[,repeat]".
    #[arg(long)]
    light: Option<String>,
    /// Speed the route planner's waypoints are spaced at, m/s.
    #[arg(long, default_value_t = 6.0)]
    cruise_mps: f64,
    /// Send engage requests in the driver heartbeat (the bench's "driver").
    #[arg(long)]
    engage: bool,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Seconds between progress lines on stderr (0: none).
    #[arg(long, default_value_t = 1.0)]
    report_s: f64,
    /// Write the vehicle's pose as NMEA (GGA, RMC, HDT) to this file (for
    /// `gpsfake`), or to this FIFO.
    #[arg(long)]
    nmea_out: Option<PathBuf>,
    /// Make a pseudo-terminal for gpsd, link this path to it and write the
    /// NMEA there (`gpsd -n LINK`).
    #[arg(long)]
    nmea_pty: Option<PathBuf>,
    /// NMEA fixes per second.
    #[arg(long, default_value_t = 10.0)]
    nmea_hz: f64,
    /// Stop the NMEA feed after this many seconds (a lost fix, for HIL).
    #[arg(long)]
    nmea_stop_s: Option<f64>,
    /// Write the route as a GeoJSON LineString (waypoints every
    /// `target_ahead_m`) for the runtime's `route.file`, then run.
    #[arg(long)]
    gnss_route_out: Option<PathBuf>,
    /// Write the rendered camera views (front, left, right) as PNGs into this directory.
    #[arg(long)]
    render_out: Option<PathBuf>,
    /// Seconds of plant time between rendered views (with `--render-out`).
    #[arg(long, default_value_t = 1.0)]
    every_s: f64,
    /// Write the rendered views into these three V4L2 output nodes, front,
    /// left, right (vivid: `/dev/video1,/dev/video3,/dev/video5`).
    #[arg(long, value_delimiter = ',')]
    v4l2_out: Option<Vec<String>>,
    /// Size of the views written with `--v4l2-out`, WIDTHxHEIGHT px (the
    /// output nodes' format), at the NEAT rig's field of view.
    #[arg(long, default_value = "400x300")]
    v4l2_size: String,
}

/// The largest side of a view written with `--v4l2-out`, px.
pub const MAX_V4L2_SIDE_PX: u32 = 4096;

/// Parses `--v4l2-size` (`WIDTHxHEIGHT`, each in `1..=MAX_V4L2_SIDE_PX`).
fn view_size(s: &str) -> anyhow::Result<(u32, u32)> {
    let bad = || {
        anyhow::anyhow!(
            "--v4l2-size {s:?}: must be WIDTHxHEIGHT px, each in 1..={MAX_V4L2_SIDE_PX} (MAX_V4L2_SIDE_PX)"
        )
    };
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    let side = |v: &str| {
        v.parse::<u32>()
            .ok()
            .filter(|v| (1..=MAX_V4L2_SIDE_PX).contains(v))
    };
    Ok((side(w).ok_or_else(bad)?, side(h).ok_or_else(bad)?))
}

/// Opens the `--v4l2-out` nodes with a renderer of the plant's world at
/// `--v4l2-size`.
fn v4l2_out(args: &Args, plant: &Plant) -> anyhow::Result<Option<V4l2Out>> {
    let Some(devices) = &args.v4l2_out else {
        return Ok(None);
    };
    let devices: [String; 3] = devices.clone().try_into().map_err(|d: Vec<String>| {
        anyhow::anyhow!(
            "--v4l2-out: {} devices given, expected three (front,left,right)",
            d.len()
        )
    })?;
    let (width_px, height_px) = view_size(&args.v4l2_size)?;
    let rig = neat_plant::render::CameraRig {
        width_px,
        height_px,
        ..neat_plant::render::CameraRig::neat(plant.params())
    };
    let renderer =
        Renderer::new(plant.route(), plant.light(), rig).context("--v4l2-size camera views")?;
    Ok(Some(V4l2Out::spawn(renderer, &devices)?))
}

/// Seconds on the command line as plant-time nanoseconds (`u64::MAX`: never).
fn plant_ns(name: &str, s: Option<f64>) -> anyhow::Result<u64> {
    match s {
        None => Ok(u64::MAX),
        Some(s) => Ok(u64::try_from(args::duration_s(name, s)?.as_nanos()).unwrap_or(u64::MAX)),
    }
}

/// Runs `neat-rt plant`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let route = Route::from_arg(&args.route).context("--route")?;
    let light = args
        .light
        .as_deref()
        .map(TrafficLight::parse_spec)
        .transpose()
        .context("--light")?;
    let cfg = PlantConfig {
        cruise_speed_mps: args.cruise_mps,
        ..PlantConfig::default()
    };
    let plant = Plant::new(VehicleParams::default(), cfg, route, light).context("plant")?;
    let writer = match &args.render_out {
        Some(dir) => {
            let every = args::duration_s("--every-s", args.every_s)?;
            let renderer = Arc::new(Renderer::for_plant(&plant).context("camera views")?);
            let scene = SceneSpec {
                route: args.route.clone(),
                light: args.light.clone(),
            };
            let w = ViewWriter::spawn(renderer, scene, dir)
                .with_context(|| format!("--render-out {}", dir.display()))?;
            Some((
                w,
                u64::try_from(every.as_nanos()).unwrap_or(u64::MAX).max(1),
            ))
        }
        None => None,
    };
    let submitter = writer.as_ref().map(|(w, every)| (w.submitter(), *every));
    let v4l2 = v4l2_out(&args, &plant)?;
    let mut next_render_ns = 0u64;
    let duration = args
        .duration_s
        .map(|d| args::duration_s("--duration-s", d))
        .transpose()?;
    let report_every_ns = if args.report_s == 0.0 {
        u64::MAX
    } else {
        let every = args::duration_s("--report-s", args.report_s)?;
        u64::try_from(every.as_nanos()).unwrap_or(u64::MAX)
    };
    let controls = NodeControls::default();
    controls
        .engage_request
        .store(args.engage, Ordering::Relaxed);
    let start = Instant::now();
    if let Some(path) = &args.gnss_route_out {
        let text = neat_plant::nmea::route_geojson(plant.route(), plant.config().target_ahead_m);
        std::fs::write(path, text)
            .with_context(|| format!("--gnss-route-out {}", path.display()))?;
    }
    if !(args.nmea_hz.is_finite() && (0.1..=100.0).contains(&args.nmea_hz)) {
        anyhow::bail!("--nmea-hz {}: must be in [0.1, 100]", args.nmea_hz);
    }
    let nmea_every_ns = (1e9 / args.nmea_hz) as u64;
    let nmea_stop_ns = plant_ns("--nmea-stop-s", args.nmea_stop_s)?;
    let mut nmea: Vec<NmeaOut> = Vec::new();
    if let Some(p) = &args.nmea_out {
        nmea.push(NmeaOut::file(p).context("--nmea-out")?);
    }
    if let Some(link) = &args.nmea_pty {
        let (out, slave) = NmeaOut::pty(link).context("--nmea-pty")?;
        tracing::info!(link = %link.display(), device = %slave.display(), "NMEA pseudo-terminal");
        nmea.push(out);
    }
    let mut next_nmea_ns = 0u64;
    let mut node = VehicleNode::new(plant, NodeConfig::default(), 0);
    let (mut max_lat, mut sum_lat, mut n_lat) = (0.0f64, 0.0f64, 0u64);
    let mut next_report_ns = report_every_ns;
    tracing::info!(iface = %args.iface, route_m = node.plant().route().length_m(), "plant running");
    run_on_socketcan(&args.iface, &mut node, &controls, duration, start, |n| {
        let t_ns = n.plant().time_ns();
        if !nmea.is_empty() && t_ns >= next_nmea_ns && t_ns < nmea_stop_ns {
            next_nmea_ns = t_ns.saturating_add(nmea_every_ns);
            let mut burst = String::new();
            neat_plant::nmea::write_fix(
                &mut burst,
                n.plant().state(),
                std::time::SystemTime::now(),
            );
            for o in &nmea {
                o.send(burst.clone());
            }
        }
        let tr = n.plant().tracking();
        max_lat = max_lat.max(tr.lateral_error_m.abs());
        sum_lat += tr.lateral_error_m.abs();
        n_lat += 1;
        if let Some(out) = &v4l2 {
            out.submit(RenderPose::of(n.plant()));
        }
        if let Some((sub, every_ns)) = &submitter {
            let t_ns = n.plant().time_ns();
            if t_ns >= next_render_ns {
                next_render_ns = t_ns.saturating_add(*every_ns);
                sub.submit(ViewJob {
                    seen: SeenPose {
                        time_ns: t_ns,
                        pose: RenderPose::of(n.plant()),
                    },
                    vote: None,
                });
            }
        }
        if n.plant().time_ns() >= next_report_ns {
            next_report_ns = next_report_ns.saturating_add(report_every_ns);
            tracing::info!(
                t_s = format_args!("{:.1}", tr.time_s),
                progress_m = format_args!("{:.1}", tr.progress_m),
                speed_mps = format_args!("{:.2}", tr.speed_mps),
                lateral_m = format_args!("{:.3}", tr.lateral_error_m),
                heading_deg = format_args!("{:.1}", tr.heading_error_rad.to_degrees()),
                following = n.following_command(),
                light = ?tr.light,
                "plant"
            );
        }
    })
    .with_context(|| format!("CAN interface {}", args.iface))?;
    let tr = node.plant().tracking();
    let st = node.stats();
    let mut summary = serde_json::json!({
        "time_s": tr.time_s,
        "progress_m": tr.progress_m,
        "progress_frac": tr.progress_frac,
        "finished": tr.finished,
        "speed_mps": tr.speed_mps,
        "stopped": tr.stopped,
        "lateral_error_m": tr.lateral_error_m,
        "max_abs_lateral_error_m": max_lat,
        "mean_abs_lateral_error_m": if n_lat > 0 { sum_lat / n_lat as f64 } else { 0.0 },
        "to_stop_line_m": tr.to_stop_line_m,
        "tx_frames": st.tx_frames,
        "tx_errors": st.tx_errors,
        "actuation_ok": st.actuation_ok,
        "actuation_errors": st.actuation_errors,
        "rx_errors": st.rx_errors,
        "nmea_dropped": nmea.iter().map(NmeaOut::dropped).sum::<u64>(),
    });
    if let Some(out) = v4l2 {
        summary["v4l2_frames_written"] = out.finish().context("--v4l2-out")?.into();
    }
    if let Some((w, _)) = writer {
        let dropped = w.dropped();
        let files = w.finish().context("--render-out")?;
        summary["views_written"] = files.len().into();
        summary["views_skipped_busy"] = dropped.into();
    }
    println!("{summary}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn v4l2_size_is_width_x_height_within_the_side_limit() {
        assert_eq!(view_size("400x300").unwrap(), (400, 300));
        assert_eq!(view_size("1280x720").unwrap(), (1280, 720));
        for bad in [
            "400",
            "0x300",
            "400x0",
            "4097x300",
            "x",
            "400x300x2",
            "-1x3",
            "1e3x2",
        ] {
            let e = view_size(bad).unwrap_err().to_string();
            assert!(
                e.contains("--v4l2-size") && e.contains("MAX_V4L2_SIDE_PX"),
                "{bad}: {e}"
            );
        }
    }
}
