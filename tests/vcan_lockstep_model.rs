//! Lockstep over vcan with the full seeded NEAT model: the exported network
//! (seed 1) runs synchronously inside the lockstep runtime for a few frames,
//! and every frame between the runtime and the simulated vehicle (neat-plant's
//! CAN node) crosses the bus. Simulated time drives both sides, so two runs
//! must give byte-identical candump logs, and each frame must arrive over the
//! bus exactly as it was sent.
//!
//! The network itself runs on the host (on the in-process virtual bus, in
//! every `cargo test`): under emulation (QEMU TCG) one frame of it takes
//! minutes or tens of minutes depending on the host CPU. That host half tapes
//! what perception saw (speed, target point) and returned at each call and
//! writes the tape with its candump log to `CARGO_TARGET_TMPDIR`;
//! `tests/vm/run.sh` runs it before booting and carries the tape into the
//! guest. The vcan half replays the tape through the same lockstep runtime
//! over the kernel's vcan driver and the product's SocketCAN transport: each
//! replayed call must see exactly the inputs the network saw, and the bus log
//! must equal the virtual bus's byte for byte, twice. The drive is short: 1 s
//! simulated, the network every 10th tick (2 frames per run).

use neat_can::candump::LogRecord;
use neat_can::codec::{decode_any, AnyMessage, RuntimeState};
use neat_can::socketcan_bus::{self, SocketCanConfig, SocketCanRx, SocketCanTx};
use neat_can::spec::{Node, ACTUATION};
use neat_can::{CanFrame, CanRx, CanTx, RxEvent};
use neat_plant::can::{NodeConfig, NodeControls, VehicleNode};
use neat_plant::{Plant, PlantConfig, Route, VehicleParams};
use neat_runtime::rtlog::RtLogger;
use neat_runtime::{
    ControlParams, EgoState, Lockstep, ModelPerception, Perceived, PerceptionSource, TickRecord,
};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

fn iface() -> String {
    std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".to_string())
}

/// One frame as it crossed the bus, read back by the other node.
fn recv_one(rt: &tokio::runtime::Runtime, rx: &mut impl CanRx, what: &str) -> CanFrame {
    match rt.block_on(tokio::time::timeout(Duration::from_secs(10), rx.recv())) {
        Ok(Ok(RxEvent::Frame(f))) => f,
        Ok(other) => panic!("{what}: expected a data frame, got {other:?}"),
        Err(_) => panic!("{what}: frame lost on the bus (nothing within 10 s)"),
    }
}

struct Run {
    log: String,
    records: Vec<TickRecord>,
    actuation_errors: u64,
}

/// What perception saw and returned at one call, bit-exact.
#[derive(Debug, Clone, PartialEq)]
struct TapeEntry {
    speed_mps: f32,
    target_m: [f32; 2],
    out: Perceived,
}

/// Records every call of the wrapped perception.
struct Taped<P> {
    inner: P,
    tape: Vec<TapeEntry>,
}

impl<P: PerceptionSource> PerceptionSource for Taped<P> {
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        let out = self.inner.perceive(ego);
        self.tape.push(TapeEntry {
            speed_mps: ego.speed_mps,
            target_m: ego.target_m,
            out: out.clone(),
        });
        out
    }
}

/// Plays a tape back; the first call whose inputs differ from the taped
/// ones is kept as a mismatch (the closed loop diverged).
struct Replay {
    tape: Vec<TapeEntry>,
    at: usize,
    mismatch: Option<String>,
}

impl PerceptionSource for Replay {
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        let Some(e) = self.tape.get(self.at) else {
            self.mismatch
                .get_or_insert_with(|| format!("call {} is past the tape's end", self.at));
            return Perceived::Exhausted;
        };
        let same = e.speed_mps.to_bits() == ego.speed_mps.to_bits()
            && e.target_m.map(f32::to_bits) == ego.target_m.map(f32::to_bits);
        if !same {
            self.mismatch.get_or_insert_with(|| {
                format!(
                    "call {}: taped speed {} target {:?}, replay saw speed {} target {:?}",
                    self.at, e.speed_mps, e.target_m, ego.speed_mps, ego.target_m
                )
            });
        }
        self.at += 1;
        e.out.clone()
    }
}

/// The tape as text, one call per line, floats as their bit patterns.
fn tape_to_text(tape: &[TapeEntry]) -> String {
    let mut s = String::new();
    for e in tape {
        s += &format!(
            "{:08x} {:08x} {:08x}",
            e.speed_mps.to_bits(),
            e.target_m[0].to_bits(),
            e.target_m[1].to_bits()
        );
        match &e.out {
            Perceived::Ok {
                waypoints,
                red_light,
            } => {
                s += &format!(" ok {} {}", u8::from(*red_light), waypoints.len());
                for w in waypoints {
                    s += &format!(" {:08x} {:08x}", w[0].to_bits(), w[1].to_bits());
                }
            }
            Perceived::NonFinite => s += " nonfinite",
            Perceived::Failed => s += " failed",
            Perceived::Exhausted => s += " exhausted",
        }
        s.push('\n');
    }
    s
}

fn tape_from_text(text: &str) -> Vec<TapeEntry> {
    let f = |t: &str| f32::from_bits(u32::from_str_radix(t, 16).expect("tape: hex float"));
    text.lines()
        .map(|l| {
            let t: Vec<&str> = l.split(' ').collect();
            let out = match t[3] {
                "ok" => {
                    let n: usize = t[5].parse().expect("tape: waypoint count");
                    let mut waypoints = neat_models::decode::Waypoints::new();
                    for k in 0..n {
                        waypoints
                            .push([f(t[6 + 2 * k]), f(t[7 + 2 * k])])
                            .expect("tape: waypoint count within MAX_PRED_LEN");
                    }
                    Perceived::Ok {
                        waypoints,
                        red_light: t[4] == "1",
                    }
                }
                "nonfinite" => Perceived::NonFinite,
                "failed" => Perceived::Failed,
                "exhausted" => Perceived::Exhausted,
                other => panic!("tape: unknown outcome {other}"),
            };
            TapeEntry {
                speed_mps: f(t[0]),
                target_m: [f(t[1]), f(t[2])],
                out,
            }
        })
        .collect()
}

/// Where the host half leaves its tape and bus log for the guest.
fn tape_paths() -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("vm-inputs");
    (
        dir.join("lockstep-model-tape.txt"),
        dir.join("lockstep-model-bus.log"),
    )
}

/// Both nodes' ends of the bus: (runtime tx, runtime rx), (vehicle tx, vehicle rx).
type Ends<T, R> = ((T, R), (T, R));

/// The runtime's end with the product's kernel filters, the vehicle's end
/// with a filter for the actuation frame only, on vcan.
fn vcan_ends() -> Ends<SocketCanTx, SocketCanRx> {
    let name = iface();
    let neat = socketcan_bus::open(&SocketCanConfig::for_node(&name, Node::Neat))
        .unwrap_or_else(|e| panic!("open {name} for the runtime (run tests/vm/run.sh): {e}"));
    let vehicle = socketcan_bus::open(&SocketCanConfig::new(&name).with_filters_for([&ACTUATION]))
        .expect("open the vehicle's socket");
    (neat, vehicle)
}

/// The same on the in-process virtual bus.
fn virtual_ends() -> Ends<neat_can::VirtualTx, neat_can::VirtualRx> {
    let bus = neat_can::VirtualBus::new(1024);
    let filters: Vec<_> = Node::Neat
        .reads()
        .map(|m| neat_can::IdFilter::standard_and_mixups(m.id))
        .collect();
    let neat = bus.open(&filters, false);
    let vehicle = bus.open(
        &[neat_can::IdFilter::standard_and_mixups(ACTUATION.id)],
        false,
    );
    (neat, vehicle)
}

fn drive<T: CanTx, R: CanRx, P: PerceptionSource>(
    open: impl FnOnce() -> Ends<T, R>,
    perception: P,
    seconds_sim: f64,
) -> (Run, P) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let _guard = rt.enter();
    let ((mut neat_tx, mut neat_rx), (mut veh_tx, mut veh_rx)) = open();

    // The seeded model's configuration is the default one.
    let controller = neat_models::NeatConfig::default().controller;
    // The network runs every 10th tick (500 ms): results may be up to 1 s old.
    let params = ControlParams {
        max_perception_age_ns: 1_000_000_000,
        ..Default::default()
    };
    let period_ns = params.period_ns;
    // Perception every 10th tick; results stamped 40 ms after capture.
    let mut ls = Lockstep::new(params, &controller, perception, 0, 10, 40_000_000);

    let route = Route::parse_spec("straight:80").expect("route");
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        route,
        None,
    )
    .expect("plant");
    let mut node = VehicleNode::new(plant, NodeConfig::default(), 0);
    let controls = NodeControls::default();

    let dropped = AtomicU64::new(0);
    let mut rtlog = RtLogger::disabled(&dropped);
    let mut log = String::new();
    let mut push = |t_us: u64, f: &CanFrame| {
        let r = LogRecord {
            t_us,
            iface: "vcan0".into(),
            event: RxEvent::Frame(*f),
        };
        log.push_str(&r.to_line().expect("candump line"));
        log.push('\n');
    };
    let mut records = Vec::new();
    let step_us = 5_000u64;
    let end_us = (seconds_sim * 1e6) as u64;
    let mut t_us = 0u64;
    let mut sent: Vec<CanFrame> = Vec::new();
    while t_us < end_us {
        t_us += step_us;
        // The driver asks to engage after 0.4 s (inputs healthy by then).
        controls
            .engage_request
            .store(t_us >= 400_000, Ordering::SeqCst);
        sent.clear();
        node.poll(t_us, &controls, |f| {
            sent.push(*f);
            veh_tx.try_send(f)
        });
        for f in &sent {
            let got = recv_one(&rt, &mut neat_rx, "vehicle -> runtime");
            assert_eq!(&got, f, "frame changed on the bus");
            push(t_us, &got);
            ls.on_event(Ok(RxEvent::Frame(got)), t_us * 1000);
        }
        while ls.next_tick_ns() <= t_us * 1000 {
            let tick_us = ls.next_tick_ns() / 1000;
            let (frames, rec) = ls.step(&mut rtlog);
            for f in &frames {
                neat_tx.try_send(f).expect("runtime send on vcan");
                push(tick_us, f);
                if f.id().raw() == u32::from(ACTUATION.id) {
                    let got = recv_one(&rt, &mut veh_rx, "runtime -> vehicle");
                    assert_eq!(&got, f, "actuation frame changed on the bus");
                    node.receive(&got, tick_us);
                }
            }
            records.push(rec);
        }
    }
    assert_eq!(
        records.len() as u64,
        end_us * 1000 / period_ns,
        "one record per tick"
    );
    let perception = ls.into_perception();
    let run = Run {
        log,
        records,
        actuation_errors: {
            let c = node.actuation_counters();
            c.repeated + c.jumps + c.crc_errors + c.wrong_dlc + c.id_format + c.out_of_range
        },
    };
    (run, perception)
}

/// Checks one run's bus log: the runtime engaged on the driver's request and
/// commanded the car; never throttle and brake together; every actuation
/// frame passed the vehicle's E2E check.
fn check_run(run: &Run, bus: &str) {
    assert_eq!(run.actuation_errors, 0, "{bus}: actuation E2E errors");
    let engaged: Vec<_> = run
        .log
        .lines()
        .enumerate()
        .filter_map(|(i, l)| neat_can::candump::parse_line(l, i + 1).ok())
        .filter_map(|r| match r.event {
            RxEvent::Frame(f) => match decode_any(&f) {
                Ok((AnyMessage::Actuation(m), _)) if m.state == RuntimeState::Engaged => Some(m),
                _ => None,
            },
            _ => None,
        })
        .collect();
    assert!(
        !engaged.is_empty(),
        "{bus}: no engaged actuation frame in the log:\n{}",
        run.log
    );
    assert!(engaged.iter().all(|m| m.throttle == 0.0 || m.brake == 0.0));
}

/// Byte-identical bus traffic and tick records across two runs.
fn check_identical(a: &Run, b: &Run, what: &str) {
    assert_eq!(a.log.lines().count(), b.log.lines().count(), "{what}");
    assert!(a.log == b.log, "{what}: bus logs differ");
    assert_eq!(a.records, b.records, "{what}: tick records differ");
}

/// The host half: exports the seeded model, loads it once, drives twice on
/// the virtual bus (the second time on the reset network), checks both runs
/// and leaves the first run's tape and bus log for the vcan half.
#[test]
fn lockstep_full_seeded_model_is_deterministic_on_the_virtual_bus() {
    let dir = tempfile::tempdir().expect("temp dir");
    let model = dir.path().join("model");
    neat_export::export::export_from(
        &neat_export::export::WeightsInput::Seed(1),
        &neat_models::NeatConfig::default(),
        &model,
        neat_export::ExportOptions {
            verify_with_tract: false,
            ..Default::default()
        },
    )
    .expect("export the seeded model");

    let t0 = std::time::Instant::now();
    let engine = neat_perception::Perception::load(
        &model,
        neat_perception::PerceptionOptions {
            threads: 2,
            ..Default::default()
        },
    )
    .expect("load the seeded model");
    let load_s = t0.elapsed().as_secs_f64();
    let t0 = std::time::Instant::now();
    let taped = Taped {
        inner: ModelPerception::new(engine, synthetic()),
        tape: Vec::new(),
    };
    let (a, mut taped) = drive(virtual_ends, taped, 1.0);
    let run_s = t0.elapsed().as_secs_f64();
    let tape = std::mem::take(&mut taped.tape);
    let (frames, errors) = taped.inner.counts();
    taped.inner.restart(synthetic());
    let (b, taped) = drive(virtual_ends, taped, 1.0);
    eprintln!(
        "lockstep full model on the virtual bus: load {load_s:.1} s; per run {} ticks, {} network frames, {} log lines, {run_s:.1} s",
        a.records.len(),
        frames,
        a.log.lines().count(),
    );

    // The network ran, without errors, and its results reached the controller.
    assert_eq!((frames, errors), (2, 0));
    assert_eq!(taped.inner.counts(), (2, 0));
    assert_eq!(tape.len(), 2);
    assert!(tape.iter().all(|e| matches!(e.out, Perceived::Ok { .. })));
    let seqs: std::collections::BTreeSet<u64> =
        a.records.iter().map(|r| r.perception_seq).collect();
    assert!(seqs.contains(&2), "perception results used: {seqs:?}");
    check_run(&a, "the virtual bus");
    check_identical(&a, &b, "lockstep runs on the virtual bus");
    assert_eq!(
        tape, taped.tape,
        "the reset network saw or gave something else"
    );

    let text = tape_to_text(&tape);
    assert_eq!(tape_from_text(&text), tape, "tape text round trip");
    let (tape_path, log_path) = tape_paths();
    std::fs::create_dir_all(tape_path.parent().expect("parent")).expect("vm-inputs dir");
    std::fs::write(&tape_path, text).expect("write the tape");
    std::fs::write(&log_path, &a.log).expect("write the bus log");
}

/// The vcan half: replays the host's tape twice over vcan; each run must see
/// the inputs the network saw and give the virtual bus's log byte for byte.
#[test]
#[ignore = "needs vcan and the host half's tape: tests/vm/run.sh"]
fn vcan_lockstep_full_seeded_model_is_deterministic_over_the_bus() {
    let (tape_path, log_path) = tape_paths();
    let read = |p: &std::path::Path| {
        std::fs::read_to_string(p).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (written by lockstep_full_seeded_model_is_deterministic_on_the_virtual_bus; tests/vm/run.sh runs it first)",
                p.display()
            )
        })
    };
    let tape = tape_from_text(&read(&tape_path));
    let host_log = read(&log_path);
    assert_eq!(tape.len(), 2, "taped network frames");
    let mut runs = Vec::new();
    for _ in 0..2 {
        let replay = Replay {
            tape: tape.clone(),
            at: 0,
            mismatch: None,
        };
        let (run, replay) = drive(vcan_ends, replay, 1.0);
        assert_eq!(replay.mismatch, None, "vcan replay diverged from the tape");
        assert_eq!(replay.at, tape.len(), "vcan replay used the whole tape");
        check_run(&run, "vcan");
        runs.push(run);
    }
    check_identical(&runs[0], &runs[1], "lockstep runs on vcan");
    assert_eq!(runs[0].log.lines().count(), host_log.lines().count());
    assert!(
        runs[0].log == host_log,
        "the vcan log differs from the virtual bus log"
    );
}

fn synthetic() -> Box<neat_perception::SyntheticSource> {
    Box::new(neat_perception::SyntheticSource::new(400, 300, None))
}
