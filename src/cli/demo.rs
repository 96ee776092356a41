//! `neat-rt demo`: the runtime in real time against the simulated vehicle
//! (`neat-plant`'s CAN vehicle node) on the in-process virtual bus: a curved
//! route with a traffic light, scripted perception from the route geometry
//! (waypoints and red light; the network's cost is left out so the 2-core demo
//! holds its rates), the full task set (control at 20 Hz on absolute
//! deadlines, CAN I/O on tokio, perception thread, logger), then a summary
//! and the report PNGs.
//!
//! Not yet: running the seeded NEAT model as the perception stage
//! (`--perception model`); see the report of issue 6/7.

use anyhow::Context;
use neat_can::CanTx;
use neat_plant::can::{NodeConfig, NodeControls, VehicleNode};
use neat_plant::{Plant, PlantConfig, Route, TrafficLight, VehicleParams};
use neat_runtime::config::RuntimeConfig;
use neat_runtime::perception::{EgoState, Perceived, ScriptedPerception};
use neat_runtime::realtime;
use neat_runtime::rt::{monotonic_ns, sleep_until_ns, RtPolicy};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Arguments of `neat-rt demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Simulated drive length, seconds (real time).
    #[arg(long, default_value_t = 40.0)]
    pub seconds: f64,
    /// Output directory (telemetry, log, report PNGs).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
}

/// Runs `neat-rt demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 1.0 && args.seconds <= 600.0) {
        anyhow::bail!("--seconds {}: must be in (1, 600]", args.seconds);
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let route = Route::parse_spec("straight:60,left:25:90,straight:150")?;
    let light = TrafficLight::parse_spec("45@red:12,green:1000")?;
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        route,
        Some(light),
    )?;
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
    cfg.perception.mode = "scripted".into();
    cfg.logging.telemetry = Some(args.out.join("telemetry.bin"));
    cfg.logging.log = Some(args.out.join("rt.log"));
    cfg.validate()?;
    let ticks = (args.seconds * 1e3 / cfg.control.period_ms) as u64;
    let mut opts = super::run::options_from_config(
        &cfg,
        neat_models::ControllerConfig::default(),
        Some(ticks),
    );
    opts.perception_min_period_ns = 50_000_000;
    // Ask for real-time scheduling; refusals are warnings.
    opts.rt_control = RtPolicy {
        fifo_priority: 80,
        cpu: Some(0),
        mlockall: true,
    };
    opts.rt_perception = RtPolicy {
        fifo_priority: 0,
        cpu: Some(1),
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
                let t0 = monotonic_ns();
                let mut k = 0u64;
                while !stop.load(Ordering::SeqCst) {
                    k += 1;
                    sleep_until_ns(t0 + k * 5_000_000);
                    let now_us = monotonic_ns() / 1000;
                    // The driver presses engage after 1 s.
                    controls.engage_request.store(k >= 200, Ordering::SeqCst);
                    let mut n = node.lock().unwrap_or_else(|e| e.into_inner());
                    while let Some(ev) = vrx.try_recv() {
                        match ev {
                            Ok(neat_can::RxEvent::Frame(f)) => n.receive(&f, now_us),
                            _ => n.note_rx_error(),
                        }
                    }
                    n.poll(now_us, &controls, |f| vtx.try_send(f).map(|_| ()));
                    if k % 20 == 0 {
                        lateral
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(n.plant().tracking().lateral_error_m);
                    }
                }
            })?
    };
    let n2 = node.clone();
    let perception = ScriptedPerception::new(move |_ego: &EgoState| {
        let s = n2
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .plant()
            .scripted();
        Perceived::Ok {
            waypoints: s.waypoints,
            red_light: s.red_light,
        }
    });
    println!("neat-rt demo: {} s on the virtual bus, route 60 m straight + 90 deg turn (r 25 m) + 150 m, red light at 45 m for 12 s", args.seconds);
    let b2 = bus.clone();
    let summary = realtime::run(&opts, move || Ok(b2.open(&[], true)), perception)?;
    stop.store(true, Ordering::SeqCst);
    let _ = vehicle.join();
    super::run::print_summary(&summary, opts.params.period_ns);
    let n = node.lock().unwrap_or_else(|e| e.into_inner());
    let tr = n.plant().tracking();
    let lat = lateral.lock().unwrap_or_else(|e| e.into_inner());
    let max_lat = lat.iter().skip(40).fold(0.0f64, |m, v| m.max(v.abs()));
    println!(
        "vehicle            progress {:.1} m of the route, speed {:.2} m/s, max |lateral error| {:.2} m (after the first 2 s)",
        tr.progress_m, tr.speed_mps, max_lat
    );
    let recs = neat_runtime::telemetry::read_file(&args.out.join("telemetry.bin"))?;
    for f in super::report::write_report(&recs, &args.out)? {
        println!("wrote {}", f.display());
    }
    Ok(())
}
