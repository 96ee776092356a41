//! `neat-rt run --config neat.toml`: the real-time runtime on a vehicle bus.
//!
//! Loads and validates the config, the model (or scripted perception), opens
//! the CAN interface, then runs the task set (control, CAN I/O, perception,
//! logger) until a shutdown signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) or
//! `--ticks`; it then sends safe-stop frames for at least 3 periods and
//! exits 0, or 6 when the vehicle was in a safe stop for a fault ([`crate::exit`]).
//! A dying task ends the run the same way, with exit 7. Prints a summary
//! with the control loop's wake-up latency (min/p50/p99/p99.9/max).
//!
//! HIL fault injection: with `NEAT_RT_INJECT_PANIC=task[@tick]` in the
//! environment (task `control`, `can_io`, `perception` or `logger`) that task
//! panics at control tick `tick`, or on SIGUSR1 (`neat_runtime::PanicInjection`);
//! unset, nothing is armed.

use crate::exit;
use anyhow::Context;
use neat_runtime::config::RuntimeConfig;
use neat_runtime::perception::{EgoState, Perceived, PerceptionSource, ScriptedPerception};
use neat_runtime::realtime::{self, RunOptions, RunSummary};
use neat_runtime::{ModelPerception, PanicInjection, RuntimeError};
use std::path::PathBuf;

mod summary;
pub use summary::*;

/// Arguments of `neat-rt run`.
#[derive(clap::Args)]
pub struct Args {
    /// Runtime configuration (TOML).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many control ticks (then safe stop and exit).
    #[arg(long)]
    pub ticks: Option<u64>,
    /// Print the configuration in force as TOML and exit: the `--config`
    /// file's values (validated), or every built-in default.
    #[arg(long)]
    pub print_config: bool,
}

/// Straight-road scripted waypoints: four points ahead spaced for the cruise
/// speed at NEAT's 0.5 s step, red light in a time window after start.
pub fn straight_script(
    cruise_mps: f32,
    red: Option<(f64, f64)>,
    start_ns: u64,
) -> impl FnMut(&EgoState) -> Perceived + Send {
    move |ego| {
        let t_s = ego.now_ns.saturating_sub(start_ns) as f64 * 1e-9;
        let red_light = red.is_some_and(|(a, b)| t_s >= a && t_s < b);
        let mut waypoints = neat_models::Waypoints::new();
        for i in 1..=4 {
            let _ = waypoints.push([0.0, -cruise_mps * 0.5 * i as f32]);
        }
        Perceived::Ok {
            waypoints,
            red_light,
        }
    }
}

/// Loads the network on a thread pinned to `cpu` (`None`: unpinned), so that
/// the split encoder's workers it starts inherit the pin and stay off the
/// control core.
pub fn load_perception(
    dir: &std::path::Path,
    threads: usize,
    cpu: Option<usize>,
) -> Result<neat_perception::Perception, neat_perception::PerceptionError> {
    neat_runtime::rt::on_cpu(cpu, "perception load", || {
        neat_perception::Perception::load(
            dir,
            neat_perception::PerceptionOptions {
                threads,
                ..Default::default()
            },
        )
    })
}

/// Frame times of the network's warm-up, ms.
#[derive(Debug, Clone, Copy)]
pub struct WarmUp {
    /// The fastest warm-up frame.
    pub fastest_ms: f64,
    /// The slowest warm-up frame (the first: caches, first allocations).
    pub slowest_ms: f64,
}

/// Runs two frames of a synthetic source through the network before the
/// loop starts (first allocations, caches), times them, and resets the plan
/// grid so the run starts as if nothing had been seen.
pub fn warm_up(engine: &mut neat_perception::Perception) -> anyhow::Result<WarmUp> {
    use neat_perception::FrameSource;
    let mut src = neat_perception::SyntheticSource::new(400, 300, None);
    let mut frame = neat_perception::CameraFrame::blank(400, 300);
    let (mut fastest_ms, mut slowest_ms) = (f64::INFINITY, 0.0f64);
    for _ in 0..2 {
        src.next_frame(&mut frame)?;
        let t0 = std::time::Instant::now();
        engine.run(&frame).context("perception warm-up frame")?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        fastest_ms = fastest_ms.min(ms);
        slowest_ms = slowest_ms.max(ms);
    }
    engine.reset();
    Ok(WarmUp {
        fastest_ms,
        slowest_ms,
    })
}

/// Refuses a freshness limit that no result can meet: a result is at least
/// one frame old when it lands, so with `control.max_perception_age_ms`
/// below the fastest warm-up frame every result would be stale and the
/// vehicle would never leave the safe stop.
pub fn check_perception_age(limit_ms: f64, warm: &WarmUp) -> anyhow::Result<()> {
    if warm.fastest_ms > limit_ms {
        return Err(exit::coded(
            exit::CONFIG,
            format!(
                "control.max_perception_age_ms = {limit_ms} ms is shorter than one perception frame on \
                 this machine ({:.0} ms, the fastest of two warm-up frames): every result would arrive \
                 stale and the vehicle would stay in safe stop; raise the limit or give perception \
                 more threads or faster compute",
                warm.fastest_ms
            ),
        ));
    }
    Ok(())
}

/// Opens the cameras of `[cameras]`. A camera missing at start is a counted
/// fault (safe stop until it is back), not a refusal; a device that refuses
/// the configured format is a configuration error.
fn open_cameras(cfg: &RuntimeConfig) -> anyhow::Result<neat_cameras::V4l2Source> {
    neat_cameras::V4l2Source::open(&cfg.cameras, false)
        .map_err(|e| exit::coded(exit::CONFIG, e.to_string()))
}

/// Builds the configured perception source.
pub fn perception_from_config(
    cfg: &RuntimeConfig,
) -> anyhow::Result<(Box<dyn PerceptionSource>, neat_models::ControllerConfig)> {
    let p = &cfg.perception;
    let mut controller = neat_models::ControllerConfig::default();
    let src: Box<dyn PerceptionSource> = match p.mode.as_str() {
        "scripted" => {
            let red = p.scripted_red_from_s.zip(p.scripted_red_to_s);
            let script =
                straight_script(p.scripted_speed_mps, red, neat_runtime::rt::monotonic_ns());
            if p.source == "v4l2" {
                // Camera bring-up: the cameras are read and supervised, the
                // waypoints scripted.
                let cams = open_cameras(cfg)?;
                let status = Some(cams.status());
                Box::new(neat_runtime::ScriptedOnFrames::new(
                    Box::new(cams),
                    script,
                    status,
                ))
            } else {
                Box::new(ScriptedPerception::new(script))
            }
        }
        _ => {
            // A multi-threaded engine is left unpinned: its executor threads should spread.
            let cpu = cfg.realtime.perception.cpu.filter(|_| p.threads <= 1);
            let mut engine = load_perception(&p.model_dir, p.threads, cpu)
                .with_context(|| format!("perception.model_dir {}", p.model_dir.display()))?;
            let warm = warm_up(&mut engine)?;
            check_perception_age(cfg.control.max_perception_age_ms, &warm)?;
            controller = engine.config().controller;
            let mut camera_status = None;
            let source: Box<dyn neat_perception::FrameSource + Send> = if p.source == "synthetic" {
                Box::new(neat_perception::SyntheticSource::new(400, 300, None))
            } else if p.source == "v4l2" {
                let cams = open_cameras(cfg)?;
                camera_status = Some(cams.status());
                Box::new(cams)
            } else {
                // The frames the recording holds: once they are used up the
                // perception task ends and the results go stale.
                let route = std::path::Path::new(&p.source);
                let source = neat_perception::DatasetSource::recorded_frames(route)
                    .and_then(|frames| neat_perception::DatasetSource::open(route, frames))
                    .map_err(|e| {
                        exit::coded(exit::CONFIG, format!("perception.source {}: {e}", p.source))
                    })?;
                Box::new(source)
            };
            Box::new(ModelPerception::new(engine, source).with_camera_status(camera_status))
        }
    };
    if let Some(path) = &p.neat_config {
        controller = neat_models::NeatConfig::from_file(path)
            .with_context(|| format!("perception.neat_config {}", path.display()))?
            .controller;
    }
    // The control task repairs an invalid configuration rather than fail in
    // the loop; refuse one here, before anything runs, with the field named.
    neat_control::NeatController::try_new(&controller, Default::default())
        .map_err(|e| exit::coded(exit::CONFIG, format!("controller configuration: {e}")))?;
    Ok((src, controller))
}

/// The GNSS route planning of `[route]` (`None` with `source = "can"`):
/// the route file read and checked, the official planner over it.
pub fn gnss_from_config(cfg: &RuntimeConfig) -> anyhow::Result<Option<realtime::GnssOptions>> {
    let r = &cfg.route;
    let Some(path) = r
        .file
        .as_ref()
        .filter(|_| r.source == neat_route::RouteSource::Gnss)
    else {
        return Ok(None);
    };
    let route = neat_route::read_route_file(path)
        .map_err(|e| exit::coded(exit::CONFIG, format!("route.file: {e}")))?;
    let planner = neat_route::RoutePlanner::official(&route)
        .map_err(|e| exit::coded(exit::CONFIG, format!("route.file {}: {e}", path.display())))?;
    Ok(Some(realtime::GnssOptions {
        gpsd: r.gpsd.clone(),
        planner,
        limits: neat_runtime::gnss::GnssLimits {
            max_fix_age_ns: r.max_fix_age_ms.saturating_mul(1_000_000),
            max_off_route_m: r.max_off_route_m as f32,
        },
    }))
}

/// Run options from a config.
pub fn options_from_config(
    cfg: &RuntimeConfig,
    controller: neat_models::ControllerConfig,
    ticks: Option<u64>,
    inject_panic: Option<PanicInjection>,
) -> RunOptions {
    RunOptions {
        params: cfg.control_params(),
        controller,
        rt_control: cfg.realtime.control,
        rt_perception: cfg.realtime.perception,
        cpu_latency_max_us: cfg.cpu_latency_max_us(),
        perception_min_period_ns: (cfg.perception.min_period_ms * 1e6) as u64,
        perception_watchdog_ns: cfg.perception_watchdog_ns(),
        inject_panic,
        exit_safe_stop_periods: cfg.control.exit_safe_stop_periods,
        max_ticks: ticks,
        telemetry_path: cfg.logging.telemetry.clone(),
        log_path: cfg.logging.log.clone(),
        recording: recording_options(cfg),
    }
}

/// The recorder's options. The CAN log names the configured interface, or
/// `virtual` for the in-process bus, which echoes a node's own frames.
pub fn recording_options(cfg: &RuntimeConfig) -> neat_runtime::recorder::RecordingOptions {
    let virtual_bus = cfg.can.transport == "virtual";
    let iface = if virtual_bus {
        "virtual"
    } else {
        cfg.can.interface.as_str()
    };
    neat_runtime::recorder::RecordingOptions::from_config(&cfg.logging, iface, virtual_bus)
}

/// Runs `neat-rt run`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = match &args.config {
        Some(p) => RuntimeConfig::from_file(p)?,
        None if args.print_config => RuntimeConfig::default(),
        None => {
            return Err(exit::coded(
                exit::USAGE,
                "`--config FILE` is required (see `neat-rt run --print-config`)",
            ))
        }
    };
    if args.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    // Before the model load, so that a signal during it still ends in the
    // safe-stop periods (the loop then stops at its first tick).
    realtime::install_signal_handlers().context("installing the shutdown signal handlers")?;
    let inject_panic = PanicInjection::from_env().map_err(anyhow::Error::msg)?;
    if let Some(i) = &inject_panic {
        neat_runtime::supervise::install_injection_trigger()
            .context("installing the SIGUSR1 trigger of the fault injection")?;
        tracing::warn!(
            task = %i.task,
            at_tick = ?i.at_tick,
            "HIL fault injection armed ({}): the task panics at that tick or on SIGUSR1",
            PanicInjection::ENV
        );
    }
    cfg.check_realtime_required()?;
    neat_runtime::recorder::preflight(&cfg.logging)?;
    let gnss = gnss_from_config(&cfg)?;
    let (src, controller) = perception_from_config(&cfg)?;
    let opts = options_from_config(&cfg, controller, args.ticks, inject_panic);
    // READY=1 and watchdog keep-alives while the control task ticks (under systemd).
    let _service = neat_runtime::notify::ServiceNotify::start_from_env()?;
    let summary = match cfg.can.transport.as_str() {
        "virtual" => {
            let bus = neat_can::VirtualBus::new(1024);
            realtime::run_with_gnss(&opts, gnss, move || Ok(bus.open(&[], true)), src)
        }
        _ => {
            let iface = cfg.can.interface.clone();
            realtime::run_with_gnss(
                &opts,
                gnss,
                move || {
                    neat_can::socketcan_bus::open(
                        &neat_can::socketcan_bus::SocketCanConfig::for_node(
                            &iface,
                            neat_can::Node::Neat,
                        ),
                    )
                },
                src,
            )
        }
    }
    .map_err(|e| match e {
        RuntimeError::Bus(_) => {
            anyhow::Error::new(e).context(format!("can.interface {}", cfg.can.interface))
        }
        e => anyhow::Error::new(e),
    })?;
    print_summary(&summary, opts.params.period_ns);
    if let Some(faults) = summary.ended_in_fault {
        return Err(exit::coded(
            exit::FAULT_STOP,
            format!("the run ended in a safe stop for a fault ({faults})"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perception_age_limit_below_one_frame_is_refused_by_name() {
        let warm = WarmUp {
            fastest_ms: 412.0,
            slowest_ms: 530.0,
        };
        assert!(check_perception_age(500.0, &warm).is_ok());
        let e = check_perception_age(250.0, &warm).unwrap_err().to_string();
        assert!(e.contains("control.max_perception_age_ms = 250 ms"), "{e}");
        assert!(e.contains("412 ms"), "{e}");
    }
}
