//! Running a scenario: the runtime in process or as a child, the vehicle,
//! the recorder and the script, repeated only on a guest stall.

use super::*;

pub fn runtime_options(ticks: u64, telemetry: &Path) -> RunOptions {
    let mut cfg = RuntimeConfig::default();
    cfg.can.transport = "socketcan".into();
    cfg.perception.mode = "scripted".into();
    // The lockstep fault tests' setting: one bad frame is a fault.
    cfg.inputs.max_consecutive_errors = 1;
    cfg.validate().expect("test runtime config");
    RunOptions {
        params: cfg.control_params(),
        controller: neat_models::ControllerConfig::default(),
        // The configured priorities, but no core pinning: in a TCG guest the
        // host deschedules single vCPUs for up to hundreds of ms, and a
        // pinned thread cannot move to the other vCPU meanwhile.
        rt_control: neat_runtime::rt::RtPolicy {
            cpu: None,
            ..cfg.realtime.control
        },
        rt_perception: neat_runtime::rt::RtPolicy {
            cpu: None,
            ..cfg.realtime.perception
        },
        // The configured request (the guest's own power management).
        cpu_latency_max_us: cfg.cpu_latency_max_us(),
        // Scripted perception at the control rate (the model's rate on the
        // vehicle computer is lower; the age check covers that).
        perception_min_period_ns: 50_000_000,
        perception_watchdog_ns: cfg.perception_watchdog_ns(),
        inject_panic: None,
        exit_safe_stop_periods: cfg.control.exit_safe_stop_periods,
        max_ticks: Some(ticks),
        telemetry_path: Some(telemetry.to_path_buf()),
        log_path: None,
        recording: Default::default(),
    }
}

pub fn runtime_in_process(
    bus: &Bus,
    opts: &RunOptions,
    gnss: Option<realtime::GnssOptions>,
    perception: impl PerceptionSource + 'static,
) -> RunSummary {
    match bus {
        Bus::Vcan(iface) => {
            let iface = iface.clone();
            realtime::run_with_gnss(
                opts,
                gnss,
                move || {
                    neat_can::socketcan_bus::open(
                        &neat_can::socketcan_bus::SocketCanConfig::for_node(
                            &iface,
                            neat_can::Node::Neat,
                        ),
                    )
                },
                perception,
            )
        }
        Bus::Virtual(b) => {
            let b = b.clone();
            realtime::run_with_gnss(opts, gnss, move || Ok(b.open(&[], true)), perception)
        }
    }
    .expect("realtime::run")
}

/// Runs a scenario: up to [`MAX_ATTEMPTS`] attempts, repeating only an
/// attempt whose precondition window (engagement to `quiet_until`, or the
/// whole run) shows a guest stall; each discarded attempt is reported with
/// its numbers. A script failure in an unspoiled attempt fails the test.
pub fn run_scenario(setup: Setup, script: impl Fn(&Ctl) + Sync) -> Outcome {
    let mut stalls = Vec::new();
    for attempt in 1..=MAX_ATTEMPTS {
        let (o, failure) = run_attempt(setup, &script);
        let until = setup
            .quiet_until
            .and_then(|m| o.marks.get(m).map(|x| x.1))
            .unwrap_or(o.log.span_us().1);
        let from = o.marks.get("engaged").map_or(o.log.span_us().0, |x| x.1);
        let stall = match o.largest_gap(setup.stall_ref_id, from, until) {
            Some((gap, at)) if gap > STALL_US => Some(format!(
                "frames {:#x} silent {:.1} ms at {:+.2} s after engaging",
                setup.stall_ref_id,
                gap as f64 / 1e3,
                (at as f64 - from as f64) * 1e-6
            )),
            _ => o
                .runtime_stall(setup.quiet_until)
                .or_else(|| o.bus_stall(setup.quiet_until)),
        };
        match stall {
            Some(stall) => {
                let what = format!(
                    "attempt {attempt}: guest stall, {stall}{}",
                    if failure.is_some() {
                        " (script failed)"
                    } else {
                        ""
                    }
                );
                report(&format!("{}: {what}; discarded", setup.name));
                o.report_timing();
                stalls.push(what);
            }
            _ => {
                if let Some(e) = failure {
                    std::panic::resume_unwind(e);
                }
                if attempt > 1 {
                    report(&format!(
                        "{}: attempt {attempt} used ({} discarded)",
                        setup.name,
                        attempt - 1
                    ));
                }
                return o;
            }
        }
    }
    panic!(
        "{}: the guest stalled in every attempt (it cannot hold the 20 ms input cycle; host overloaded?): {}",
        setup.name,
        stalls.join("; ")
    );
}

/// One attempt: recorder, vehicle, runtime, and `script` (the driver and the
/// fault injection) on its own thread. Returns the outcome and the script's
/// panic, if any.
pub fn run_attempt(
    setup: Setup,
    script: &(impl Fn(&Ctl) + Sync),
) -> (Outcome, Option<Box<dyn std::any::Any + Send>>) {
    count_panics();
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Counted per scenario (an earlier failing test panicked on purpose).
    PANICS.store(0, Ordering::SeqCst);
    let bus = Bus::from_env();
    let dir = tempfile::tempdir().expect("temp dir");
    let offset_us = clock_offset_us();
    let recorder = Recorder::start(&bus, dir.path());

    let route = Route::parse_spec(setup.route).expect("route spec");
    let light = setup
        .light
        .map(|l| TrafficLight::parse_spec(l).expect("light spec"));
    let mut plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        route,
        light,
    )
    .expect("plant");
    if setup.start_offset_m != 0.0 {
        // The route starts at the origin heading +y: +x is to the right.
        let mut st = *plant.state();
        st.position_m.x += setup.start_offset_m;
        plant.set_state(st);
    }
    let gnss = setup
        .gnss
        .then(|| GnssBench::start(dir.path(), plant.route()));
    let node = VehicleNode::new(plant, NodeConfig::default(), monotonic_ns() / 1000);

    let ctl = Ctl {
        bus: bus.clone(),
        controls: Arc::new(NodeControls::default()),
        snapshot: Arc::new(Mutex::new(Snapshot::default())),
        perception: Arc::new(PerceptionCtl::default()),
        marks: Mutex::new(HashMap::new()),
        done: AtomicBool::new(false),
        child_pid: AtomicU32::new(0),
        child_exit: Mutex::new(None),
        gnss_stop: AtomicBool::new(false),
        gnss_last_fix_us: AtomicU64::new(0),
    };
    if gnss.is_some() {
        // The route target comes from GNSS only.
        NodeControls::set(&ctl.controls.mute, MSG_ROUTE_TARGET, true);
    }
    let vstop = Arc::new(AtomicBool::new(false));
    let vehicle = {
        let (controls, snapshot, vstop, bus) = (
            ctl.controls.clone(),
            ctl.snapshot.clone(),
            vstop.clone(),
            bus.clone(),
        );
        std::thread::Builder::new()
            .name("hil-vehicle".into())
            .spawn(move || match bus {
                Bus::Vcan(iface) => drive_vehicle(
                    || {
                        neat_can::socketcan_bus::open(
                            &neat_can::socketcan_bus::SocketCanConfig::new(&iface)
                                .with_filters_for([&ACTUATION]),
                        )
                    },
                    node,
                    &controls,
                    &snapshot,
                    &vstop,
                ),
                Bus::Virtual(b) => drive_vehicle(
                    || Ok(b.open(&[IdFilter::standard_and_mixups(ACTUATION.id)], false)),
                    node,
                    &controls,
                    &snapshot,
                    &vstop,
                ),
            })
            .expect("spawn vehicle")
    };
    ctl.wait("first vehicle poll", Duration::from_secs(10), |s| {
        s.scripted.is_some()
    });

    let telemetry_path = dir.path().join("telemetry.bin");
    let mut child_output = String::new();
    let summary = std::thread::scope(|s| {
        let ctl = &ctl;
        if let Some(g) = &gnss {
            s.spawn(move || g.feed(ctl));
        }
        let script = s.spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| script(ctl)));
            // End an injected perception stall: the runtime joins its
            // perception thread before it returns.
            ctl.perception.mode.store(PERC_OK, Ordering::SeqCst);
            if let Err(e) = r {
                std::panic::resume_unwind(e);
            }
        });
        let summary = match setup.runtime {
            RuntimeMode::InProcess { ticks } => {
                let opts = runtime_options(ticks, &telemetry_path);
                let gnss = gnss.as_ref().map(GnssBench::options);
                let sum = match setup.cameras {
                    None => runtime_in_process(
                        &bus,
                        &opts,
                        gnss,
                        scripted_perception(ctl.snapshot.clone(), ctl.perception.clone()),
                    ),
                    Some(cameras) => runtime_in_process(
                        &bus,
                        &opts,
                        gnss,
                        camera_perception(&cameras(), ctl.snapshot.clone(), ctl.perception.clone()),
                    ),
                };
                ctl.done.store(true, Ordering::SeqCst);
                ctl.perception.done.store(true, Ordering::SeqCst);
                Some(sum)
            }
            RuntimeMode::Child => {
                let Bus::Vcan(iface) = &bus else {
                    panic!(
                        "{}: needs vcan (a child process cannot join the in-process bus)",
                        setup.name
                    )
                };
                let cfg = dir.path().join("neat.toml");
                std::fs::write(
                    &cfg,
                    format!(
                        "[can]\ntransport = \"socketcan\"\ninterface = \"{iface}\"\n\n\
                         [perception]\nmode = \"scripted\"\nmin_period_ms = 50.0\nscripted_speed_mps = 4.0\n"
                    ),
                )
                .expect("write config");
                let out = dir.path().join("child.out");
                let mut cmd = Command::new(env!("CARGO_BIN_EXE_neat-rt"));
                if let Some((k, v)) = setup.child_env {
                    cmd.env(k, v);
                }
                let child = cmd
                    .args(["run", "--config"])
                    .arg(&cfg)
                    .stdout(Stdio::from(std::fs::File::create(&out).expect("child.out")))
                    .stderr(Stdio::from(
                        std::fs::File::create(dir.path().join("child.err")).expect("child.err"),
                    ))
                    .spawn()
                    .expect("start neat-rt run");
                ctl.child_pid.store(child.id(), Ordering::SeqCst);
                let mut child = child;
                // The script signals the child; wait for it to end (kill it
                // after a generous limit so a hang fails instead of blocking).
                let mut script_done_at: Option<Instant> = None;
                let status = loop {
                    if let Some(st) = child.try_wait().expect("wait neat-rt run") {
                        break st;
                    }
                    if script_done_at.is_none() && script.is_finished() {
                        script_done_at = Some(Instant::now());
                    }
                    if script_done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(20)) {
                        let _ = child.kill();
                        break child.wait().expect("wait killed child");
                    }
                    std::thread::sleep(Duration::from_millis(10));
                };
                *ctl.child_exit.lock().unwrap_or_else(|e| e.into_inner()) = Some(status);
                ctl.mark("child exited");
                ctl.done.store(true, Ordering::SeqCst);
                child_output = std::fs::read_to_string(&out).unwrap_or_default()
                    + &std::fs::read_to_string(dir.path().join("child.err")).unwrap_or_default();
                None
            }
        };
        (summary, script.join())
    });
    let (summary, script_result) = summary;
    vstop.store(true, Ordering::SeqCst);
    let vout = vehicle.join().expect("vehicle thread");
    drop(gnss);
    // Let the last frames reach the recorder.
    std::thread::sleep(Duration::from_millis(100));
    let log = recorder.finish();
    let telemetry = if summary.is_some() {
        neat_runtime::telemetry::read_file(&telemetry_path).expect("read telemetry")
    } else {
        Vec::new()
    };
    let marks = ctl.marks.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let child_exit = *ctl.child_exit.lock().unwrap_or_else(|e| e.into_inner());
    let o = Outcome {
        name: setup.name,
        log,
        summary,
        telemetry,
        samples: vout.samples,
        marks,
        offset_us,
        perc_last_good_capture_ns: ctl
            .perception
            .last_good_before_fault_ns
            .load(Ordering::SeqCst),
        perc_first_bad_ns: ctl.perception.first_bad_ns.load(Ordering::SeqCst),
        perc_exposures: ctl.perception.exposures.load(Ordering::SeqCst),
        perc_exposure_log: std::mem::take(
            &mut *ctl
                .perception
                .exposure_log
                .lock()
                .unwrap_or_else(|e| e.into_inner()),
        ),
        child_exit,
        child_output,
        vehicle_tx_errors: vout.tx_errors,
        vehicle_actuation_ok: vout.actuation_ok,
        gnss_last_fix_us: ctl.gnss_last_fix_us.load(Ordering::SeqCst),
    };
    let failure = script_result.err();
    if failure.is_some() {
        // The script failed (e.g. timed out waiting): show what the bus saw.
        o.report_timing();
    }
    (o, failure)
}
