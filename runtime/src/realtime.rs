//! The real-time runner: the task set of `neat-rt run`.
//!
//! | task | thread | priority | period |
//! |---|---|---|---|
//! | control | dedicated, SCHED_FIFO `rt_control.fifo_priority`, pinned | highest | `period` (50 ms), absolute deadlines |
//! | CAN I/O | tokio current-thread runtime on its own thread | SCHED_FIFO control - 10 (when control has FIFO) | event-driven: rx frames, and tx when control rings the [`TxDoorbell`] (10 ms backstop) |
//! | perception | dedicated, pinned to another core | normal (or FIFO below control) | as fast as it can |
//! | logger | dedicated, niced | lowest | drains rings every 20 ms |
//!
//! Tasks share data only through the channels in [`Channels`]; see
//! ARCHITECTURE.md ("Runtime tasks and channels") for writers, readers and
//! capacities. The control loop allocates nothing and takes no lock.

use crate::cell::{latest_cell, Publisher, Spsc, Subscriber};
use crate::control::{ControlCore, ControlParams, TickInput};
use crate::perception::{EgoState, PerceptionResult, PerceptionSource};
use crate::rt::{
    apply_realtime, monotonic_ns, CpuLatencyRequest, PeriodicTimer, RtGranted, RtPolicy,
};
use crate::rtlog::{self, LogRing, LogWriter, RtLogger};
use crate::telemetry::{self, TickRecord};
use neat_can::{BusErrorFrame, CanError, CanFrame, CanRx, CanTx, RxEvent};
use neat_models::ControllerConfig;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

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

/// Wakes the CAN I/O task as soon as the control task has queued frames,
/// instead of at its next poll: an eventfd. Ringing is one non-blocking
/// `write` (no lock, no allocation, never blocks: with the counter saturated
/// a wake-up is already pending); the I/O task awaits it on its tokio reactor.
/// Hand-written over `nix`'s eventfd because tokio has no cross-thread wake-up
/// that a non-async real-time thread can trigger without taking a lock.
pub struct TxDoorbell(nix::sys::eventfd::EventFd);

impl TxDoorbell {
    /// A new doorbell; `None` where the kernel refuses an eventfd.
    pub fn new() -> Option<Self> {
        use nix::sys::eventfd::{EfdFlags, EventFd};
        EventFd::from_flags(EfdFlags::EFD_NONBLOCK | EfdFlags::EFD_CLOEXEC)
            .ok()
            .map(Self)
    }

    /// Signals that frames are waiting (real-time safe).
    pub fn ring(&self) {
        let _ = self.0.write(1);
    }

    /// Takes the pending rings (non-blocking; nothing pending is fine).
    fn clear(&self) {
        let _ = self.0.read();
    }
}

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
    fn from_result(r: Result<RxEvent, CanError>) -> Self {
        match r {
            Ok(RxEvent::Frame(f)) => RxItem::Frame(f),
            Ok(RxEvent::Error(e)) => RxItem::Error(e),
            Err(CanError::InterfaceDown) => RxItem::Down,
            Err(CanError::RxOverrun { lost }) => RxItem::Overrun(lost),
            Err(_) => RxItem::Other,
        }
    }

    fn into_result(self) -> Result<RxEvent, CanError> {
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
    /// Shortest time between two perception frames, ns (0 = as fast as possible).
    pub perception_min_period_ns: u64,
    /// Safe-stop periods sent after a shutdown request before exiting (>= 3).
    pub exit_safe_stop_periods: u32,
    /// Stop after this many control ticks (None = until a signal).
    pub max_ticks: Option<u64>,
    /// Telemetry output file.
    pub telemetry_path: Option<PathBuf>,
    /// Binary log output file.
    pub log_path: Option<PathBuf>,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    /// Control ticks run.
    pub ticks: u64,
    /// Frames handed to the bus.
    pub frames_sent: u64,
    /// Frames refused by the transport.
    pub tx_errors: u64,
    /// Transmit-queue overflows (frames dropped before the bus).
    pub tx_dropped: u64,
    /// Receive events taken by the control task.
    pub rx_events: u64,
    /// Receive events dropped because the queue was full.
    pub rx_dropped: u64,
    /// Perception results published.
    pub perception_frames: u64,
    /// Wall time of the control loop (start to its last tick), ns; the
    /// tick rate is `ticks / elapsed_ns`.
    pub elapsed_ns: u64,
    /// Deadline overruns.
    pub overruns: u64,
    /// Wake-up latencies of every tick, ns (for statistics).
    pub wake_latency_ns: Vec<u64>,
    /// Fault bits seen at least once.
    pub faults_seen: crate::Faults,
    /// Final state.
    pub final_state: Option<crate::State>,
    /// Scheduling granted to the control thread.
    pub granted: RtGranted,
    /// The CPU wake-up latency bound held during the run, us (`None`: not
    /// requested, or refused with a warning).
    pub cpu_latency_held_us: Option<u32>,
    /// Log events dropped (control, perception rings).
    pub log_dropped: u64,
}

/// Min, p50, p99, p99.9, max of a sample set (ns); zeros if empty.
pub fn percentiles(samples: &[u64]) -> [u64; 5] {
    if samples.is_empty() {
        return [0; 5];
    }
    let mut v = samples.to_vec();
    v.sort_unstable();
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    [v[0], q(0.5), q(0.99), q(0.999), v[v.len() - 1]]
}

/// Stop flag set from a signal handler (async-signal-safe: one atomic store).
static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_sig: libc::c_int) {
    SIGNALLED.store(true, Ordering::SeqCst);
}

/// Installs SIGINT and SIGTERM handlers that request a safe-stop shutdown.
pub fn install_signal_handlers() -> std::io::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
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

/// True once SIGINT/SIGTERM arrived (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    SIGNALLED.load(Ordering::SeqCst)
}

/// Requests the same shutdown a signal would.
pub fn request_stop() {
    SIGNALLED.store(true, Ordering::SeqCst);
}

#[derive(Default)]
struct Counters {
    done: AtomicBool,
    frames_sent: AtomicU64,
    tx_errors: AtomicU64,
    tx_dropped: AtomicU64,
    rx_dropped: AtomicU64,
    control_log_dropped: AtomicU64,
    perception_log_dropped: AtomicU64,
}

/// Runs the task set until `max_ticks` or a shutdown signal, then sends
/// safe-stop frames for `exit_safe_stop_periods` periods and returns.
/// `open_bus` is called on the CAN I/O thread inside its tokio runtime.
pub fn run<T, R, P, F>(
    opts: &RunOptions,
    open_bus: F,
    perception: P,
) -> Result<RunSummary, CanError>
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
    let (mut pub_perc, mut sub_perc) = latest_cell(PerceptionResult::NONE);
    let (mut pub_ego, mut sub_ego) = latest_cell(EgoState::default());
    let c = Counters::default();
    let (rx_prod, mut rx_cons) = rx_q.split();
    let (mut tx_prod, tx_cons) = tx_q.split();
    let (mut tel_prod, mut tel_cons) = tel_q.split();
    let (clog_prod, mut clog_cons) = clog.split();
    let (plog_prod, mut plog_cons) = plog.split();

    // Process-wide and held to the end of the run; refusal degrades like SCHED_FIFO's.
    let latency = opts.cpu_latency_max_us.and_then(|us| {
        CpuLatencyRequest::hold(us)
            .map_err(
                |e| tracing::warn!(error = %e, "running without a CPU wake-up latency request"),
            )
            .ok()
    });

    // Open the bus first so that a missing interface is an error, not a hang.
    let (bus_ok_tx, bus_ok_rx) = std::sync::mpsc::channel::<Result<(), CanError>>();
    let bell = TxDoorbell::new();
    if bell.is_none() {
        tracing::warn!(
            "no eventfd for the CAN transmit doorbell; polling the transmit queue every 1 ms"
        );
    }
    let bell = bell.as_ref();

    let result = std::thread::scope(|s| {
        let c = &c;
        // --- CAN I/O: tokio current-thread runtime.
        let io = std::thread::Builder::new()
            .name("neat-can-io".into())
            .spawn_scoped(s, move || {
                let _ = apply_realtime(&can_io_policy(&opts.rt_control), "CAN I/O");
                can_io(open_bus, rx_prod, tx_cons, c, bus_ok_tx, bell, TX_BACKSTOP)
            })
            .map_err(|_| CanError::InterfaceDown)?;
        match bus_ok_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = io.join();
                return Err(e);
            }
            Err(_) => {
                let _ = io.join();
                return Err(CanError::InterfaceDown);
            }
        }

        // --- Perception.
        let popts = opts.rt_perception;
        let pmin = opts.perception_min_period_ns;
        let perc = std::thread::Builder::new()
            .name("neat-perception".into())
            .spawn_scoped(s, move || {
                perception_task(
                    perception,
                    &popts,
                    pmin,
                    &mut sub_ego,
                    &mut pub_perc,
                    plog_prod,
                    c,
                )
            })
            .map_err(|_| CanError::InterfaceDown)?;

        // --- Logger (lowest priority).
        let tpath = opts.telemetry_path.clone();
        let lpath = opts.log_path.clone();
        let logger = std::thread::Builder::new()
            .name("neat-logger".into())
            .spawn_scoped(s, move || {
                logger_task(
                    tpath,
                    lpath,
                    &mut tel_cons,
                    &mut clog_cons,
                    &mut plog_cons,
                    c,
                )
            })
            .map_err(|_| CanError::InterfaceDown)?;

        // --- Control (this scope's highest-priority thread).
        let control = std::thread::Builder::new()
            .name("neat-control".into())
            .spawn_scoped(s, move || {
                let granted = apply_realtime(&opts.rt_control, "control");
                let mut logger = RtLogger::new(clog_prod, &c.control_log_dropped);
                let out = control_task(
                    opts,
                    &mut rx_cons,
                    &mut tx_prod,
                    &mut tel_prod,
                    &mut sub_perc,
                    &mut pub_ego,
                    &mut logger,
                    granted,
                    c,
                    bell,
                );
                c.done.store(true, Ordering::SeqCst);
                out
            })
            .map_err(|_| CanError::InterfaceDown)?;
        let ctl = control.join();
        c.done.store(true, Ordering::SeqCst);
        // Wake the I/O task (also after a control panic): it sends what is
        // left and ends.
        if let Some(b) = bell {
            b.ring();
        }
        let _ = io.join();
        let perception_frames = perc.join().unwrap_or(0);
        let (wake, faults_seen, final_state) = logger.join().unwrap_or_default();
        let (ticks, rx_events, overruns, granted, control_ns) = ctl.unwrap_or_default();
        Ok(RunSummary {
            ticks,
            frames_sent: c.frames_sent.load(Ordering::SeqCst),
            tx_errors: c.tx_errors.load(Ordering::SeqCst),
            tx_dropped: c.tx_dropped.load(Ordering::SeqCst),
            rx_events,
            rx_dropped: c.rx_dropped.load(Ordering::SeqCst),
            perception_frames,
            elapsed_ns: control_ns,
            overruns,
            wake_latency_ns: wake,
            faults_seen,
            final_state,
            granted,
            cpu_latency_held_us: latency.as_ref().map(CpuLatencyRequest::max_us),
            log_dropped: c.control_log_dropped.load(Ordering::SeqCst)
                + c.perception_log_dropped.load(Ordering::SeqCst),
        })
    });
    drop(latency);
    result
}

/// The CAN I/O task's scheduling: static priority just below the control
/// task (SCHED_FIFO control - 10) when control runs SCHED_FIFO, so that input
/// frames reach the control task and its frames reach the bus on a busy
/// machine; unpinned, normal scheduling otherwise. It sleeps in epoll between
/// events, so it never starves lower tasks.
pub fn can_io_policy(control: &RtPolicy) -> RtPolicy {
    RtPolicy {
        fifo_priority: if control.fifo_priority > 10 {
            control.fifo_priority - 10
        } else {
            control.fifo_priority.min(1)
        },
        cpu: None,
        mlockall: false,
    }
}

#[allow(clippy::too_many_arguments)]
fn control_task(
    opts: &RunOptions,
    rx: &mut heapless::spsc::Consumer<'_, (RxItem, u64), RX_SLOTS>,
    tx: &mut heapless::spsc::Producer<'_, CanFrame, TX_SLOTS>,
    tel: &mut heapless::spsc::Producer<'_, TickRecord, TELEMETRY_SLOTS>,
    perception: &mut Subscriber<PerceptionResult>,
    ego: &mut Publisher<EgoState>,
    log: &mut RtLogger<'_>,
    granted: RtGranted,
    c: &Counters,
    bell: Option<&TxDoorbell>,
) -> (u64, u64, u64, RtGranted, u64) {
    let p = opts.params;
    let start = monotonic_ns();
    let mut core = ControlCore::new(p, &opts.controller, start);
    let mut timer = PeriodicTimer::starting_at(p.period_ns, start + p.period_ns);
    log.log(
        start,
        rtlog::id::START,
        &[p.period_ns, granted.fifo as u64, granted.mlocked as u64],
    );
    let mut rx_events = 0u64;
    let mut shutdown_ticks: Option<u32> = None;
    let mut tick = 0u64;
    let mut tx_overflow = false;
    let mut clock = monotonic_ns;
    loop {
        let wake = timer.wait();
        while let Some((item, t)) = rx.dequeue() {
            core.link_mut().on_event(item.into_result(), t);
            rx_events += 1;
        }
        let stop = stop_requested() || opts.max_ticks.is_some_and(|m| tick >= m);
        if stop && shutdown_ticks.is_none() {
            shutdown_ticks = Some(0);
            log.log(wake.woke_ns, rtlog::id::SHUTDOWN, &[tick]);
        }
        let input = TickInput {
            tick,
            deadline_ns: wake.deadline_ns,
            woke_ns: wake.woke_ns,
            // Late past a whole period (deadlines skipped) is a miss too.
            overran: wake.overran || wake.skipped > 0,
            perception: perception.latest(),
            shutdown: shutdown_ticks.is_some(),
            tx_overflow,
        };
        let (frames, rec) = core.tick(&input, &mut clock, log);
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
        let vin = core.link().last_inputs();
        ego.publish(EgoState {
            now_ns: wake.woke_ns,
            speed_mps: vin.speed_mps,
            target_m: vin.target_m,
        });
        tick += 1;
        crate::notify::control_tick_done();
        if let Some(n) = shutdown_ticks.as_mut() {
            *n += 1;
            if *n >= opts.exit_safe_stop_periods.max(3) {
                break;
            }
        }
    }
    let elapsed = monotonic_ns().saturating_sub(start);
    (tick, rx_events, core.overruns().count, granted, elapsed)
}

fn perception_task<P: PerceptionSource>(
    mut perception: P,
    policy: &RtPolicy,
    min_period_ns: u64,
    ego: &mut Subscriber<EgoState>,
    out: &mut Publisher<PerceptionResult>,
    log_prod: heapless::spsc::Producer<'_, rtlog::Event, { rtlog::RING_SLOTS }>,
    c: &Counters,
) -> u64 {
    let _ = apply_realtime(policy, "perception");
    let mut log = RtLogger::new(log_prod, &c.perception_log_dropped);
    let mut seq = 0u64;
    while !c.done.load(Ordering::SeqCst) {
        let t0 = monotonic_ns();
        let mut e = ego.latest();
        e.now_ns = t0;
        let res = perception.perceive(&e);
        let done = monotonic_ns();
        if !matches!(res, crate::Perceived::Exhausted) {
            seq += 1;
            let r = PerceptionResult::from_perceived(seq, t0, done, &res);
            out.publish(r);
            log.log(
                done,
                rtlog::id::PERCEPTION_DONE,
                &[seq, done - t0, r.red_light as u64],
            );
        } else {
            // Nothing more to see: results go stale and the control task safe-stops.
            while !c.done.load(Ordering::SeqCst) {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            break;
        }
        let next = t0 + min_period_ns;
        while monotonic_ns() < next && !c.done.load(Ordering::SeqCst) {
            crate::rt::sleep_until_ns(next.min(monotonic_ns() + 10_000_000));
        }
    }
    seq
}

type LoggerOut = (Vec<u64>, crate::Faults, Option<crate::State>);

fn logger_task(
    tpath: Option<PathBuf>,
    lpath: Option<PathBuf>,
    tel: &mut heapless::spsc::Consumer<'_, TickRecord, TELEMETRY_SLOTS>,
    clog: &mut heapless::spsc::Consumer<'_, rtlog::Event, { rtlog::RING_SLOTS }>,
    plog: &mut heapless::spsc::Consumer<'_, rtlog::Event, { rtlog::RING_SLOTS }>,
    c: &Counters,
) -> LoggerOut {
    // SAFETY: plain syscall; lowers this thread's priority only.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 10) };
    let open = |p: &Option<PathBuf>| {
        p.as_ref().and_then(|p| match std::fs::File::create(p) {
            Ok(f) => Some(std::io::BufWriter::new(f)),
            Err(e) => {
                tracing::error!(path = %p.display(), error = %e, "cannot create output file; not recorded");
                None
            }
        })
    };
    let mut tfile = open(&tpath);
    if let Some(f) = tfile.as_mut() {
        let _ = telemetry::write_header(f);
    }
    let mut lw = open(&lpath).and_then(|f| LogWriter::new(f, 2).ok());
    let mut wake = Vec::with_capacity(1 << 16);
    let mut faults = crate::Faults::NONE;
    let mut state = None;
    loop {
        let finished = c.done.load(Ordering::SeqCst);
        while let Some(r) = tel.dequeue() {
            wake.push(r.wake_latency_ns());
            faults.insert(r.faults);
            state = r.state();
            if let Some(f) = tfile.as_mut() {
                let _ = telemetry::write_record(f, &r);
            }
        }
        let now = monotonic_ns();
        if let Some(w) = lw.as_mut() {
            let _ = w.drain(0, clog, &c.control_log_dropped, now);
            let _ = w.drain(1, plog, &c.perception_log_dropped, now);
        } else {
            while clog.dequeue().is_some() {}
            while plog.dequeue().is_some() {}
        }
        if finished {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    if let Some(mut f) = tfile {
        let _ = f.flush();
    }
    if let Some(mut w) = lw {
        let _ = w.flush();
    }
    (wake, faults, state)
}

fn can_io<T, R, F>(
    open_bus: F,
    mut rx_q: heapless::spsc::Producer<'_, (RxItem, u64), RX_SLOTS>,
    mut tx_q: heapless::spsc::Consumer<'_, CanFrame, TX_SLOTS>,
    c: &Counters,
    ready: std::sync::mpsc::Sender<Result<(), CanError>>,
    bell: Option<&TxDoorbell>,
    backstop: std::time::Duration,
) where
    T: CanTx,
    R: CanRx,
    F: FnOnce() -> Result<(T, R), CanError>,
{
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(_) => {
            let _ = ready.send(Err(CanError::InterfaceDown));
            return;
        }
    };
    rt.block_on(async move {
        let (mut tx, mut rx) = match open_bus() {
            Ok(b) => {
                let _ = ready.send(Ok(()));
                b
            }
            Err(e) => {
                let _ = ready.send(Err(e));
                return;
            }
        };
        let mut push = |item: RxItem| {
            if rx_q.enqueue((item, monotonic_ns())).is_err() {
                c.rx_dropped.fetch_add(1, Ordering::Relaxed);
            }
        };
        // The doorbell's fd on this thread's reactor (`None`: poll every 1 ms).
        let bell_fd = bell.and_then(|b| {
            use std::os::fd::AsFd;
            // SAFETY: the fd is borrowed from the doorbell, which outlives this
            // task (it lives in `run`'s frame, this runtime ends inside it), so
            // it stays open and the same description while registered.
            unsafe {
                tokio::io::unix::AsyncFd::register_with_interest(
                    b.0.as_fd(),
                    tokio::io::Interest::READABLE,
                )
            }
            .ok()
            .map(|fd| (b, fd))
        });
        let period = if bell_fd.is_some() {
            backstop
        } else {
            std::time::Duration::from_millis(1)
        };
        // First tick one period out: frames go when rung, not on a start-up tick.
        let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        // Sends every queued frame; true once control has stopped and all is sent.
        let mut drain = |tx: &mut T, push: &mut dyn FnMut(RxItem)| -> bool {
            // Read before draining: control queues its last frames before it
            // sets `done`, so when it is set they are all in the queue now.
            let control_done = c.done.load(Ordering::SeqCst);
            let mut down = false;
            while let Some(f) = tx_q.dequeue() {
                match tx.try_send(&f) {
                    Ok(()) => {
                        c.frames_sent.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(CanError::InterfaceDown) => {
                        c.tx_errors.fetch_add(1, Ordering::Relaxed);
                        down = true;
                    }
                    Err(_) => {
                        c.tx_errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            if down {
                push(RxItem::Down);
            }
            control_done
        };
        loop {
            tokio::select! {
                biased;
                _ = rung(bell_fd.as_ref()) => {
                    if drain(&mut tx, &mut push) {
                        break;
                    }
                }
                _ = tick.tick() => {
                    if drain(&mut tx, &mut push) {
                        break;
                    }
                }
                ev = rx.recv() => {
                    push(RxItem::from_result(ev));
                }
            }
        }
    });
}

/// Resolves when the doorbell has rung (and takes the rings); never without one.
async fn rung(
    bell: Option<&(
        &TxDoorbell,
        tokio::io::unix::AsyncFd<std::os::fd::BorrowedFd<'_>>,
    )>,
) {
    if let Some((b, fd)) = bell {
        if let Ok(mut guard) = fd.readable().await {
            b.clear();
            guard.clear_ready();
            return;
        }
    }
    std::future::pending::<()>().await
}

#[cfg(test)]
mod tests {
    use super::*;
    use neat_can::{CanId, VirtualBus};
    use std::time::{Duration, Instant};

    /// Frames seen by `rx` within `wait` (polled every 1 ms).
    fn frames_within(rx: &mut neat_can::VirtualRx, wait: Duration) -> Vec<CanFrame> {
        let t0 = Instant::now();
        let mut got = Vec::new();
        while t0.elapsed() < wait {
            while let Some(ev) = rx.try_recv() {
                if let Ok(RxEvent::Frame(f)) = ev {
                    got.push(f);
                }
            }
            if !got.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        got
    }

    #[test]
    fn queued_frames_leave_when_the_doorbell_rings_not_at_the_backstop() {
        let bus = VirtualBus::new(64);
        let node = bus.open(&[], false);
        let (_otx, mut observer) = bus.open(&[], false);
        let mut tx_q: Spsc<CanFrame, TX_SLOTS> = Spsc::new();
        let mut rx_q: Spsc<(RxItem, u64), RX_SLOTS> = Spsc::new();
        let (mut tx_prod, tx_cons) = tx_q.split();
        let (rx_prod, _rx_cons) = rx_q.split();
        let c = Counters::default();
        let bell = TxDoorbell::new().expect("eventfd");
        let frame = |b: u8| CanFrame::new(CanId::standard(0x101).unwrap(), &[b]).unwrap();
        std::thread::scope(|s| {
            let (ready_tx, ready_rx) = std::sync::mpsc::channel();
            let (c, bell) = (&c, &bell);
            // A backstop of an hour: only the doorbell can send within this test.
            let io = s.spawn(move || {
                can_io(
                    move || Ok(node),
                    rx_prod,
                    tx_cons,
                    c,
                    ready_tx,
                    Some(bell),
                    Duration::from_secs(3600),
                )
            });
            ready_rx.recv().unwrap().unwrap();
            // A failed assertion must still end the I/O task, or the scope
            // would wait for it for the backstop's hour.
            struct EndIo<'a>(&'a Counters, &'a TxDoorbell);
            impl Drop for EndIo<'_> {
                fn drop(&mut self) {
                    self.0.done.store(true, Ordering::SeqCst);
                    self.1.ring();
                }
            }
            let _end = EndIo(c, bell);
            // Queued but not rung: stays queued.
            tx_prod.enqueue(frame(1)).unwrap();
            assert!(frames_within(&mut observer, Duration::from_millis(200)).is_empty());
            assert_eq!(c.frames_sent.load(Ordering::SeqCst), 0);
            // Rung: sent (the wait is only a liveness bound).
            bell.ring();
            let got = frames_within(&mut observer, Duration::from_secs(30));
            assert_eq!(got.len(), 1);
            assert_eq!(got[0].payload(), &[1]);
            // Two rings before the task wakes are one wake-up; both frames go.
            tx_prod.enqueue(frame(2)).unwrap();
            tx_prod.enqueue(frame(3)).unwrap();
            bell.ring();
            bell.ring();
            let mut got = frames_within(&mut observer, Duration::from_secs(30));
            got.extend(frames_within(&mut observer, Duration::from_millis(50)));
            assert_eq!(
                got.iter().map(|f| f.payload()[0]).collect::<Vec<_>>(),
                [2, 3]
            );
            // Shutdown: the last frame goes out and the task ends on the ring alone.
            tx_prod.enqueue(frame(4)).unwrap();
            c.done.store(true, Ordering::SeqCst);
            bell.ring();
            io.join().unwrap();
            assert_eq!(c.frames_sent.load(Ordering::SeqCst), 4);
            let got = frames_within(&mut observer, Duration::from_secs(30));
            assert_eq!(got.iter().map(|f| f.payload()[0]).collect::<Vec<_>>(), [4]);
        });
    }
}
