//! SocketCAN transport (Linux) on the `socketcan` crate, for tokio.
//!
//! - Kernel acceptance filters for the identifiers the node reads, so foreign
//!   traffic never wakes the runtime.
//! - Error frames enabled (all error classes) and surfaced as
//!   [`RxEvent::Error`].
//! - When the interface goes down or disappears, the receive half reports
//!   [`CanError::InterfaceDown`] once, then reopens the socket with
//!   exponential back-off until the interface is up again; the transmit half
//!   fails fast with `InterfaceDown` and retries opening on later sends once
//!   its back-off has elapsed, so the control tick never waits.

use crate::bus::{CanRx, CanTx};
use crate::frame::{BusErrorFrame, CanFrame, CanId, IdFilter, RxEvent};
use crate::CanError;
use socketcan::{EmbeddedFrame, Frame, Socket, SocketOptions};
use std::io;
use std::time::{Duration, Instant};
use tokio::io::unix::AsyncFd;
use tokio::io::Interest;

/// How to open a SocketCAN interface.
#[derive(Debug, Clone, PartialEq)]
pub struct SocketCanConfig {
    /// Interface name, e.g. `can0` or `vcan0`.
    pub iface: String,
    /// Kernel acceptance filters of the receive half; empty accepts all.
    pub filters: Vec<IdFilter>,
    /// Deliver error frames (all classes) to the receive half.
    pub error_frames: bool,
    /// First reconnect delay.
    pub backoff_min: Duration,
    /// Longest reconnect delay.
    pub backoff_max: Duration,
}

impl SocketCanConfig {
    /// Accept-all configuration with error frames and 10 ms .. 1 s back-off.
    pub fn new(iface: &str) -> Self {
        Self {
            iface: iface.to_string(),
            filters: Vec::new(),
            error_frames: true,
            backoff_min: Duration::from_millis(10),
            backoff_max: Duration::from_secs(1),
        }
    }

    /// Configuration for `node`'s end of the contract: kernel filters for
    /// the messages it reads ([`crate::spec::Node::reads`]).
    pub fn for_node(iface: &str, node: crate::spec::Node) -> Self {
        Self::new(iface).with_filters_for(node.reads())
    }

    /// The same with kernel filters for exactly the given messages (and
    /// extended-ID mix-ups of them, which the decoder then reports).
    pub fn with_filters_for<'a>(
        mut self,
        specs: impl IntoIterator<Item = &'a crate::spec::MessageSpec>,
    ) -> Self {
        self.filters = specs
            .into_iter()
            .map(|m| IdFilter::standard_and_mixups(m.id))
            .collect();
        self
    }
}

/// Opens both halves of a SocketCAN interface.
pub fn open(cfg: &SocketCanConfig) -> Result<(SocketCanTx, SocketCanRx), CanError> {
    let tx = SocketCanHalf::new(cfg, open_tx(cfg)?);
    let rx = SocketCanHalf::new(cfg, open_rx(cfg)?);
    Ok((tx, rx))
}

fn open_err(cfg: &SocketCanConfig, e: io::Error) -> CanError {
    CanError::Open {
        iface: cfg.iface.clone(),
        reason: e.to_string(),
    }
}

fn open_tx(cfg: &SocketCanConfig) -> Result<socketcan::tokio::CanSocket, CanError> {
    let s = socketcan::tokio::CanSocket::open(&cfg.iface).map_err(|e| open_err(cfg, e))?;
    // The transmit socket never reads: drop everything so nothing queues up.
    s.set_filter_drop_all().map_err(|e| open_err(cfg, e))?;
    s.set_error_filter_drop_all()
        .map_err(|e| open_err(cfg, e))?;
    Ok(s)
}

fn open_rx(cfg: &SocketCanConfig) -> Result<AsyncFd<socketcan::CanSocket>, CanError> {
    let s = socketcan::CanSocket::open(&cfg.iface).map_err(|e| open_err(cfg, e))?;
    if !cfg.filters.is_empty() {
        let f: Vec<socketcan::CanFilter> = cfg
            .filters
            .iter()
            .map(|f| socketcan::CanFilter::new(f.id, f.mask))
            .collect();
        s.set_filters(&f).map_err(|e| open_err(cfg, e))?;
    }
    if cfg.error_frames {
        s.set_error_filter_accept_all()
            .map_err(|e| open_err(cfg, e))?;
    }
    s.set_nonblocking(true).map_err(|e| open_err(cfg, e))?;
    // SAFETY: `s` owns a valid, open socket descriptor, and it is moved into
    // the AsyncFd, which keeps it open and unreplaced until it is dropped.
    unsafe { AsyncFd::register_with_interest(s, Interest::READABLE | Interest::ERROR) }
        .map_err(|e| open_err(cfg, e.into()))
}

/// True for the errors that mean "the interface is down or gone".
fn is_down(e: &io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc_errno::ENETDOWN | libc_errno::ENODEV | libc_errno::ENXIO)
    )
}

/// The errno values we react to (Linux), spelled out to avoid a libc dependency.
mod libc_errno {
    pub const ENXIO: i32 = 6;
    pub const ENODEV: i32 = 19;
    pub const ENOBUFS: i32 = 105;
    pub const ENETDOWN: i32 = 100;
}

/// True if `/sys/class/net/<iface>/flags` has `IFF_UP` (reconnect path only).
fn iface_is_up(iface: &str) -> bool {
    std::fs::read_to_string(format!("/sys/class/net/{iface}/flags"))
        .ok()
        .and_then(|s| u32::from_str_radix(s.trim().trim_start_matches("0x"), 16).ok())
        .is_some_and(|flags| flags & 1 != 0)
}

/// Our frame as a socketcan data frame (shared with the candump writer).
pub(crate) fn to_socketcan(frame: &CanFrame) -> Result<socketcan::CanDataFrame, CanError> {
    let id: socketcan::Id = match frame.id() {
        CanId::Standard(v) => socketcan::StandardId::new(v)
            .ok_or(CanError::InvalidId {
                raw: u32::from(v),
                bits: 11,
            })?
            .into(),
        CanId::Extended(v) => socketcan::ExtendedId::new(v)
            .ok_or(CanError::InvalidId { raw: v, bits: 29 })?
            .into(),
    };
    socketcan::CanDataFrame::new(id, frame.payload()).ok_or(CanError::TooLong {
        len: frame.payload().len(),
    })
}

/// The identifier of any socketcan frame in our spelling.
pub(crate) fn id_of(f: &impl Frame) -> CanId {
    if f.is_extended() {
        CanId::Extended(f.raw_id())
    } else {
        CanId::Standard(f.raw_id() as u16)
    }
}

/// The first 8 bytes of `p`, zero-padded, and how many there were.
fn classic_payload(p: &[u8]) -> ([u8; 8], u8) {
    let mut data = [0u8; 8];
    let n = p.len().min(8);
    data[..n].copy_from_slice(&p[..n]);
    (data, n as u8)
}

/// A socketcan data frame as our event (shared with the candump reader).
pub(crate) fn data_event(d: &socketcan::CanDataFrame) -> RxEvent {
    RxEvent::Frame(CanFrame::new_truncated(id_of(d), d.data()))
}

/// A socketcan error frame as our event (shared with the candump reader).
pub(crate) fn error_event(e: &socketcan::CanErrorFrame) -> RxEvent {
    let (data, _) = classic_payload(e.data());
    RxEvent::Error(BusErrorFrame {
        class: e.error_bits(),
        data,
    })
}

/// Converts a received socketcan frame into our event type.
pub(crate) fn from_socketcan(f: &socketcan::CanFrame) -> Result<RxEvent, CanError> {
    match f {
        socketcan::CanFrame::Data(d) => Ok(data_event(d)),
        socketcan::CanFrame::Remote(r) => Err(CanError::UnsupportedFrame {
            id: id_of(r),
            kind: "remote",
        }),
        socketcan::CanFrame::Error(e) => Ok(error_event(e)),
    }
}

/// One half of a SocketCAN interface: its socket `S` while the interface is
/// up, and the state of reopening it (back-off, due time `T`, counts).
#[derive(Debug)]
pub struct SocketCanHalf<S, T> {
    cfg: SocketCanConfig,
    sock: Option<S>,
    backoff: Duration,
    /// When the next reopen is due. The receive half keeps it here, not in
    /// its waiting future, so that a caller which drops `recv()` futures (a
    /// `select!` with a faster branch) still reaches the deadline.
    retry_at: Option<T>,
    reconnects: u64,
    down_events: u64,
}

impl<S, T> SocketCanHalf<S, T> {
    fn new(cfg: &SocketCanConfig, sock: S) -> Self {
        Self {
            cfg: cfg.clone(),
            sock: Some(sock),
            backoff: cfg.backoff_min,
            retry_at: None,
            reconnects: 0,
            down_events: 0,
        }
    }

    /// Times the socket was reopened after the interface went down.
    pub const fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// Times the interface was found down (each reported as `InterfaceDown`).
    pub const fn down_events(&self) -> u64 {
        self.down_events
    }

    /// Doubles the reopen delay, up to `backoff_max`.
    fn back_off(&mut self) {
        self.backoff = (self.backoff * 2).min(self.cfg.backoff_max);
    }
}

/// Transmit half of a SocketCAN interface.
pub type SocketCanTx = SocketCanHalf<socketcan::tokio::CanSocket, Instant>;

impl SocketCanTx {
    fn went_down(&mut self) -> CanError {
        if self.sock.is_some() {
            self.down_events += 1;
        }
        self.sock = None;
        self.retry_at = Some(Instant::now() + self.backoff);
        self.back_off();
        CanError::InterfaceDown
    }

    fn socket(&mut self) -> Result<&socketcan::tokio::CanSocket, CanError> {
        if self.sock.is_none() {
            if self.retry_at.is_some_and(|t| Instant::now() < t) {
                return Err(CanError::InterfaceDown);
            }
            match open_tx(&self.cfg) {
                Ok(s) => {
                    self.sock = Some(s);
                    self.reconnects += 1;
                }
                Err(_) => return Err(self.went_down()),
            }
        }
        self.sock.as_ref().ok_or(CanError::InterfaceDown)
    }

    fn map_write(&mut self, r: io::Result<()>) -> Result<(), CanError> {
        match r {
            Ok(()) => {
                self.backoff = self.cfg.backoff_min;
                Ok(())
            }
            Err(e) if is_down(&e) => Err(self.went_down()),
            Err(e)
                if e.kind() == io::ErrorKind::WouldBlock
                    || e.raw_os_error() == Some(libc_errno::ENOBUFS) =>
            {
                Err(CanError::TxQueueFull)
            }
            Err(e) => Err(CanError::Io {
                op: "write",
                kind: e.kind(),
            }),
        }
    }
}

impl CanTx for SocketCanTx {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let f = socketcan::CanFrame::Data(to_socketcan(frame)?);
        let r = self.socket()?.try_write_frame(f);
        self.map_write(r)
    }

    async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let f = socketcan::CanFrame::Data(to_socketcan(frame)?);
        let r = self.socket()?.write_frame(f).await;
        self.map_write(r)
    }
}

/// Receive half of a SocketCAN interface.
///
/// It waits on the socket with `READABLE | ERROR` interest itself (rather
/// than through `socketcan::tokio`) because the kernel signals "interface
/// down" only as a socket error (`EPOLLERR`, `ENETDOWN`), which a
/// readable-only waiter is not guaranteed to see before the next frame.
pub type SocketCanRx = SocketCanHalf<AsyncFd<socketcan::CanSocket>, tokio::time::Instant>;

impl SocketCanRx {
    /// Waits for the stored reopen deadline, then tries once per back-off
    /// step. Cancel-safe: the only await is the sleep to a deadline that is
    /// kept in `self`; everything after it is synchronous.
    async fn reconnect(&mut self) {
        loop {
            let backoff = self.backoff;
            let at = *self
                .retry_at
                .get_or_insert_with(|| tokio::time::Instant::now() + backoff);
            tokio::time::sleep_until(at).await;
            self.retry_at = None;
            if iface_is_up(&self.cfg.iface) {
                if let Ok(s) = open_rx(&self.cfg) {
                    self.sock = Some(s);
                    self.reconnects += 1;
                    self.backoff = self.cfg.backoff_min;
                    return;
                }
            }
            self.back_off();
        }
    }
}

impl CanRx for SocketCanRx {
    async fn recv(&mut self) -> Result<RxEvent, CanError> {
        loop {
            let Some(sock) = self.sock.as_ref() else {
                self.reconnect().await;
                continue;
            };
            let r = match sock.ready(Interest::READABLE | Interest::ERROR).await {
                Ok(mut guard) => match guard.get_inner().read_frame() {
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                        guard.clear_ready();
                        continue;
                    }
                    r => r,
                },
                Err(e) => Err(e),
            };
            return match r {
                Ok(f) => from_socketcan(&f),
                Err(e) if is_down(&e) => {
                    self.sock = None;
                    self.down_events += 1;
                    Err(CanError::InterfaceDown)
                }
                Err(e) => Err(CanError::Io {
                    op: "read",
                    kind: e.kind(),
                }),
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opening_a_missing_interface_names_it() {
        let e = open(&SocketCanConfig::new("nosuchcan9")).unwrap_err();
        match e {
            CanError::Open { iface, reason } => {
                assert_eq!(iface, "nosuchcan9");
                assert!(!reason.is_empty());
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn filters_for_messages_pass_mixups_only_of_those_ids() {
        let cfg = SocketCanConfig::new("x").with_filters_for([&crate::spec::VEHICLE_SPEED]);
        let f = cfg.filters[0];
        assert!(f.matches(CanId::Standard(0x0B0)) && f.matches(CanId::Extended(0x0B0)));
        assert!(!f.matches(CanId::Standard(0x4B0)) && !f.matches(CanId::Extended(0x100_00B0)));
    }

    #[test]
    fn frame_conversion_round_trips() {
        for f in [
            CanFrame::new(CanId::Standard(0x7FF), &[1, 2, 3]).unwrap(),
            CanFrame::new(CanId::Extended(0x1FFF_FFFF), &[0; 8]).unwrap(),
            CanFrame::new(CanId::Extended(0x0B0), &[]).unwrap(),
        ] {
            let s = socketcan::CanFrame::Data(to_socketcan(&f).unwrap());
            assert_eq!(from_socketcan(&s).unwrap(), RxEvent::Frame(f));
        }
        let bad = CanFrame::new(CanId::Standard(0x800), &[]).unwrap();
        assert!(matches!(
            to_socketcan(&bad),
            Err(CanError::InvalidId { bits: 11, .. })
        ));
    }
}
