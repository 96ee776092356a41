//! Counting-allocator proof: the control tick (frame reception, input
//! supervision, controller, supervisor, frame sealing, binary logging,
//! telemetry record) allocates nothing, over 1e4 ticks. Perception is
//! outside the measured region (it may allocate; it runs on its own thread).

mod runtime_common;

use neat_can::RxEvent;
use neat_runtime::cell::Spsc;
use neat_runtime::control::{ControlCore, ControlParams, TickInput};
use neat_runtime::perception::{EgoState, Perceived, PerceptionResult};
use neat_runtime::rtlog::{self, RtLogger};
use neat_runtime::{State, TickRecord};
use runtime_common::SimVehicle;
use std::sync::atomic::AtomicU64;

use neat_alloc_counter::{allocations_here, set_counting};

#[global_allocator]
static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;

#[test]
fn control_tick_allocates_nothing_over_1e4_ticks() {
    let params = ControlParams::default();
    let mut core = ControlCore::new(params, &neat_models::ControllerConfig::default(), 0);
    let mut veh = SimVehicle::new(0.5);
    let mut ring: Spsc<rtlog::Event, { rtlog::RING_SLOTS }> = Spsc::new();
    let dropped = AtomicU64::new(0);
    let (tx, mut rx) = ring.split();
    let mut log = RtLogger::new(tx, &dropped);
    let mut tel: Spsc<TickRecord, 64> = Spsc::new();
    let (mut tel_tx, mut tel_rx) = tel.split();
    let mut frames_in = Vec::with_capacity(16);
    let mut t = 0u64;
    let mut perception = PerceptionResult::NONE;
    let mut seq = 0;
    let mut tick = 0u64;
    let mut engaged_ticks = 0u64;
    let mut safe_stop_seen = false;
    let ticks = 10_000u64;
    // Fault injection inside the measured run: the speed frames stop for a
    // while (safe stop), come back (driver re-engages by releasing and pressing).
    veh.mute_speed_from_ns = Some(300 * 50_000_000);
    let a0 = allocations_here();
    while tick < ticks {
        t += 10_000_000;
        veh.advance(0.01);
        if veh
            .mute_speed_from_ns
            .is_some_and(|m| t > m + 1_000_000_000)
        {
            veh.mute_speed_from_ns = None;
        }
        frames_in.clear();
        veh.frames(t, &mut frames_in);
        if t.is_multiple_of(100_000_000) {
            // Perception (outside the measured region).
            seq += 1;
            let ego = EgoState {
                now_ns: t,
                speed_mps: veh.v_mps,
                target_m: [0.0, -30.0],
            };
            let p = veh.scripted(6.0, None, &ego);
            perception = PerceptionResult::from_perceived(seq, t, t, &p);
            assert!(matches!(p, Perceived::Ok { .. }));
        }
        set_counting(true);
        for f in &frames_in {
            core.link_mut().on_event(Ok(RxEvent::Frame(*f)), t);
        }
        let mut ran = None;
        if t.is_multiple_of(50_000_000) {
            let input = TickInput {
                tick,
                deadline_ns: t,
                woke_ns: t,
                overran: false,
                perception,
                perception_read_ns: t,
                shutdown: false,
                tx_overflow: false,
                task_failed: false,
            };
            let mut clock = move || t;
            let (frames, rec) = core.tick(&input, &mut clock, &mut log);
            let _ = tel_tx.enqueue(rec);
            ran = Some(frames);
        }
        set_counting(false);
        if let Some(frames) = ran {
            for f in &frames {
                veh.on_runtime_frame(f);
            }
            tick += 1;
            let rec = tel_rx.dequeue().unwrap();
            engaged_ticks += (rec.state == State::Engaged as u8) as u64;
            safe_stop_seen |= rec.state == State::SafeStop as u8;
            while rx.dequeue().is_some() {}
        }
    }
    assert_eq!(
        allocations_here() - a0,
        0,
        "allocations in the control tick"
    );
    // The measured ticks did real work: engaged driving and a safe stop.
    assert!(
        engaged_ticks > ticks / 2,
        "engaged only {engaged_ticks} ticks"
    );
    assert!(safe_stop_seen, "the injected fault did not safe-stop");
}
