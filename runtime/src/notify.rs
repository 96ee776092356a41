//! systemd service notification (`Type=notify`, `WatchdogSec=`).
//!
//! The control task counts its completed ticks in one process-wide atomic
//! ([`control_tick_done`]: a relaxed add, no lock, no allocation). A separate
//! low-priority thread ([`ServiceNotify`]) reads that counter and sends the
//! service manager `READY=1` once the control loop has completed a tick, then
//! `WATCHDOG=1` keep-alives, each only if the counter advanced since the
//! previous one: a control thread that is stuck (or dead) stops the
//! keep-alives and systemd restarts the service after `WatchdogSec`.
//! `STOPPING=1` is sent when the guard is dropped at the end of the run.
//!
//! The protocol is one datagram per message to the unix socket named by
//! `$NOTIFY_SOCKET` (a path, or `@name` in the abstract namespace); the
//! watchdog interval comes from `$WATCHDOG_USEC` (and `$WATCHDOG_PID`, when
//! set, must be this process). Without `$NOTIFY_SOCKET` nothing is started.

use std::io;
use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

/// Control ticks completed in this process (all runs together).
static CONTROL_TICKS: AtomicU64 = AtomicU64::new(0);

/// Records one completed control tick (real-time safe: one relaxed atomic add).
#[inline]
pub fn control_tick_done() {
    CONTROL_TICKS.fetch_add(1, Ordering::Relaxed);
}

/// The process-wide control tick counter [`ServiceNotify::start_from_env`] watches.
pub fn control_ticks() -> &'static AtomicU64 {
    &CONTROL_TICKS
}

/// How often the notification thread looks at the tick counter.
pub const POLL_PERIOD: std::time::Duration = std::time::Duration::from_millis(20);

/// Errors of the service notification set-up.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// The notification socket could not be reached.
    #[error("NOTIFY_SOCKET {path:?}: {source}")]
    Socket {
        /// The socket as given.
        path: String,
        /// What the kernel said.
        source: io::Error,
    },
    /// `$WATCHDOG_USEC` is not a positive whole number of microseconds.
    #[error("WATCHDOG_USEC = {value:?}: must be a positive number of microseconds")]
    WatchdogUsec {
        /// The value found.
        value: String,
    },
    /// The notification thread could not be started.
    #[error("cannot start the service notification thread: {0}")]
    Spawn(io::Error),
}

/// A datagram socket connected to the service manager's notification socket.
#[derive(Debug)]
pub struct Notifier {
    sock: UnixDatagram,
}

impl Notifier {
    /// Connects to `path` (`@name`: the abstract socket `name`).
    pub fn connect(path: &str) -> Result<Self, NotifyError> {
        let err = |source| NotifyError::Socket {
            path: path.to_string(),
            source,
        };
        let sock = UnixDatagram::unbound().map_err(err)?;
        if let Some(name) = path.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            let addr = std::os::unix::net::SocketAddr::from_abstract_name(name).map_err(err)?;
            sock.connect_addr(&addr).map_err(err)?;
        } else {
            sock.connect(path).map_err(err)?;
        }
        Ok(Self { sock })
    }

    /// Sends one notification, e.g. `READY=1`.
    pub fn send(&self, state: &str) -> io::Result<()> {
        self.sock.send(state.as_bytes()).map(|_| ())
    }
}

/// A notification the [`KeepAlive`] schedule asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Notice {
    /// The control loop has started: `READY=1`.
    Ready,
    /// The control loop is making progress: `WATCHDOG=1`.
    Watchdog,
}

impl Notice {
    /// The protocol text.
    pub fn as_str(self) -> &'static str {
        match self {
            Notice::Ready => "READY=1",
            Notice::Watchdog => "WATCHDOG=1",
        }
    }
}

/// When to notify, from the control tick counter alone (no I/O).
#[derive(Debug, Clone)]
pub struct KeepAlive {
    /// Time between keep-alives, ns (half the watchdog timeout); `None`: no watchdog.
    keepalive_ns: Option<u64>,
    ticks_at_last: u64,
    last_sent_ns: u64,
    ready: bool,
}

impl KeepAlive {
    /// A schedule for a watchdog timeout of `watchdog_ns` (`None`: only
    /// `READY=1`), starting from the counter value `ticks_now`.
    pub fn new(watchdog_ns: Option<u64>, ticks_now: u64) -> Self {
        Self {
            keepalive_ns: watchdog_ns.map(|w| (w / 2).max(1)),
            ticks_at_last: ticks_now,
            last_sent_ns: 0,
            ready: false,
        }
    }

    /// What to send now, given the counter `ticks` at `now_ns`: `Ready` at
    /// the first advance; then `Watchdog` at most every half timeout, and
    /// only when the counter advanced since the previous notification.
    pub fn poll(&mut self, ticks: u64, now_ns: u64) -> Option<Notice> {
        if ticks == self.ticks_at_last {
            return None;
        }
        let notice = if !self.ready {
            self.ready = true;
            Notice::Ready
        } else {
            let every = self.keepalive_ns?;
            if now_ns.saturating_sub(self.last_sent_ns) < every {
                return None;
            }
            Notice::Watchdog
        };
        self.ticks_at_last = ticks;
        self.last_sent_ns = now_ns;
        Some(notice)
    }
}

/// The watchdog timeout systemd asked for, ns: `$WATCHDOG_USEC`, unless
/// `$WATCHDOG_PID` names another process.
pub fn watchdog_from_env() -> Result<Option<u64>, NotifyError> {
    watchdog_from(
        std::env::var("WATCHDOG_USEC").ok().as_deref(),
        std::env::var("WATCHDOG_PID").ok().as_deref(),
        std::process::id(),
    )
}

fn watchdog_from(
    usec: Option<&str>,
    pid: Option<&str>,
    own_pid: u32,
) -> Result<Option<u64>, NotifyError> {
    let Some(usec) = usec else { return Ok(None) };
    if pid.is_some_and(|p| p.trim().parse::<u32>().ok() != Some(own_pid)) {
        return Ok(None);
    }
    match usec.trim().parse::<u64>() {
        Ok(us) if us > 0 => Ok(Some(us.saturating_mul(1000))),
        _ => Err(NotifyError::WatchdogUsec {
            value: usec.to_string(),
        }),
    }
}

/// The notification thread; stops and sends `STOPPING=1` when dropped.
#[derive(Debug)]
pub struct ServiceNotify {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Notifier>>,
}

impl ServiceNotify {
    /// Starts notifying when run by systemd (`$NOTIFY_SOCKET` set), watching
    /// the process-wide control tick counter; `None` otherwise.
    pub fn start_from_env() -> Result<Option<Self>, NotifyError> {
        let Ok(path) = std::env::var("NOTIFY_SOCKET") else {
            return Ok(None);
        };
        let watchdog_ns = watchdog_from_env()?;
        let notifier = Notifier::connect(&path)?;
        Self::start(notifier, watchdog_ns, control_ticks()).map(Some)
    }

    /// Starts the thread: notifications to `notifier` for a watchdog of
    /// `watchdog_ns`, driven by `ticks`.
    pub fn start(
        notifier: Notifier,
        watchdog_ns: Option<u64>,
        ticks: &'static AtomicU64,
    ) -> Result<Self, NotifyError> {
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let thread = std::thread::Builder::new()
            .name("neat-notify".into())
            .spawn(move || {
                let mut schedule = KeepAlive::new(watchdog_ns, ticks.load(Ordering::Relaxed));
                while !stop2.load(Ordering::Relaxed) {
                    let now = crate::rt::monotonic_ns();
                    if let Some(n) = schedule.poll(ticks.load(Ordering::Relaxed), now) {
                        if let Err(e) = notifier.send(n.as_str()) {
                            tracing::warn!(error = %e, notice = n.as_str(), "service notification not delivered");
                        }
                    }
                    std::thread::sleep(POLL_PERIOD);
                }
                notifier
            })
            .map_err(NotifyError::Spawn)?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for ServiceNotify {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(Ok(notifier)) = self.thread.take().map(|t| t.join()) {
            let _ = notifier.send("STOPPING=1");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    const MS: u64 = 1_000_000;

    #[test]
    fn ready_at_the_first_tick_then_keepalives_only_while_ticks_advance() {
        let mut k = KeepAlive::new(Some(1000 * MS), 7);
        assert_eq!(k.poll(7, 10 * MS), None, "no tick yet: not ready");
        assert_eq!(k.poll(8, 20 * MS), Some(Notice::Ready));
        assert_eq!(k.poll(9, 30 * MS), None, "keep-alives every 500 ms");
        assert_eq!(k.poll(18, 520 * MS), Some(Notice::Watchdog));
        // A stuck control thread: the counter stands still, nothing is sent,
        // however long it stays stuck.
        for t in 0..100 {
            assert_eq!(k.poll(18, (600 + 100 * t) * MS), None);
        }
        // It moves again: the next keep-alive goes out at once.
        assert_eq!(k.poll(19, 10_700 * MS), Some(Notice::Watchdog));
    }

    #[test]
    fn without_a_watchdog_only_ready_is_sent() {
        let mut k = KeepAlive::new(None, 0);
        assert_eq!(k.poll(1, 0), Some(Notice::Ready));
        assert_eq!(k.poll(100, 10_000 * MS), None);
    }

    #[test]
    fn watchdog_env_is_parsed_and_checked() {
        assert_eq!(watchdog_from(None, None, 5).unwrap(), None);
        assert_eq!(
            watchdog_from(Some("2000000"), None, 5).unwrap(),
            Some(2_000_000_000)
        );
        assert_eq!(
            watchdog_from(Some("2000000"), Some("5"), 5).unwrap(),
            Some(2_000_000_000)
        );
        // Meant for another process.
        assert_eq!(watchdog_from(Some("2000000"), Some("6"), 5).unwrap(), None);
        let e = watchdog_from(Some("2s"), None, 5).unwrap_err().to_string();
        assert!(e.contains("WATCHDOG_USEC") && e.contains("2s"), "{e}");
        assert!(watchdog_from(Some("0"), None, 5).is_err());
    }

    fn recv(sock: &UnixDatagram) -> Option<String> {
        let mut buf = [0u8; 64];
        sock.recv(&mut buf)
            .ok()
            .map(|n| String::from_utf8_lossy(&buf[..n]).into_owned())
    }

    #[test]
    fn notifications_reach_path_and_abstract_sockets() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let server = UnixDatagram::bind(&path).unwrap();
        Notifier::connect(path.to_str().unwrap())
            .unwrap()
            .send("READY=1")
            .unwrap();
        assert_eq!(recv(&server).as_deref(), Some("READY=1"));

        use std::os::linux::net::SocketAddrExt;
        let name = format!("neat-rt-notify-test-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(&name).unwrap();
        let server = UnixDatagram::bind_addr(&addr).unwrap();
        Notifier::connect(&format!("@{name}"))
            .unwrap()
            .send("WATCHDOG=1")
            .unwrap();
        assert_eq!(recv(&server).as_deref(), Some("WATCHDOG=1"));

        let e = Notifier::connect(dir.path().join("absent").to_str().unwrap()).unwrap_err();
        assert!(e.to_string().contains("absent"), "{e}");
    }

    #[test]
    fn the_thread_stops_keepalives_when_the_counter_stops() {
        static TICKS: AtomicU64 = AtomicU64::new(0);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let server = UnixDatagram::bind(&path).unwrap();
        server
            .set_read_timeout(Some(Duration::from_millis(400)))
            .unwrap();
        let notifier = Notifier::connect(path.to_str().unwrap()).unwrap();
        let guard = ServiceNotify::start(notifier, Some(100 * MS), &TICKS).unwrap();
        assert_eq!(recv(&server), None, "not ready before the first tick");
        let ticker = std::thread::spawn(|| {
            for _ in 0..40 {
                TICKS.fetch_add(1, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        assert_eq!(recv(&server).as_deref(), Some("READY=1"));
        assert_eq!(recv(&server).as_deref(), Some("WATCHDOG=1"));
        ticker.join().unwrap();
        // Drain what was sent while the counter moved, then silence.
        while recv(&server).is_some_and(|m| m == "WATCHDOG=1") {}
        assert_eq!(recv(&server), None, "keep-alives after the counter stopped");
        drop(guard);
        assert_eq!(recv(&server).as_deref(), Some("STOPPING=1"));
    }
}
