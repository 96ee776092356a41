//! The real-time runner: the task set of `neat-rt run`.
//!
//! | task | thread | priority | period |
//! |---|---|---|---|
//! | control | dedicated, SCHED_FIFO `rt_control.fifo_priority`, pinned | highest | `period` (50 ms), absolute deadlines |
//! | CAN I/O | tokio current-thread runtime on its own thread | SCHED_FIFO control - 10 (when control has FIFO) | event-driven: rx frames, and tx when control rings the [`TxDoorbell`] (10 ms backstop) |
//! | perception | dedicated, pinned to another core | normal (or FIFO below control) | as fast as it can |
//! | logger | dedicated, niced | lowest | drains rings every 20 ms |
//!
//! The threads start from the task table ([`crate::tasks`]), in its order.
//! Tasks share data only through bounded lock-free channels; see
//! ARCHITECTURE.md ("Runtime tasks and channels") for writers, readers and
//! capacities. The control loop allocates nothing and takes no lock.
//!
//! Every task runs supervised ([`crate::supervise`]): a panic or an
//! unexpected exit sets `task_failed`, the run ends after its safe-stop
//! periods (sent by the CAN I/O task itself when the control task is the
//! one that died) and [`run`] returns the [`RuntimeError`].

use crate::can_io::{can_io, IoTask};
use crate::cell::{latest_cell, Spsc};
use crate::control::ControlParams;
pub use crate::control_task::ControlStats;
use crate::control_task::{control_task, ControlInputs};
use crate::gnss::GnssFix;
pub use crate::gnss::{GnssOptions, GnssStats};
use crate::gnss_task::{gnss_task, GnssCounters, GnssTask};
use crate::perception::{EgoState, PerceptionResult, PerceptionSource};
use crate::perception_task::perception_task;
use crate::rt::{CpuLatencyRequest, RtPolicy};
use crate::rtlog::{LogRing, RtLogger};
use crate::supervise::{inject, Fallback, PanicInjection, Supervision, Task, TaskEnd};
pub use crate::tasks::can_io_policy;
use crate::tasks::{start, task_set, Body, TaskOut};
use crate::telemetry::TickRecord;
use neat_can::{BusErrorFrame, CanError, CanFrame, CanRx, CanTx, RxEvent};
use neat_models::ControllerConfig;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

pub use crate::can_io::TxDoorbell;
pub use crate::perception_task::{MIN_PERCEPTION_PERIOD_NS, PERCEPTION_FAILURE_LOG_NS};
pub use crate::supervise::RuntimeError;

/// Capacity (slots) of the receive queue CAN I/O -> control.
pub const RX_SLOTS: usize = 256;
/// Capacity (slots) of the transmit queue control -> CAN I/O.
pub const TX_SLOTS: usize = 16;
/// Capacity (slots) of the telemetry ring control -> logger.
pub const TELEMETRY_SLOTS: usize = 512;
/// How often the CAN I/O task drains the transmit queue without being rung
/// (a safety net; normally the doorbell sends each tick's frames at once).
/// Where no eventfd can be had, the task polls every 1 ms instead.
pub const TX_BACKSTOP: std::time::Duration = std::time::Duration::from_millis(10);
/// A receive-path event as it crosses the queue (Copy, no heap).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RxItem {
    /// A data frame.
    Frame(CanFrame),
    /// An error frame.
    Error(BusErrorFrame),
    /// The interface went down (or a send failed because it is down).
    Down,
    /// Frames lost in the transport's receive buffer.
    Overrun(u64),
    /// Another receive error (counted).
    Other,
}

impl RxItem {
    pub(crate) fn from_result(r: Result<RxEvent, CanError>) -> Self {
        match r {
            Ok(RxEvent::Frame(f)) => RxItem::Frame(f),
            Ok(RxEvent::Error(e)) => RxItem::Error(e),
            Err(CanError::InterfaceDown) => RxItem::Down,
            Err(CanError::RxOverrun { lost }) => RxItem::Overrun(lost),
            Err(_) => RxItem::Other,
        }
    }

    pub(crate) fn into_result(self) -> Result<RxEvent, CanError> {
        match self {
            RxItem::Frame(f) => Ok(RxEvent::Frame(f)),
            RxItem::Error(e) => Ok(RxEvent::Error(e)),
            RxItem::Down => Err(CanError::InterfaceDown),
            RxItem::Overrun(lost) => Err(CanError::RxOverrun { lost }),
            RxItem::Other => Err(CanError::TxQueueFull),
        }
    }
}

/// Options of one real-time run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Control task parameters.
    pub params: ControlParams,
    /// Controller constants.
    pub controller: ControllerConfig,
    /// Control thread scheduling.
    pub rt_control: RtPolicy,
    /// Perception thread scheduling.
    pub rt_perception: RtPolicy,
    /// CPU wake-up latency bound held for the run, us ([`CpuLatencyRequest`];
    /// `None`: no request).
    pub cpu_latency_max_us: Option<u32>,
    /// Shortest time between two perception frames, ns (at least
    /// [`MIN_PERCEPTION_PERIOD_NS`]).
    pub perception_min_period_ns: u64,
    /// No perception result published for this long while the perception
    /// task runs is a task failure (`task_failed`), ns.
    pub perception_watchdog_ns: u64,
    /// HIL fault injection (`None` in a normal run; [`PanicInjection`]).
    pub inject_panic: Option<PanicInjection>,
    /// Safe-stop periods sent after a shutdown request before exiting (>= 3).
    pub exit_safe_stop_periods: u32,
    /// Stop after this many control ticks (None = until a signal).
    pub max_ticks: Option<u64>,
    /// Telemetry output file.
    pub telemetry_path: Option<PathBuf>,
    /// Binary log output file.
    pub log_path: Option<PathBuf>,
    /// Recorder limits (sync period, rotation).
    pub recording: crate::recorder::RecordingOptions,
}

impl RunOptions {
    /// Normal scheduling for a thread: no SCHED_FIFO, no pinning, no mlockall.
    pub const NO_REALTIME: RtPolicy = RtPolicy {
        fifo_priority: 0,
        cpu: None,
        mlockall: false,
    };

    /// A run of `params` with the default controller constants and none of
    /// the privileged or persistent parts: normal scheduling
    /// ([`RunOptions::NO_REALTIME`]) for both threads, no CPU latency
    /// request, no fault injection, nothing recorded, 3 safe-stop periods at
    /// the end, until a signal; perception at most every 50 ms, its watchdog
    /// 5 s. The base that tests and tools override field by field.
    pub fn unprivileged(params: ControlParams) -> Self {
        Self {
            params,
            controller: ControllerConfig::default(),
            rt_control: Self::NO_REALTIME,
            rt_perception: Self::NO_REALTIME,
            cpu_latency_max_us: None,
            perception_min_period_ns: 50_000_000,
            perception_watchdog_ns: 5_000_000_000,
            inject_panic: None,
            exit_safe_stop_periods: 3,
            max_ticks: None,
            telemetry_path: None,
            log_path: None,
            recording: crate::recorder::RecordingOptions::default(),
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    /// What the control task did (ticks, receive events, overruns,
    /// scheduling granted, loop time, the fault it ended in).
    pub control: ControlStats,
    /// Frames handed to the bus.
    pub frames_sent: u64,
    /// Frames refused by the transport.
    pub tx_errors: u64,
    /// Transmit-queue overflows (frames dropped before the bus).
    pub tx_dropped: u64,
    /// Receive events dropped because the queue was full.
    pub rx_dropped: u64,
    /// Perception results published.
    pub perception_frames: u64,
    /// Wake-up latencies of every tick, ns (fixed-size histogram).
    pub wake_latency: crate::stats::LatencyHistogram,
    /// Age of the perception result each tick used (tick wake-up minus the
    /// frame's capture time: from exposure where the cameras stamp it), ns;
    /// ticks without a result are not counted.
    pub perception_age: crate::stats::LatencyHistogram,
    /// Fault bits seen at least once.
    pub faults_seen: crate::Faults,
    /// Final state.
    pub final_state: Option<crate::State>,
    /// Perception frames that failed (published as errors).
    pub perception_failures: u64,
    /// The CPU wake-up latency bound held during the run, us (`None`: not
    /// requested, or refused with a warning).
    pub cpu_latency_held_us: Option<u32>,
    /// Log events dropped (control, perception rings).
    pub log_dropped: u64,
    /// What the recorder wrote, and its write errors (`log_degraded`).
    pub recorder: crate::recorder::RecorderStats,
    /// The GNSS task's counts (`None`: the route target came over CAN).
    pub gnss: Option<GnssStats>,
}

pub use crate::stats::percentiles;

/// Stop flag set from a signal handler (async-signal-safe: one atomic store).
static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_sig: libc::c_int) {
    SIGNALLED.store(true, Ordering::SeqCst);
}

/// Installs the shutdown signal handlers: SIGINT, SIGTERM, SIGHUP and
/// SIGQUIT all request the safe-stop shutdown (a closed terminal or the
/// terminal's quit key must not end the process without its safe-stop
/// frames and flushed logs). SIGPIPE is ignored: a vehicle process must not die because
/// whoever read its stdout went away; writes to a closed pipe then fail with
/// EPIPE, which the caller handles as an error.
pub fn install_signal_handlers() -> std::io::Result<()> {
    // SAFETY: setting a signal's disposition to SIG_IGN.
    if unsafe { libc::signal(libc::SIGPIPE, libc::SIG_IGN) } == libc::SIG_ERR {
        return Err(std::io::Error::last_os_error());
    }
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT] {
        // SAFETY: the handler only performs an atomic store; sigaction is
        // given a zeroed, then filled, struct.
        let rc = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// True once a shutdown signal arrived (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    SIGNALLED.load(Ordering::SeqCst)
}

/// Requests the same shutdown a signal would.
pub fn request_stop() {
    SIGNALLED.store(true, Ordering::SeqCst);
}

/// Counters and the end flag shared by the tasks of one run.
#[derive(Default)]
pub(crate) struct Counters {
    pub(crate) done: AtomicBool,
    pub(crate) frames_sent: AtomicU64,
    pub(crate) tx_errors: AtomicU64,
    pub(crate) tx_dropped: AtomicU64,
    pub(crate) rx_dropped: AtomicU64,
    pub(crate) control_log_dropped: AtomicU64,
    pub(crate) perception_log_dropped: AtomicU64,
    pub(crate) recorder: crate::recorder::Health,
    pub(crate) can_log_dropped: AtomicU64,
    /// The CAN I/O task has ended (its last frames are in the CAN log ring).
    pub(crate) can_io_done: AtomicBool,
}

/// Sets its flag when dropped (also when the thread unwinds).
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// Sets the end flag and wakes the CAN I/O task: the tasks started end.
fn end_run(c: &Counters, bell: Option<&TxDoorbell>) {
    c.done.store(true, Ordering::SeqCst);
    if let Some(b) = bell {
        b.ring();
    }
}

/// Ends the run when dropped (also when the control thread unwinds).
struct EndsRun<'a> {
    c: &'a Counters,
    bell: Option<&'a TxDoorbell>,
}

impl Drop for EndsRun<'_> {
    fn drop(&mut self) {
        end_run(self.c, self.bell);
    }
}

/// What the tasks handed back, gathered as they are joined.
#[derive(Default)]
struct Outputs {
    control: ControlStats,
    perception: (u64, u64),
    logger: crate::recorder::RecorderOut,
}

impl Outputs {
    fn take(&mut self, joined: std::thread::Result<Option<TaskOut>>) {
        match joined {
            Ok(Some(TaskOut::Control(s))) => self.control = s,
            Ok(Some(TaskOut::Perception(n))) => self.perception = n,
            Ok(Some(TaskOut::Logger(r))) => self.logger = *r,
            _ => {}
        }
    }
}

/// Runs the task set until `max_ticks` or a shutdown signal, then sends
/// safe-stop frames for `exit_safe_stop_periods` periods and returns.
/// `open_bus` is called on the CAN I/O thread inside its tokio runtime.
/// A task that panics or exits early ends the run the same way (safe-stop
/// periods, `task_failed` set) and makes it return
/// [`RuntimeError::TaskPanicked`] / [`RuntimeError::TaskExited`].
pub fn run<T: CanTx + 'static, R: CanRx + 'static>(
    opts: &RunOptions,
    open_bus: impl FnOnce() -> Result<(T, R), CanError> + Send,
    perception: impl PerceptionSource + 'static,
) -> Result<RunSummary, RuntimeError> {
    run_with_gnss(opts, None, open_bus, perception)
}

/// [`run`], with the route target planned from GNSS fixes when `gnss` is
/// given: a `neat-gnss` thread reads gpsd ([`crate::gnss_task`]) and
/// publishes fixes to a latest-value cell the control task reads each tick.
pub fn run_with_gnss<T, R, P, F>(
    opts: &RunOptions,
    gnss: Option<GnssOptions>,
    open_bus: F,
    perception: P,
) -> Result<RunSummary, RuntimeError>
where
    T: CanTx + 'static,
    R: CanRx + 'static,
    P: PerceptionSource + 'static,
    F: FnOnce() -> Result<(T, R), CanError> + Send,
{
    let mut rx_q: Spsc<(RxItem, u64), RX_SLOTS> = Spsc::new();
    let mut tx_q: Spsc<CanFrame, TX_SLOTS> = Spsc::new();
    let mut tel_q: Spsc<TickRecord, TELEMETRY_SLOTS> = Spsc::new();
    let mut clog: LogRing = LogRing::new();
    let mut plog: LogRing = LogRing::new();
    let mut can_log: crate::canlog::CanLogRing = Spsc::new();
    let (mut pub_perc, sub_perc) = latest_cell(PerceptionResult::NONE);
    // Camera health for `NEAT_CameraStatus`, taken before the source moves
    // to its thread.
    let camera_status = perception.camera_status();
    let (pub_ego, mut sub_ego) = latest_cell(EgoState::default());
    let (pub_gnss, sub_gnss) = latest_cell(GnssFix::default());
    let gnss_counters = GnssCounters::default();
    let gnss_limits = gnss.as_ref().map(|g| g.limits);
    let c = Counters::default();
    let sup = Supervision::new();
    let (rx_prod, rx_cons) = rx_q.split();
    let (tx_prod, tx_cons) = tx_q.split();
    let (tel_prod, mut tel_cons) = tel_q.split();
    let (clog_prod, mut clog_cons) = clog.split();
    let (plog_prod, mut plog_cons) = plog.split();
    let (can_log_prod, mut can_log_cons) = can_log.split();

    // Process-wide and held to the end of the run; refusal degrades like SCHED_FIFO's.
    let latency = opts.cpu_latency_max_us.and_then(|us| {
        CpuLatencyRequest::hold(us)
            .map_err(
                |e| tracing::warn!(error = %e, "running without a CPU wake-up latency request"),
            )
            .ok()
    });

    // Open the bus first so that a missing interface is an error, not a hang.
    let (bus_ok_tx, bus_ok_rx) = std::sync::mpsc::channel::<Result<(), RuntimeError>>();
    let bell = TxDoorbell::new();
    if bell.is_none() {
        tracing::warn!(
            "no eventfd for the CAN transmit doorbell; polling the transmit queue every 1 ms"
        );
    }
    let bell = bell.as_ref();

    let tasks = task_set(&opts.rt_control, &opts.rt_perception, gnss.is_some());
    let gnss_on = gnss.is_some();
    let result = std::thread::scope(|s| {
        let (c, sup) = (&c, &sup);
        let inject_panic = opts.inject_panic;
        // --- The bodies of the table's rows.
        let io_task = IoTask {
            c,
            sup,
            bell,
            backstop: TX_BACKSTOP,
            fallback: Fallback::new(opts.params.supervisor, opts.params.status_every),
            fallback_periods: opts.exit_safe_stop_periods.max(3),
            period: std::time::Duration::from_nanos(opts.params.period_ns),
            inject: inject_panic,
            tap: opts.recording.can_log.as_ref().map(|o| {
                crate::canlog::CanTap::new(can_log_prod, &c.can_log_dropped, o.sent_frames_echoed)
            }),
        };
        let can_io_body: Body<'_> = Box::new(move |_| {
            let _done = SetOnDrop(&c.can_io_done);
            if can_io(open_bus, rx_prod, tx_cons, bus_ok_tx, io_task)
                && !c.done.load(Ordering::SeqCst)
            {
                sup.mark(
                    Task::CanIo,
                    TaskEnd::Exited,
                    "returned while the control task still ran",
                );
            }
            TaskOut::Done
        });
        let pmin = opts.perception_min_period_ns;
        let perception_body: Body<'_> = Box::new(move |_| {
            TaskOut::Perception(perception_task(
                perception,
                pmin,
                &mut sub_ego,
                &mut pub_perc,
                plog_prod,
                c,
                sup,
                inject_panic,
            ))
        });
        let counters = &gnss_counters;
        // Not a supervised task: without it no fix arrives and the vehicle
        // stays stopped on `route_timeout`.
        let gnss_body = gnss.map(|g| -> Body<'_> {
            Box::new(move |_| {
                gnss_task(GnssTask {
                    addr: g.gpsd,
                    planner: g.planner,
                    out: pub_gnss,
                    counters,
                    done: &c.done,
                });
                TaskOut::Done
            })
        });
        let logger_body: Body<'_> = Box::new(move |_| {
            if let Some(i) = inject_panic.filter(|i| i.task == Task::Logger) {
                // Armed for the logger: it waits for the trigger and
                // dies there, with all it had not yet written.
                while !c.done.load(Ordering::SeqCst) {
                    inject(Some(&i), Task::Logger, sup.ticks());
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
            }
            let out = crate::recorder::recorder_task(
                opts.telemetry_path.as_deref(),
                opts.log_path.as_deref(),
                &opts.recording,
                crate::recorder::Inputs {
                    tel: &mut tel_cons,
                    clog: &mut clog_cons,
                    plog: &mut plog_cons,
                    done: &c.done,
                    can: &mut can_log_cons,
                    can_dropped: &c.can_log_dropped,
                    can_io_done: &c.can_io_done,
                    control_dropped: &c.control_log_dropped,
                    perception_dropped: &c.perception_log_dropped,
                    health: &c.recorder,
                },
            );
            if !c.done.load(Ordering::SeqCst) {
                sup.mark(
                    Task::Logger,
                    TaskEnd::Exited,
                    "returned while the control task still ran",
                );
            }
            TaskOut::Logger(Box::new(out))
        });
        let control_inputs = ControlInputs {
            opts,
            rx: rx_cons,
            tx: tx_prod,
            tel: tel_prod,
            perception: sub_perc,
            ego: pub_ego,
            log: RtLogger::new(clog_prod, &c.control_log_dropped),
            c,
            sup,
            bell,
            camera_status,
            gnss: gnss_limits.map(|l| (l, sub_gnss)),
        };
        let control_body: Body<'_> = Box::new(move |granted| {
            // Also after a panic: the CAN I/O task, woken, sends the
            // safe-stop periods itself ([`Fallback`]) and ends.
            let _end = EndsRun { c, bell };
            TaskOut::Control(control_task(control_inputs, granted))
        });
        let mut bodies = [
            (Some(Task::CanIo), Some(can_io_body)),
            (Some(Task::Perception), Some(perception_body)),
            (None, gnss_body),
            (Some(Task::Logger), Some(logger_body)),
            (Some(Task::Control), Some(control_body)),
        ];

        // --- The threads, in the table's order.
        let mut started = Vec::with_capacity(tasks.len());
        for spec in &tasks {
            let Some(body) = bodies
                .iter_mut()
                .find(|(t, _)| *t == spec.task)
                .and_then(|(_, b)| b.take())
            else {
                continue;
            };
            let handle = match (start(s, *spec, sup, body), spec.task) {
                (Ok(h), _) => h,
                (Err(e), None) => {
                    tracing::error!(error = %e, "cannot start the {} thread", spec.what);
                    continue;
                }
                (Err(source), Some(task)) => {
                    // Ends the tasks already started.
                    end_run(c, bell);
                    return Err(RuntimeError::Spawn { task, source });
                }
            };
            if spec.opens_bus {
                // Open the bus first so that a missing interface is an error, not a hang.
                let refused = match bus_ok_rx.recv() {
                    Ok(Ok(())) => None,
                    Ok(Err(e)) => Some(e),
                    // The task ended without a word: it died opening the bus.
                    Err(_) => Some(sup.error().unwrap_or(RuntimeError::TaskExited {
                        task: spec.task.unwrap_or(Task::CanIo),
                    })),
                };
                if let Some(e) = refused {
                    let _ = handle.join();
                    return Err(e);
                }
            }
            started.push((spec.task, handle));
        }

        // --- The end: control first, the others run until it is done.
        let mut outs = Outputs::default();
        if let Some(i) = started.iter().position(|(t, _)| *t == Some(Task::Control)) {
            outs.take(started.remove(i).1.join());
        }
        end_run(c, bell);
        for (_, h) in started {
            outs.take(h.join());
        }
        let gnss = gnss_on.then(|| {
            let n = |a: &AtomicU64| a.load(Ordering::SeqCst);
            let g = &gnss_counters;
            GnssStats {
                tpv: n(&g.tpv),
                fixes: n(&g.fixes),
                bad_lines: n(&g.bad_lines) + n(&g.long_lines),
                disconnects: n(&g.disconnects),
            }
        });
        if let Some(e) = sup.error() {
            return Err(e);
        }
        let (perception_frames, perception_failures) = outs.perception;
        let rec = outs.logger;
        Ok(RunSummary {
            control: outs.control,
            frames_sent: c.frames_sent.load(Ordering::SeqCst),
            tx_errors: c.tx_errors.load(Ordering::SeqCst),
            tx_dropped: c.tx_dropped.load(Ordering::SeqCst),
            rx_dropped: c.rx_dropped.load(Ordering::SeqCst),
            perception_frames,
            wake_latency: rec.wake,
            perception_age: rec.perception_age,
            faults_seen: rec.faults,
            final_state: rec.state,
            perception_failures,
            cpu_latency_held_us: latency.as_ref().map(CpuLatencyRequest::max_us),
            log_dropped: c.control_log_dropped.load(Ordering::SeqCst)
                + c.perception_log_dropped.load(Ordering::SeqCst),
            recorder: rec.stats,
            gnss,
        })
    });
    drop(latency);
    result
}

/// `TASK_FAILED` log events: the kind of a watchdog trip (next to
/// [`TaskEnd::Panicked`] and [`TaskEnd::Exited`]).
pub const TASK_FAILED_WATCHDOG: u64 = 4;
