//! The control task of the real-time task set: one [`ControlCore`] tick per
//! period on absolute deadlines, fed by the CAN I/O and perception tasks
//! through lock-free channels, its frames and telemetry handed back the
//! same way (see [`crate::realtime`]).

use crate::can_io::TxDoorbell;
use crate::cell::{Publisher, Subscriber};
use crate::control::{ControlCore, TickInput};
use crate::gnss::{GnssFix, GnssLimits};
use crate::perception::{EgoState, PerceptionResult};
use crate::realtime::{
    stop_requested, Counters, RunOptions, RxItem, RX_SLOTS, TASK_FAILED_WATCHDOG, TELEMETRY_SLOTS,
    TX_SLOTS,
};
use crate::rt::{monotonic_ns, PeriodicTimer, RtGranted};
use crate::rtlog::{self, RtLogger};
use crate::supervise::{inject, Supervision, Task, TaskEnd};
use crate::telemetry::TickRecord;
use neat_can::CanFrame;
use std::sync::atomic::Ordering;

/// What the control task did in a run ([`crate::realtime::RunSummary::control`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct ControlStats {
    /// Control ticks run.
    pub ticks: u64,
    /// Receive events taken from the CAN I/O task.
    pub rx_events: u64,
    /// Deadline overruns.
    pub overruns: u64,
    /// Scheduling granted to the control thread.
    pub granted: RtGranted,
    /// Wall time of the control loop (start to its last tick), ns; the
    /// tick rate is `ticks / elapsed_ns`.
    pub elapsed_ns: u64,
    /// The faults that had put the vehicle in a safe stop when the run's
    /// end began (`None`: it was not in a fault safe stop).
    pub ended_in_fault: Option<crate::Faults>,
}

/// The control task's ends of the run's channels and shared state.
pub(crate) struct ControlInputs<'q> {
    /// The run's options.
    pub opts: &'q RunOptions,
    /// Receive events from the CAN I/O task.
    pub rx: heapless::spsc::Consumer<'q, (RxItem, u64), RX_SLOTS>,
    /// Frames to the CAN I/O task.
    pub tx: heapless::spsc::Producer<'q, CanFrame, TX_SLOTS>,
    /// Per-tick records to the logger.
    pub tel: heapless::spsc::Producer<'q, TickRecord, TELEMETRY_SLOTS>,
    /// The newest perception result.
    pub perception: Subscriber<PerceptionResult>,
    /// Speed and route target for perception.
    pub ego: Publisher<EgoState>,
    /// The control log.
    pub log: RtLogger<'q>,
    /// Run counters and the end flag.
    pub c: &'q Counters,
    /// Task liveness.
    pub sup: &'q Supervision,
    /// Rung after a tick's frames are queued (`None`: CAN I/O polls).
    pub bell: Option<&'q TxDoorbell>,
    /// Camera health for `NEAT_CameraStatus` (`None`: no V4L2 cameras).
    pub camera_status: Option<std::sync::Arc<neat_cameras::SharedStatus>>,
    /// GNSS limits and fixes (`None`: the route target comes over CAN).
    pub gnss: Option<(GnssLimits, Subscriber<GnssFix>)>,
}

/// Runs the control loop until the run's end (a shutdown request,
/// `max_ticks`, a dead task) and its safe-stop periods; `granted` is what
/// the thread's scheduling obtained.
pub(crate) fn control_task(inputs: ControlInputs<'_>, granted: RtGranted) -> ControlStats {
    let ControlInputs {
        opts,
        mut rx,
        mut tx,
        mut tel,
        mut perception,
        mut ego,
        mut log,
        c,
        sup,
        bell,
        camera_status,
        mut gnss,
    } = inputs;
    let p = opts.params;
    let start = monotonic_ns();
    let mut core = ControlCore::new(p, &opts.controller, start);
    core.set_camera_status(camera_status);
    if let Some((limits, _)) = &gnss {
        core.enable_gnss(*limits);
    }
    let mut timer = PeriodicTimer::starting_at(p.period_ns, start + p.period_ns);
    log.log(
        start,
        rtlog::id::START,
        &[p.period_ns, granted.fifo as u64, granted.mlocked as u64],
    );
    let mut rx_events = 0u64;
    // Ticks since the run's end began (a shutdown request, `max_ticks`, a dead task).
    let mut ending_ticks: Option<u32> = None;
    let mut shutdown = false;
    let mut failure_logged = false;
    let mut watchdog_tripped = false;
    let mut ended_in_fault = None;
    let mut safe_stop_cause = crate::Faults::NONE;
    let mut tick = 0u64;
    let mut tx_overflow = false;
    let mut clock = monotonic_ns;
    loop {
        let wake = timer.wait();
        inject(opts.inject_panic.as_ref(), Task::Control, tick);
        while let Some((item, t)) = rx.dequeue() {
            core.link_mut().on_event(item.into_result(), t);
            rx_events += 1;
        }
        let result = perception.latest();
        let read_ns = monotonic_ns();
        // Watchdog: a live perception task that publishes nothing (a hung
        // frame source or inference) is a failed task, not only a stale result.
        let last_result_ns = if result.seq != 0 {
            result.done_ns
        } else {
            start
        };
        let hung = sup.end(Task::Perception) == TaskEnd::Running
            && read_ns.saturating_sub(last_result_ns) > opts.perception_watchdog_ns;
        if hung != watchdog_tripped {
            watchdog_tripped = hung;
            if hung {
                log.log(
                    wake.woke_ns,
                    rtlog::id::TASK_FAILED,
                    &[Task::Perception as u64, TASK_FAILED_WATCHDOG],
                );
            }
        }
        let dead = sup.failed();
        if dead && !failure_logged {
            failure_logged = true;
            if let Some((task, end)) = sup.first_failed() {
                log.log(
                    wake.woke_ns,
                    rtlog::id::TASK_FAILED,
                    &[task as u64, end as u64],
                );
            }
        }
        if !shutdown && (stop_requested() || opts.max_ticks.is_some_and(|m| tick >= m)) {
            shutdown = true;
            log.log(wake.woke_ns, rtlog::id::SHUTDOWN, &[tick]);
        }
        if (shutdown || dead) && ending_ticks.is_none() {
            ending_ticks = Some(0);
            if core.state() == crate::State::SafeStop {
                ended_in_fault = Some(safe_stop_cause);
            }
        }
        let input = TickInput {
            tick,
            deadline_ns: wake.deadline_ns,
            woke_ns: wake.woke_ns,
            // Late past a whole period (deadlines skipped) is a miss too.
            overran: wake.overran || wake.skipped > 0,
            perception: result,
            perception_read_ns: read_ns,
            shutdown,
            tx_overflow,
            task_failed: dead || hung,
        };
        let before = core.state();
        if let Some((_, fixes)) = gnss.as_mut() {
            core.set_gnss_fix(fixes.latest());
        }
        core.set_log_degraded(c.recorder.degraded());
        let (frames, rec) = core.tick(&input, &mut clock, &mut log);
        if core.state() == crate::State::SafeStop && before != crate::State::SafeStop {
            safe_stop_cause = rec.faults;
        }
        tx_overflow = false;
        for f in &frames {
            if tx.enqueue(*f).is_err() {
                c.tx_dropped.fetch_add(1, Ordering::Relaxed);
                // Reported to the supervisor on the next tick (TX_OVERFLOW).
                tx_overflow = true;
            }
        }
        if let (false, Some(b)) = (frames.is_empty(), bell) {
            b.ring();
        }
        let _ = tel.enqueue(rec);
        let vin = core.ego_inputs();
        ego.publish(EgoState {
            now_ns: wake.woke_ns,
            speed_mps: vin.speed_mps,
            target_m: vin.target_m,
        });
        tick += 1;
        sup.set_ticks(tick);
        crate::notify::control_tick_done();
        if let Some(n) = ending_ticks.as_mut() {
            *n += 1;
            if *n >= opts.exit_safe_stop_periods.max(3) {
                break;
            }
        }
    }
    ControlStats {
        ticks: tick,
        rx_events,
        overruns: core.overruns().count,
        granted,
        elapsed_ns: monotonic_ns().saturating_sub(start),
        ended_in_fault,
    }
}
