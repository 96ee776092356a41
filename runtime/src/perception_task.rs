//! The perception task of the real-time runner: runs a
//! [`PerceptionSource`] frame after frame and publishes each result with its
//! capture time (the camera exposure time where the source has one), never
//! faster than its minimum period; a failed frame is published as an error
//! (the control task then refuses to drive on it), counted, and logged at
//! most once per [`PERCEPTION_FAILURE_LOG_NS`] with the count; an exhausted
//! source (the end of a recorded drive) ends the task.

use crate::cell::{Publisher, Subscriber};
use crate::perception::{EgoState, PerceptionResult, PerceptionSource};
use crate::realtime::Counters;
use crate::rt::monotonic_ns;
use crate::rtlog::{self, RtLogger};
use crate::supervise::{inject, PanicInjection, Supervision, Task};
use std::sync::atomic::Ordering;

/// The shortest time between two perception frames whatever the options
/// say, ns: a source that returns at once (a script, a failing recording)
/// must not spin a core and flood the log.
pub const MIN_PERCEPTION_PERIOD_NS: u64 = 1_000_000;
/// Perception frame failures are logged at most this often, with a count.
pub const PERCEPTION_FAILURE_LOG_NS: u64 = 1_000_000_000;

/// Runs perception until the run ends or the source is exhausted; returns
/// the results published and how many of them were failures.
#[allow(clippy::too_many_arguments)]
pub(crate) fn perception_task<P: PerceptionSource>(
    mut perception: P,
    min_period_ns: u64,
    ego: &mut Subscriber<EgoState>,
    out: &mut Publisher<PerceptionResult>,
    log_prod: heapless::spsc::Producer<'_, rtlog::Event, { rtlog::RING_SLOTS }>,
    c: &Counters,
    sup: &Supervision,
    inject_panic: Option<PanicInjection>,
) -> (u64, u64) {
    let mut log = RtLogger::new(log_prod, &c.perception_log_dropped);
    let min_period_ns = min_period_ns.max(MIN_PERCEPTION_PERIOD_NS);
    let mut seq = 0u64;
    let (mut failures, mut failures_logged) = (0u64, 0u64);
    let mut failure_logged_ns: Option<u64> = None;
    while !c.done.load(Ordering::SeqCst) {
        inject(inject_panic.as_ref(), Task::Perception, sup.ticks());
        let t0 = monotonic_ns();
        let mut e = ego.latest();
        e.now_ns = t0;
        let res = perception.perceive(&e);
        let done = monotonic_ns();
        // The frame's exposure time where the source stamps one (cameras),
        // else when the frame was taken.
        let capture = perception.capture_ns().unwrap_or(t0);
        match res {
            crate::Perceived::Exhausted => {
                // Nothing more to see: the task ends, results go stale and
                // the control task safe-stops.
                log.log(done, rtlog::id::PERCEPTION_ENDED, &[seq, failures]);
                tracing::info!(
                    results = seq,
                    "perception source exhausted; perception ends"
                );
                break;
            }
            crate::Perceived::Failed => {
                seq += 1;
                failures += 1;
                out.publish(PerceptionResult::from_perceived(seq, capture, done, &res));
                // Counted every time, logged at most once per interval.
                if failure_logged_ns.is_none_or(|t| done - t >= PERCEPTION_FAILURE_LOG_NS) {
                    log.log(
                        done,
                        rtlog::id::PERCEPTION_FAILED,
                        &[seq, failures - failures_logged, failures],
                    );
                    tracing::warn!(
                        failures_since_last_report = failures - failures_logged,
                        failures,
                        error = perception.last_error().unwrap_or("unknown"),
                        "perception frame failed"
                    );
                    failures_logged = failures;
                    failure_logged_ns = Some(done);
                }
            }
            _ => {
                seq += 1;
                let r = PerceptionResult::from_perceived(seq, capture, done, &res);
                out.publish(r);
                log.log(
                    done,
                    rtlog::id::PERCEPTION_DONE,
                    &[seq, done.saturating_sub(capture), r.red_light as u64],
                );
            }
        }
        let next = t0 + min_period_ns;
        while monotonic_ns() < next && !c.done.load(Ordering::SeqCst) {
            crate::rt::sleep_until_ns(next.min(monotonic_ns() + 10_000_000));
        }
    }
    (seq, failures)
}
