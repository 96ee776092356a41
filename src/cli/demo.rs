//! `neat-rt demo`: the main job on an embedded default. The runtime runs in
//! real time against the simulated vehicle (`neat-plant`'s CAN vehicle node)
//! on the in-process virtual bus, on a curved route with a traffic light, with
//! the full task set (control at 20 Hz on absolute deadlines, CAN I/O on
//! tokio, perception thread, logger); then a summary and the report PNGs.
//!
//! Perception (`--perception`):
//! - `model` (default): the NEAT network exported from seeded weights (seed 1,
//!   exported into `--model` when that directory holds no model yet) on the
//!   plant's rendered camera views of the vehicle's current pose
//!   (`neat_plant::render`, through [`crate::views::PlantFrameSource`]), fed
//!   the live speed and route target. Seeded
//!   weights have no driving skill: the demo shows the pipeline's rates,
//!   latencies and supervision, and the car does what the network says (with
//!   seed 1 most light queries vote red, so it holds at standstill, braking).
//!   The network takes ~1 s per frame on 2 cores, so the demo allows results
//!   up to `--max-perception-age-ms` old (default 3x the latency measured on
//!   two warm-up frames; ego-motion compensated).
//! - `scripted`: waypoints and the red light from the route geometry (no
//!   network cost), to show route tracking and the red-light stop.
//!
//! Every `--strip-every-s` seconds of plant time a PNG strip of the three
//! views (left, front, right) is written to `--out` as
//! `strip-t<plant time>s.png`, with the predicted waypoints projected into
//! the front view and the red-light vote drawn on it, and a JSON side file
//! with the pose and the result.

use crate::views::{LastPose, PlantFrameSource, SceneSpec, SeenPose, StripPerception, ViewWriter};
use anyhow::Context;
use neat_can::CanTx;
use neat_plant::can::{NodeConfig, NodeControls, VehicleNode};
use neat_plant::{Plant, PlantConfig, Route, TrafficLight, VehicleParams};
use neat_plant::{RenderPose, Renderer};
use neat_runtime::config::RuntimeConfig;
use neat_runtime::perception::{EgoState, Perceived, PerceptionSource, ScriptedPerception};
use neat_runtime::rt::{monotonic_ns, sleep_until_ns, RtPolicy};
use neat_runtime::ModelPerception;
use neat_runtime::{realtime, startup};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

mod driver;
use driver::*;

/// Arguments of `neat-rt demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Simulated drive length, seconds (real time).
    #[arg(long, default_value_t = 40.0)]
    pub seconds: f64,
    /// Output directory (telemetry, log, report PNGs).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Perception: `model` (seeded NEAT network) or `scripted` (route geometry).
    #[arg(long, default_value = "model")]
    pub perception: String,
    /// Model directory; a seeded model (seed 1) is exported there if it holds none.
    /// Default: `<out>/model-seed1`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Threads of the network's executor.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Oldest perception result the controller uses, ms (default: 3x the
    /// network's warm-up latency, 1-10 s, for `model`; the runtime default
    /// 250 for `scripted`).
    #[arg(long)]
    pub max_perception_age_ms: Option<f64>,
    /// Seconds of plant time between PNG strips of the camera views with
    /// the perception result drawn on them (0: none).
    #[arg(long, default_value_t = 5.0)]
    pub strip_every_s: f64,
}

/// The demo's route.
pub const DEMO_ROUTE: &str = "straight:60,left:25:90,straight:150";
/// The demo's traffic light.
pub const DEMO_LIGHT: &str = "45@red:12,green:1000";

/// The seeded model for the demo: `dir` if it holds a manifest of this
/// format, else exported there (an export of an older format is replaced).
fn ensure_seeded_model(dir: &std::path::Path) -> anyhow::Result<()> {
    if dir.join("manifest.json").is_file() {
        match neat_models::Manifest::load(dir) {
            Err(e @ neat_models::ManifestError::Format { .. }) => {
                println!("{e}: exporting it again");
            }
            _ => return Ok(()),
        }
    }
    println!(
        "exporting the seeded NEAT model (seed 1) to {}",
        dir.display()
    );
    let cfg = neat_models::NeatConfig::default();
    neat_export::export::export_from(
        &neat_export::export::WeightsInput::Seed(1),
        &cfg,
        dir,
        neat_export::ExportOptions::default(),
    )
    .with_context(|| format!("exporting the seeded model to {}", dir.display()))?;
    Ok(())
}

/// Runs `neat-rt demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 1.0 && args.seconds <= 600.0) {
        anyhow::bail!("--seconds {}: must be in (1, 600]", args.seconds);
    }
    let use_model = match args.perception.as_str() {
        "model" => true,
        "scripted" => false,
        other => anyhow::bail!("--perception {other}: expected `model` or `scripted`"),
    };
    let strip_every_ns = if args.strip_every_s == 0.0 {
        None
    } else {
        let every = super::args::duration_s("--strip-every-s", args.strip_every_s)?;
        Some(u64::try_from(every.as_nanos()).unwrap_or(u64::MAX).max(1))
    };
    // The network's executor threads inherit the perception thread's
    // affinity, so it is pinned only when it runs single-threaded.
    let perception_cpu = (!use_model || args.threads <= 1).then_some(1);
    // The network is loaded (and exported if missing) before the vehicle's clock starts.
    let (engine, warm) = if use_model {
        let dir = args
            .model
            .clone()
            .unwrap_or_else(|| args.out.join("model-seed1"));
        ensure_seeded_model(&dir)?;
        let t0 = std::time::Instant::now();
        let mut engine = startup::load_perception(&dir, args.threads, perception_cpu)
            .with_context(|| format!("loading the model {}", dir.display()))?;
        println!(
            "model              {} loaded in {:.1} s ({} attention iterations, {} thread(s))",
            dir.display(),
            t0.elapsed().as_secs_f64(),
            engine.config().attention_iters,
            args.threads
        );
        println!("tuning             {}", engine.tuning().describe());
        let warm = startup::warm_up(&mut engine)?;
        (Some(engine), Some(warm))
    } else {
        (None, None)
    };
    let controller = engine
        .as_ref()
        .map(|e| e.config().controller)
        .unwrap_or_default();
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let route = Route::parse_spec(DEMO_ROUTE)?;
    let light = TrafficLight::parse_spec(DEMO_LIGHT)?;
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        route,
        Some(light),
    )?;
    let renderer = Arc::new(Renderer::for_plant(&plant)?);
    let start_us = monotonic_ns() / 1000;
    let node = Arc::new(Mutex::new(VehicleNode::new(
        plant,
        NodeConfig::default(),
        start_us,
    )));
    let controls = Arc::new(NodeControls::default());
    controls.engage_request.store(false, Ordering::SeqCst);

    let mut cfg = RuntimeConfig::default();
    cfg.can.transport = "virtual".into();
    cfg.perception.mode = if use_model { "model" } else { "scripted" }.into();
    if let Some(age) = args.max_perception_age_ms {
        cfg.control.max_perception_age_ms = age;
        if let Some(w) = &warm {
            startup::check_perception_age(age, w).context("--max-perception-age-ms")?;
        }
    } else if let Some(w) = &warm {
        let warm_latency_ms = w.slowest_ms;
        // A result is used until the next one lands: age up to about two
        // frame latencies. Allow 3x the warm-up latency (1..10 s), so the
        // demo shows the pipeline rather than a stale-perception stop on a
        // slow machine; a car would configure a measured, fixed limit.
        cfg.control.max_perception_age_ms = (3.0 * warm_latency_ms).clamp(1000.0, 10_000.0).ceil();
        println!(
            "perception warm-up {:.0} ms per frame: max perception age {} ms",
            warm_latency_ms, cfg.control.max_perception_age_ms
        );
    }
    // The watchdog is never shorter than the freshness limit it backs up.
    cfg.perception.watchdog_ms = cfg
        .perception
        .watchdog_ms
        .max(cfg.control.max_perception_age_ms);
    cfg.logging.telemetry = Some(args.out.join("telemetry.bin"));
    cfg.logging.log = Some(args.out.join("rt.log"));
    cfg.validate()?;
    neat_runtime::recorder::preflight(&cfg.logging)?;
    let ticks = (args.seconds * 1e3 / cfg.control.period_ms) as u64;
    let mut opts = startup::options_from_config(&cfg, controller, Some(ticks), None);
    opts.perception_min_period_ns = 50_000_000;
    // Ask for real-time scheduling; refusals are warnings.
    opts.rt_control = RtPolicy {
        fifo_priority: 80,
        cpu: Some(0),
        mlockall: true,
    };
    opts.rt_perception = RtPolicy {
        fifo_priority: 0,
        cpu: perception_cpu,
        mlockall: false,
    };
    realtime::install_signal_handlers()?;

    let bus = neat_can::VirtualBus::new(4096);
    let (mut vtx, mut vrx) = bus.open(&[], false);
    let stop = Arc::new(AtomicBool::new(false));
    let lateral = Arc::new(Mutex::new(Vec::<f64>::new()));
    let vehicle = {
        let (node, controls, stop, lateral) = (
            node.clone(),
            controls.clone(),
            stop.clone(),
            lateral.clone(),
        );
        std::thread::Builder::new()
            .name("demo-vehicle".into())
            .spawn(move || {
                // The simulated vehicle stands in for ECUs with their own
                // hardware: real-time priority below the control task, so a
                // busy machine does not starve it into input timeouts.
                let _ = neat_runtime::rt::apply_realtime(
                    &RtPolicy {
                        fifo_priority: 70,
                        cpu: None,
                        mlockall: false,
                    },
                    "demo vehicle",
                );
                let t0 = monotonic_ns();
                let mut k = 0u64;
                let mut driver = Driver::default();
                while !stop.load(Ordering::SeqCst) {
                    k += 1;
                    sleep_until_ns(t0 + k * 5_000_000);
                    let now_us = monotonic_ns() / 1000;
                    let mut n = node.lock().unwrap_or_else(|e| e.into_inner());
                    let shown = n.last_command().map(|c| c.state);
                    controls
                        .engage_request
                        .store(driver.engage(k, shown), Ordering::SeqCst);
                    while let Some(ev) = vrx.try_recv() {
                        match ev {
                            Ok(neat_can::RxEvent::Frame(f)) => n.receive(&f, now_us),
                            _ => n.note_rx_error(),
                        }
                    }
                    n.poll(now_us, &controls, |f| vtx.try_send(f).map(|_| ()));
                    if k.is_multiple_of(20) {
                        lateral
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(n.plant().tracking().lateral_error_m);
                    }
                }
            })?
    };
    // The pose of the frame perception last ran on, for the strips.
    let last_pose: LastPose = Arc::new(Mutex::new(None));
    let mut perception: Box<dyn PerceptionSource> = match engine {
        Some(engine) => Box::new(ModelPerception::new(
            engine,
            Box::new(PlantFrameSource::new(
                node.clone(),
                renderer.clone(),
                last_pose.clone(),
            )),
        )),
        None => {
            let (n2, last) = (node.clone(), last_pose.clone());
            Box::new(ScriptedPerception::new(move |_ego: &EgoState| {
                let n = n2.lock().unwrap_or_else(|e| e.into_inner());
                let s = n.plant().scripted();
                *last.lock().unwrap_or_else(|e| e.into_inner()) = Some(SeenPose {
                    time_ns: n.plant().time_ns(),
                    pose: RenderPose::of(n.plant()),
                });
                Perceived::Ok {
                    waypoints: s.waypoints,
                    red_light: s.red_light,
                }
            }))
        }
    };
    let writer = match strip_every_ns {
        Some(every_ns) => {
            let scene = SceneSpec {
                route: DEMO_ROUTE.into(),
                light: Some(DEMO_LIGHT.into()),
            };
            let w = ViewWriter::spawn(renderer, scene, &args.out)?;
            perception = Box::new(StripPerception::new(
                perception,
                last_pose,
                w.submitter(),
                every_ns,
            ));
            Some(w)
        }
        None => None,
    };
    println!(
        "neat-rt demo: {} s on the virtual bus, route 60 m straight + 90 deg turn (r 25 m) + 150 m, red light at 45 m for 12 s, perception {} (max age {} ms)",
        args.seconds, args.perception, cfg.control.max_perception_age_ms
    );
    let b2 = bus.clone();
    let summary = realtime::run(&opts, move || Ok(b2.open(&[], true)), perception)?;
    stop.store(true, Ordering::SeqCst);
    let _ = vehicle.join();
    super::run::print_summary(&summary, opts.params.period_ns);
    let recs = neat_runtime::telemetry::read_file(&args.out.join("telemetry.bin"))?;
    print_perception_stats(&recs, opts.params.period_ns);
    let n = node.lock().unwrap_or_else(|e| e.into_inner());
    let tr = n.plant().tracking();
    let lat = lateral.lock().unwrap_or_else(|e| e.into_inner());
    let max_lat = lat.iter().skip(40).fold(0.0f64, |m, v| m.max(v.abs()));
    println!(
        "vehicle            progress {:.1} m of the route, speed {:.2} m/s, max |lateral error| {:.2} m (after the first 2 s)",
        tr.progress_m, tr.speed_mps, max_lat
    );
    for f in super::report::write_report(&recs, &args.out)? {
        println!("wrote {}", f.display());
    }
    if let Some(w) = writer {
        let dropped = w.dropped();
        let strips = w.finish().context("writing the view strips")?;
        println!(
            "view strips        {} written to {} ({} skipped: writer busy)",
            strips.len(),
            args.out.display(),
            dropped
        );
    }
    Ok(())
}
