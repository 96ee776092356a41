//! The CAN I/O task of the real-time runner: a tokio current-thread runtime
//! that forwards received frames to the control task and sends the frames
//! the control task queues as soon as it rings the [`TxDoorbell`].
//!
//! It is also the last line of the task supervision ([`crate::supervise`]):
//! when the control task has died it seals and sends the safe-stop periods
//! itself ([`Fallback`]); when its own loop panics, the transport (opened
//! outside the loop) survives and the thread goes on forwarding the control
//! task's frames, without the receive side, until the run ends.

use crate::canlog::CanTap;
use crate::realtime::{Counters, RxItem, RX_SLOTS, TX_SLOTS};
use crate::rt::monotonic_ns;
use crate::supervise::{
    inject, Fallback, PanicInjection, RuntimeError, Supervision, Task, TaskEnd,
};
use neat_can::{CanError, CanFrame, CanRx, CanTx, RxEvent};
use std::sync::atomic::Ordering;
use std::time::Duration;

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

/// What the CAN I/O task shares with the rest of the run.
pub(crate) struct IoTask<'a> {
    /// Run counters (`done`, frames sent, errors).
    pub c: &'a Counters,
    /// Task liveness.
    pub sup: &'a Supervision,
    /// The doorbell (`None`: poll every 1 ms).
    pub bell: Option<&'a TxDoorbell>,
    /// Transmit-queue drain without a ring.
    pub backstop: Duration,
    /// Safe-stop frames for a dead control task.
    pub fallback: Fallback,
    /// How many fallback periods to send.
    pub fallback_periods: u32,
    /// The control period.
    pub period: Duration,
    /// HIL panic injection.
    pub inject: Option<PanicInjection>,
    /// Frames for the CAN log (`None`: not recorded).
    pub tap: Option<CanTap<'a>>,
}

/// Why a transmit-queue drain ended the loop.
enum Drained {
    /// Keep going.
    More,
    /// The control task has stopped and all it queued is sent.
    Done,
    /// The control task died: send the fallback periods.
    ControlDead,
}

type RxProducer<'q> = heapless::spsc::Producer<'q, (RxItem, u64), RX_SLOTS>;
type TxConsumer<'q> = heapless::spsc::Consumer<'q, CanFrame, TX_SLOTS>;

/// Runs the CAN I/O task: opens the bus (the result goes to `ready`), then
/// serves it until the control task is done. False when the bus did not open.
pub(crate) fn can_io<T, R, F>(
    open_bus: F,
    mut rx_q: RxProducer<'_>,
    mut tx_q: TxConsumer<'_>,
    ready: std::sync::mpsc::Sender<Result<(), RuntimeError>>,
    mut io: IoTask<'_>,
) -> bool
where
    T: CanTx,
    R: CanRx,
    F: FnOnce() -> Result<(T, R), CanError>,
{
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(source) => {
            // No reactor for the transport (file descriptors, memory): the
            // task cannot start; the bus itself was never tried.
            let _ = ready.send(Err(RuntimeError::Spawn {
                task: Task::CanIo,
                source,
            }));
            return false;
        }
    };
    let (mut tx, mut rx) = match rt.block_on(async move { open_bus() }) {
        Ok(b) => {
            let _ = ready.send(Ok(()));
            b
        }
        Err(e) => {
            let _ = ready.send(Err(RuntimeError::Bus(e)));
            return false;
        }
    };
    let served = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        rt.block_on(serve(&mut tx, &mut rx, &mut rx_q, &mut tx_q, &mut io))
    }));
    if let Err(payload) = served {
        io.sup.mark(
            Task::CanIo,
            TaskEnd::Panicked,
            panic_message::panic_message(&payload),
        );
        // The transport outlives the panic: forward what the control task
        // still queues (its safe-stop periods) until it is done.
        forward_until_done(&rt, &mut tx, &mut tx_q, io.c, io.tap.as_mut());
    }
    true
}

/// Sends every queued frame until the control task is done, polling every
/// 1 ms. The waits run on the runtime, so that its reactor keeps the
/// transport's readiness current; should that panic too, plain sleeps.
fn forward_until_done<T: CanTx>(
    rt: &tokio::runtime::Runtime,
    tx: &mut T,
    tx_q: &mut TxConsumer<'_>,
    c: &Counters,
    mut tap: Option<&mut CanTap<'_>>,
) {
    let _enter = rt.enter();
    let mut reactor = true;
    loop {
        let done = c.done.load(Ordering::SeqCst);
        while let Some(f) = tx_q.dequeue() {
            let r = tx.try_send(&f);
            if let (true, Some(t)) = (r.is_ok(), tap.as_deref_mut()) {
                // Nothing reads the receiver any more: logged from the send.
                t.record(monotonic_ns(), RxEvent::Frame(f));
            }
            count_send(r, c);
        }
        if done {
            return;
        }
        let wait = || rt.block_on(tokio::time::sleep(Duration::from_millis(1)));
        if reactor {
            reactor = std::panic::catch_unwind(std::panic::AssertUnwindSafe(wait)).is_ok();
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// Counts one send's outcome; true when the interface is down.
fn count_send(r: Result<(), CanError>, c: &Counters) -> bool {
    match r {
        Ok(()) => {
            c.frames_sent.fetch_add(1, Ordering::Relaxed);
            false
        }
        Err(e) => {
            c.tx_errors.fetch_add(1, Ordering::Relaxed);
            matches!(e, CanError::InterfaceDown)
        }
    }
}

async fn serve<T: CanTx, R: CanRx>(
    tx: &mut T,
    rx: &mut R,
    rx_q: &mut RxProducer<'_>,
    tx_q: &mut TxConsumer<'_>,
    io: &mut IoTask<'_>,
) {
    let c = io.c;
    let mut push = |item: RxItem| {
        if rx_q.enqueue((item, monotonic_ns())).is_err() {
            c.rx_dropped.fetch_add(1, Ordering::Relaxed);
        }
    };
    // The doorbell's fd on this thread's reactor (`None`: poll every 1 ms).
    let bell_fd = io.bell.and_then(|b| {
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
        io.backstop
    } else {
        Duration::from_millis(1)
    };
    // First tick one period out: frames go when rung, not on a start-up tick.
    let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // Sends every queued frame and says whether the loop ends.
    let mut drain = |tx: &mut T, io: &mut IoTask<'_>, push: &mut dyn FnMut(RxItem)| -> Drained {
        inject(io.inject.as_ref(), Task::CanIo, io.sup.ticks());
        // Read before draining: control queues its last frames before it
        // sets `done`, so when it is set they are all in the queue now.
        let control_done = c.done.load(Ordering::SeqCst);
        let mut down = false;
        while let Some(f) = tx_q.dequeue() {
            let r = tx.try_send(&f);
            if r.is_ok() {
                io.fallback.sent(&f);
                if let Some(t) = io.tap.as_mut() {
                    t.sent(monotonic_ns(), &f);
                }
            }
            down |= count_send(r, c);
        }
        if down {
            push(RxItem::Down);
        }
        if io.sup.end(Task::Control).is_failure() {
            Drained::ControlDead
        } else if control_done {
            Drained::Done
        } else {
            Drained::More
        }
    };
    let end = loop {
        let d = tokio::select! {
            biased;
            _ = rung(bell_fd.as_ref()) => drain(tx, io, &mut push),
            _ = tick.tick() => drain(tx, io, &mut push),
            ev = rx.recv() => {
                if let (Ok(e), Some(t)) = (&ev, io.tap.as_mut()) {
                    t.record(monotonic_ns(), *e);
                }
                push(RxItem::from_result(ev));
                Drained::More
            }
        };
        match d {
            Drained::More => {}
            d => break d,
        }
    };
    if let Drained::ControlDead = end {
        // The first period goes at once (the control task died at or in a
        // tick), then one per control period, whatever the receive side does.
        for k in 0..io.fallback_periods {
            if k > 0 {
                tokio::time::sleep(io.period).await;
            }
            match io.fallback.period(k) {
                Ok(frames) => {
                    for f in &frames {
                        let r = tx.try_send(f);
                        if let (true, Some(t)) = (r.is_ok(), io.tap.as_mut()) {
                            t.sent(monotonic_ns(), f);
                        }
                        count_send(r, c);
                    }
                }
                Err(e) => {
                    c.tx_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::error!(error = %e, "cannot seal a safe-stop frame");
                }
            }
        }
        tracing::error!(
            "the control task died: the CAN I/O task sent {} safe-stop periods itself",
            io.fallback_periods
        );
    }
    // Where sent frames are logged from their echo, the echoes of the last
    // ones are still unread: the CAN log takes what is pending (bounded).
    if let Some(t) = io.tap.as_mut().filter(|t| t.echoed()) {
        for _ in 0..crate::canlog::CAN_LOG_SLOTS {
            match tokio::time::timeout(Duration::ZERO, rx.recv()).await {
                Ok(Ok(e)) => t.record(monotonic_ns(), e),
                _ => break,
            }
        }
    }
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
    use crate::cell::Spsc;
    use crate::supervisor::SupervisorConfig;
    use neat_can::{CanId, RxEvent, VirtualBus};
    use std::time::Instant;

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
        let sup = Supervision::new();
        let bell = TxDoorbell::new().expect("eventfd");
        let frame = |b: u8| CanFrame::new(CanId::standard(0x101).unwrap(), &[b]).unwrap();
        std::thread::scope(|s| {
            let (ready_tx, ready_rx) = std::sync::mpsc::channel();
            let (c, bell, sup) = (&c, &bell, &sup);
            // A backstop of an hour: only the doorbell can send within this test.
            let io = s.spawn(move || {
                can_io(
                    move || Ok(node),
                    rx_prod,
                    tx_cons,
                    ready_tx,
                    IoTask {
                        c,
                        sup,
                        bell: Some(bell),
                        backstop: Duration::from_secs(3600),
                        fallback: Fallback::new(SupervisorConfig::default(), 2),
                        fallback_periods: 3,
                        period: Duration::from_millis(50),
                        inject: None,
                        tap: None,
                    },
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
