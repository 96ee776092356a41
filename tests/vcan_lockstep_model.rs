//! Lockstep over vcan with the full seeded NEAT model (issue 7, item 3): the
//! exported network (seed 1) runs synchronously inside the lockstep runtime
//! for a few frames, and every frame between the runtime and the simulated
//! vehicle (neat-plant's CAN node) crosses the kernel's vcan driver through
//! the product's SocketCAN transport. Simulated time drives both sides, so two
//! runs must give byte-identical candump logs, and each frame must arrive over
//! the bus exactly as it was sent.
//!
//! Needs vcan (run by tests/vm/run.sh). Under emulation (QEMU TCG) loading the
//! network and each frame take minutes, so the network is loaded once and
//! reused (reset) for the second run, and the drive is short: 1 s simulated,
//! the network every 10th tick (2 frames per run).

use neat_can::candump::LogRecord;
use neat_can::codec::{decode_any, AnyMessage, RuntimeState};
use neat_can::socketcan_bus::{self, SocketCanConfig, SocketCanRx, SocketCanTx};
use neat_can::spec::{Node, ACTUATION};
use neat_can::{CanFrame, CanRx, CanTx, RxEvent};
use neat_plant::can::{NodeConfig, NodeControls, VehicleNode};
use neat_plant::{Plant, PlantConfig, Route, VehicleParams};
use neat_runtime::rtlog::RtLogger;
use neat_runtime::{ControlParams, Lockstep, ModelPerception, TickRecord};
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
    perception_frames: u64,
    perception_errors: u64,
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

fn drive<T: CanTx, R: CanRx>(
    open: impl FnOnce() -> Ends<T, R>,
    perception: ModelPerception,
    seconds_sim: f64,
) -> (Run, ModelPerception) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let _guard = rt.enter();
    let ((mut neat_tx, mut neat_rx), (mut veh_tx, mut veh_rx)) = open();

    let controller = perception.engine().config().controller;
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
                if f.id.raw() == u32::from(ACTUATION.id) {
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
    let (frames, errors) = perception.counts();
    let run = Run {
        log,
        records,
        actuation_errors: {
            let c = node.actuation_counters();
            c.repeated + c.jumps + c.crc_errors + c.wrong_dlc + c.id_format + c.out_of_range
        },
        perception_frames: frames,
        perception_errors: errors,
    };
    (run, perception)
}

fn synthetic() -> Box<neat_perception::SyntheticSource> {
    Box::new(neat_perception::SyntheticSource::new(400, 300, None))
}

/// Exports the seeded model, loads it once, drives twice on the bus `open`
/// gives (the second time on the reset network), and checks both runs.
fn check_two_runs<T: CanTx, R: CanRx>(open: fn() -> Ends<T, R>, bus: &str) {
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
    let (a, mut perception) = drive(open, ModelPerception::new(engine, synthetic()), 1.0);
    let run_s = t0.elapsed().as_secs_f64();
    perception.restart(synthetic());
    let (b, _) = drive(open, perception, 1.0);
    eprintln!(
        "lockstep full model on {bus}: load {load_s:.1} s; per run {} ticks, {} network frames, {} log lines, {run_s:.1} s",
        a.records.len(),
        a.perception_frames,
        a.log.lines().count(),
    );

    // The network ran, without errors, and its results reached the controller.
    assert_eq!((a.perception_frames, a.perception_errors), (2, 0));
    assert_eq!((b.perception_frames, b.perception_errors), (2, 0));
    let seqs: std::collections::BTreeSet<u64> =
        a.records.iter().map(|r| r.perception_seq).collect();
    assert!(seqs.contains(&2), "perception results used: {seqs:?}");
    // Every actuation frame passed the vehicle's E2E check.
    assert_eq!(a.actuation_errors, 0);
    // The runtime engaged on the driver's request and commanded the car from
    // the network's output; never throttle and brake together.
    let engaged: Vec<_> = a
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
        "no engaged actuation frame in the log:\n{}",
        a.log
    );
    assert!(engaged.iter().all(|m| m.throttle == 0.0 || m.brake == 0.0));

    // Byte-identical bus traffic across runs.
    assert_eq!(a.log.lines().count(), b.log.lines().count());
    assert!(a.log == b.log, "lockstep runs on {bus} differ");
    assert_eq!(a.records, b.records);
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_lockstep_full_seeded_model_is_deterministic_over_the_bus() {
    check_two_runs(vcan_ends, "vcan");
}

/// The same scenario on the in-process virtual bus, in every `cargo test`.
#[test]
fn lockstep_full_seeded_model_is_deterministic_on_the_virtual_bus() {
    check_two_runs(virtual_ends, "the virtual bus");
}
