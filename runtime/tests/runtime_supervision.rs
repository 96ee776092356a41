//! Task supervision of the real-time task set on the in-process virtual bus:
//! a panic injected into each task (control, CAN I/O, perception, logger)
//! while the vehicle is engaged ends the run in safe-stop frames with
//! unbroken E2E counters, `task_failed` in the status frames, and the
//! task's `RuntimeError`; the perception watchdog, failing and exhausted
//! perception sources, and a run that ends in a fault safe stop. Checks
//! behaviour, never wall-clock times.

mod runtime_common;

use neat_can::codec::{Actuation, RuntimeState, RuntimeStatus};
use neat_can::{CanTx, RxEvent, VirtualBus};
use neat_runtime::realtime::{self, RunOptions, RunSummary, RuntimeError};
use neat_runtime::{
    ControlParams, EgoState, Faults, PanicInjection, Perceived, PerceptionSource,
    ScriptedPerception, Task,
};
use runtime_common::SimVehicle;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

const PERIOD_NS: u64 = 20_000_000;
const EXIT_PERIODS: u32 = 4;
/// The injection's tick: 1.2 s in, the vehicle engaged at 0.5 s.
const INJECT_AT: u64 = 60;

/// Actuation frames (with their E2E counters) and status frames, as received.
type BusFrames = (Vec<(Actuation, u8)>, Vec<RuntimeStatus>);

/// What the vehicle node saw of one run.
struct Seen {
    result: Result<RunSummary, RuntimeError>,
    /// Every actuation frame with its E2E counter.
    actuations: Vec<(Actuation, u8)>,
    statuses: Vec<RuntimeStatus>,
    dir: tempfile::TempDir,
}

impl Seen {
    fn telemetry(&self) -> Vec<neat_runtime::TickRecord> {
        neat_runtime::telemetry::read_file(&self.path("telemetry.bin")).unwrap_or_default()
    }

    fn log_texts(&self) -> Vec<String> {
        neat_runtime::rtlog::decode_file(&self.path("rt.log"))
            .map(|v| v.into_iter().map(|e| e.text).collect())
            .unwrap_or_default()
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Asserts the shape every task death must have on the bus: engaged,
    /// then from the first non-engaged frame on only safe-stop frames (at
    /// least the exit periods, brake applied, throttle 0), E2E counters
    /// never broken, and a status frame naming `task_failed`.
    fn assert_safe_stop_after_engagement(&self, what: &str) {
        let acts = &self.actuations;
        let first_engaged = acts
            .iter()
            .position(|(a, _)| a.state == RuntimeState::Engaged)
            .unwrap_or_else(|| panic!("{what}: never engaged"));
        let end = acts[first_engaged..]
            .iter()
            .position(|(a, _)| a.state != RuntimeState::Engaged)
            .map(|i| i + first_engaged)
            .unwrap_or_else(|| panic!("{what}: no frame after the engagement"));
        let tail = &acts[end..];
        assert!(
            tail.len() >= EXIT_PERIODS as usize,
            "{what}: {} frames after the engagement",
            tail.len()
        );
        for (a, c) in tail {
            assert_eq!(
                a.state,
                RuntimeState::SafeStop,
                "{what}: counter {c}: {a:?}"
            );
            assert_eq!(a.throttle, 0.0, "{what}: {a:?}");
            assert!(a.brake > 0.0, "{what}: {a:?}");
        }
        for w in acts.windows(2) {
            assert_eq!(
                w[1].1,
                (w[0].1 + 1) & 0x0F,
                "{what}: actuation E2E counter broken: {:?} -> {:?}",
                w[0],
                w[1]
            );
        }
        assert!(
            self.statuses.iter().any(|s| Faults(u32::from(s.fault_bits))
                .contains(Faults::TASK_FAILED)
                && s.state == RuntimeState::SafeStop),
            "{what}: no status frame names task_failed in safe stop"
        );
    }
}

fn options(inject_panic: Option<PanicInjection>, dir: &std::path::Path) -> RunOptions {
    RunOptions {
        perception_min_period_ns: 20_000_000,
        inject_panic,
        exit_safe_stop_periods: EXIT_PERIODS,
        // Far beyond the injection: a run that reaches it did not end on the panic.
        max_ticks: Some(400),
        telemetry_path: Some(dir.join("telemetry.bin")),
        log_path: Some(dir.join("rt.log")),
        ..RunOptions::unprivileged(ControlParams {
            period_ns: PERIOD_NS,
            max_perception_age_ns: 200_000_000,
            // A loaded CI machine may miss deadlines; do not safe-stop for it here.
            overrun_limit: 50,
            status_every: 5,
            ..Default::default()
        })
    }
}

/// Runs the task set against a vehicle node that engages at 0.5 s and never
/// re-engages; `perception` gets the vehicle to script waypoints.
fn run_with<P, M>(opts: impl FnOnce(&std::path::Path) -> RunOptions, make: M) -> Seen
where
    P: PerceptionSource + 'static,
    M: FnOnce(Arc<Mutex<SimVehicle>>) -> P,
{
    let dir = tempfile::tempdir().unwrap();
    let opts = opts(dir.path());
    let bus = VirtualBus::new(4096);
    let (mut vtx, mut vrx) = bus.open(&[], false);
    let mut v = SimVehicle::new(0.2);
    v.auto_reengage = false;
    let veh = Arc::new(Mutex::new(v));
    let stop = Arc::new(AtomicBool::new(false));
    let seen: Arc<Mutex<BusFrames>> = Arc::default();
    let vthread = {
        let (veh, stop, seen) = (veh.clone(), stop.clone(), seen.clone());
        std::thread::spawn(move || {
            let t0 = neat_runtime::rt::monotonic_ns();
            let mut k = 0u64;
            let mut out = Vec::new();
            let record = |f: &neat_can::CanFrame, v: &mut SimVehicle| {
                let mut s = seen.lock().unwrap();
                if let Ok((a, c)) = neat_can::decode::<Actuation>(f) {
                    s.0.push((a, c));
                }
                if let Ok((st, _)) = neat_can::decode::<RuntimeStatus>(f) {
                    s.1.push(st);
                }
                v.on_runtime_frame(f);
            };
            while !stop.load(Ordering::SeqCst) {
                k += 1;
                neat_runtime::rt::sleep_until_ns(t0 + k * 10_000_000);
                let mut v = veh.lock().unwrap();
                while let Some(Ok(RxEvent::Frame(f))) = vrx.try_recv() {
                    record(&f, &mut v);
                }
                v.advance(0.01);
                out.clear();
                v.frames(k * 10_000_000, &mut out);
                for f in &out {
                    let _ = vtx.try_send(f);
                }
            }
            // The frames of the run's last period.
            let mut v = veh.lock().unwrap();
            while let Some(Ok(RxEvent::Frame(f))) = vrx.try_recv() {
                record(&f, &mut v);
            }
        })
    };
    let perception = make(veh.clone());
    let b2 = bus.clone();
    let result = realtime::run(&opts, move || Ok(b2.open(&[], true)), perception);
    std::thread::sleep(std::time::Duration::from_millis(50));
    stop.store(true, Ordering::SeqCst);
    vthread.join().unwrap();
    let (actuations, statuses) = std::mem::take(&mut *seen.lock().unwrap());
    Seen {
        result,
        actuations,
        statuses,
        dir,
    }
}

/// The vehicle's straight-road script.
fn scripted(veh: Arc<Mutex<SimVehicle>>) -> impl PerceptionSource {
    ScriptedPerception::new(move |ego: &EgoState| -> Perceived {
        let v = veh.lock().unwrap();
        v.scripted(4.0, None, &EgoState { now_ns: 0, ..*ego })
    })
}

fn inject(task: Task) -> Option<PanicInjection> {
    Some(PanicInjection {
        task,
        at_tick: Some(INJECT_AT),
    })
}

fn assert_panicked(seen: &Seen, task: Task) {
    match &seen.result {
        Err(RuntimeError::TaskPanicked { task: t, message }) => {
            assert_eq!(*t, task, "{message}");
            assert!(message.contains("injected panic"), "{message}");
        }
        other => panic!("{task}: expected TaskPanicked, got {other:?}"),
    }
}

#[test]
fn control_task_panic_ends_in_safe_stop_frames_sealed_by_can_io() {
    let seen = run_with(|d| options(inject(Task::Control), d), scripted);
    assert_panicked(&seen, Task::Control);
    seen.assert_safe_stop_after_engagement("control panic");
    // The telemetry ends where the control task died.
    let recs = seen.telemetry();
    assert_eq!(recs.last().map(|r| r.tick), Some(INJECT_AT - 1));
    // Everything after the last telemetry record came from the fallback.
    let from_control = seen
        .actuations
        .iter()
        .filter(|(a, _)| a.state == RuntimeState::Engaged)
        .count();
    assert!(from_control > 10, "{from_control}");
}

#[test]
fn perception_task_panic_ends_the_run_in_safe_stop() {
    let seen = run_with(|d| options(inject(Task::Perception), d), scripted);
    assert_panicked(&seen, Task::Perception);
    seen.assert_safe_stop_after_engagement("perception panic");
    let recs = seen.telemetry();
    let failed: Vec<_> = recs
        .iter()
        .filter(|r| r.faults.contains(Faults::TASK_FAILED))
        .collect();
    assert_eq!(failed.len(), EXIT_PERIODS as usize, "task_failed ticks");
    assert_eq!(recs.last().unwrap().tick, failed.last().unwrap().tick);
    let texts = seen.log_texts();
    assert!(
        texts
            .iter()
            .any(|t| t.contains("task failed") && t.contains("task=2")),
        "{texts:?}"
    );
}

#[test]
fn can_io_task_panic_still_forwards_the_safe_stop_frames() {
    let seen = run_with(|d| options(inject(Task::CanIo), d), scripted);
    assert_panicked(&seen, Task::CanIo);
    seen.assert_safe_stop_after_engagement("CAN I/O panic");
    let recs = seen.telemetry();
    assert!(recs
        .iter()
        .rev()
        .take(EXIT_PERIODS as usize)
        .all(|r| r.faults.contains(Faults::TASK_FAILED)));
}

#[test]
fn logger_task_panic_ends_the_run_in_safe_stop() {
    let seen = run_with(|d| options(inject(Task::Logger), d), scripted);
    assert_panicked(&seen, Task::Logger);
    seen.assert_safe_stop_after_engagement("logger panic");
}

#[test]
fn the_perception_watchdog_flags_a_hung_thread_and_clears_when_it_returns() {
    // One frame hangs for 1.5 s (at 1.2 s): the watchdog (600 ms) trips
    // while the thread is alive; the run is not ended by it.
    let seen = run_with(
        |d| RunOptions {
            perception_watchdog_ns: 600_000_000,
            max_ticks: Some(200),
            ..options(None, d)
        },
        |veh| {
            let mut hung = false;
            ScriptedPerception::new(move |ego: &EgoState| -> Perceived {
                let t = neat_runtime::rt::monotonic_ns();
                let start = *START.get_or_init(|| t);
                if !hung && t - start > 1_200_000_000 {
                    hung = true;
                    std::thread::sleep(std::time::Duration::from_millis(1500));
                }
                let v = veh.lock().unwrap();
                v.scripted(4.0, None, &EgoState { now_ns: 0, ..*ego })
            })
        },
    );
    static START: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let summary = seen
        .result
        .as_ref()
        .expect("a watchdog trip is no task death");
    assert!(
        summary.faults_seen.contains(Faults::TASK_FAILED),
        "{summary:?}"
    );
    let recs = seen.telemetry();
    let flagged = recs
        .iter()
        .filter(|r| r.faults.contains(Faults::TASK_FAILED))
        .count();
    // 1.5 s hang - 0.6 s watchdog = 0.9 s = about 45 ticks flagged.
    assert!((20..=60).contains(&flagged), "{flagged} ticks flagged");
    let last = recs.iter().rev().nth(EXIT_PERIODS as usize).unwrap();
    assert!(
        !last.faults.contains(Faults::TASK_FAILED),
        "{}",
        last.faults
    );
    let texts = seen.log_texts();
    assert!(
        texts
            .iter()
            .any(|t| t.contains("task failed") && t.contains("how=4")),
        "{texts:?}"
    );
    // The hang safe-stopped the engaged vehicle: the run ended in a fault stop.
    let cause = summary
        .control
        .ended_in_fault
        .expect("ended in a fault safe stop");
    assert!(
        cause.contains(Faults::TASK_FAILED) || cause.contains(Faults::PERCEPTION_STALE),
        "{cause}"
    );
}

/// A frame source that fails every frame (a corrupt recording).
struct AlwaysFails;

impl PerceptionSource for AlwaysFails {
    fn perceive(&mut self, _ego: &EgoState) -> Perceived {
        Perceived::Failed
    }

    fn last_error(&self) -> Option<&str> {
        Some("frame source: corrupt")
    }
}

#[test]
fn failing_frames_are_counted_rate_limited_in_the_log_and_refused_by_control() {
    let seen = run_with(
        |d| RunOptions {
            // At the floor: 1 ms between frames, about 1000 failures a second.
            perception_min_period_ns: 0,
            max_ticks: Some(75),
            ..options(None, d)
        },
        |_| AlwaysFails,
    );
    let summary = seen.result.as_ref().unwrap();
    assert_eq!(summary.perception_failures, summary.perception_frames);
    // 1.5 s at the 1 ms floor: hundreds, not millions.
    assert!(
        (100..=1600).contains(&summary.perception_failures),
        "{summary:?}"
    );
    let texts = seen.log_texts();
    let reports = texts
        .iter()
        .filter(|t| t.contains("perception frames failed"))
        .count();
    assert!((1..=3).contains(&reports), "{reports} failure reports");
    assert!(!texts.iter().any(|t| t.contains("perception frame ")));
    let recs = seen.telemetry();
    assert!(recs
        .iter()
        .skip(5)
        .all(|r| r.faults.contains(Faults::PERCEPTION_ERROR)));
    assert!(seen
        .actuations
        .iter()
        .all(|(a, _)| a.state != RuntimeState::Engaged));
}

#[test]
fn an_exhausted_source_ends_perception_and_the_vehicle_safe_stops_on_staleness() {
    let seen = run_with(
        |d| RunOptions {
            max_ticks: Some(150),
            ..options(None, d)
        },
        |veh| {
            let mut left = 75u32;
            ScriptedPerception::new(move |ego: &EgoState| -> Perceived {
                if left == 0 {
                    return Perceived::Exhausted;
                }
                left -= 1;
                let v = veh.lock().unwrap();
                v.scripted(4.0, None, &EgoState { now_ns: 0, ..*ego })
            })
        },
    );
    let summary = seen.result.as_ref().expect("a clean end of perception");
    assert_eq!(summary.perception_frames, 75);
    assert!(
        !summary.faults_seen.contains(Faults::TASK_FAILED),
        "{summary:?}"
    );
    let cause = summary
        .control
        .ended_in_fault
        .expect("ended in a fault safe stop");
    assert!(cause.contains(Faults::PERCEPTION_STALE), "{cause}");
    let texts = seen.log_texts();
    assert!(
        texts
            .iter()
            .any(|t| t.contains("perception source exhausted")),
        "{texts:?}"
    );
    // Engaged until the results went stale, then the safe stop.
    assert!(seen
        .actuations
        .iter()
        .any(|(a, _)| a.state == RuntimeState::Engaged));
    assert_eq!(
        seen.actuations.last().map(|(a, _)| a.state),
        Some(RuntimeState::SafeStop)
    );
}
