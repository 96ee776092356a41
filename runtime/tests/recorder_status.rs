//! `STS_LogDegraded`: the control tick puts the recorder's health into the
//! status frame, and it does not change the vehicle's state or commands.

use neat_can::codec::RuntimeStatus;
use neat_runtime::rtlog::RtLogger;
use neat_runtime::{ControlCore, ControlParams, PerceptionResult, TickInput};
use std::sync::atomic::AtomicU64;

/// Runs `n` ticks (status every tick); returns the decoded status frames
/// and the actuation payloads.
fn run(degraded_from: Option<u64>, n: u64) -> (Vec<RuntimeStatus>, Vec<Vec<u8>>) {
    let params = ControlParams {
        status_every: 1,
        ..Default::default()
    };
    let mut core = ControlCore::new(params, &neat_models::ControllerConfig::default(), 0);
    let d = AtomicU64::new(0);
    let mut log = RtLogger::disabled(&d);
    let (mut status, mut act) = (Vec::new(), Vec::new());
    for tick in 0..n {
        let t = (tick + 1) * params.period_ns;
        core.set_log_degraded(degraded_from.is_some_and(|f| tick >= f));
        let input = TickInput {
            tick,
            deadline_ns: t,
            woke_ns: t,
            overran: false,
            perception: PerceptionResult::NONE,
            perception_read_ns: t,
            shutdown: false,
            tx_overflow: false,
            task_failed: false,
        };
        let mut clock = || t;
        let (frames, _) = core.tick(&input, &mut clock, &mut log);
        for f in frames {
            match neat_can::decode::<RuntimeStatus>(&f) {
                Ok((s, _)) => status.push(s),
                Err(_) => act.push(f.payload().to_vec()),
            }
        }
    }
    (status, act)
}

#[test]
fn log_degraded_reaches_the_status_frame_and_nothing_else() {
    let (clean, clean_act) = run(None, 10);
    assert_eq!(clean.len(), 10);
    assert!(clean.iter().all(|s| !s.log_degraded));
    let (deg, deg_act) = run(Some(4), 10);
    let bits: Vec<bool> = deg.iter().map(|s| s.log_degraded).collect();
    assert_eq!(
        bits,
        [false, false, false, false, true, true, true, true, true, true]
    );
    // Same state, faults and actuation either way.
    for (a, b) in clean.iter().zip(&deg) {
        assert_eq!((a.state, a.fault_bits), (b.state, b.fault_bits));
    }
    assert_eq!(clean_act, deg_act);
}
