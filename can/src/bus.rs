//! The transport-independent bus interface and the in-process virtual bus.
//!
//! A transport is split into a transmit half ([`CanTx`]) and a receive half
//! ([`CanRx`]) so the control tick can send without waiting while another
//! task awaits frames. Both halves of every transport behave alike: the
//! receive half sees every frame on the bus that passes its acceptance
//! filters (including frames its own transmit half sent, as SocketCAN's
//! default loopback does between two sockets), error frames only if asked
//! for, and reports [`CanError::InterfaceDown`] once when the interface goes
//! down; the transmit half fails fast with `InterfaceDown` while it is down.

use crate::frame::{BusErrorFrame, CanFrame, IdFilter, RxEvent};
use crate::CanError;
use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use tokio::sync::broadcast;

/// Transmit half of a CAN transport.
pub trait CanTx: Send {
    /// Queues a frame without waiting (for the control tick). Fails with
    /// [`CanError::TxQueueFull`] or [`CanError::InterfaceDown`] instead of
    /// blocking.
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), CanError>;

    /// Queues a frame, waiting for room in the transmit queue (for tools).
    fn send(&mut self, frame: &CanFrame) -> impl Future<Output = Result<(), CanError>> + Send;
}

/// Receive half of a CAN transport.
pub trait CanRx: Send {
    /// Waits for the next data frame or error frame that passes the filters.
    fn recv(&mut self) -> impl Future<Output = Result<RxEvent, CanError>> + Send;
}

/// What travels on the virtual bus.
#[derive(Debug, Clone, Copy)]
enum Wire {
    Frame(CanFrame),
    Error(BusErrorFrame),
    Down,
}

#[derive(Debug)]
struct Shared {
    wire: broadcast::Sender<Wire>,
    up: AtomicBool,
}

/// An in-process CAN bus: every opened node sees what any node sends, with
/// kernel-style acceptance filters, error frames, overruns and interface
/// down/up, so unit tests and the demo exercise the same paths as SocketCAN.
///
/// Sending is allocation-free (a preallocated ring of `capacity` frames);
/// a receiver that falls more than `capacity` frames behind loses the oldest
/// ones and is told so with [`CanError::RxOverrun`].
#[derive(Debug, Clone)]
pub struct VirtualBus {
    shared: Arc<Shared>,
}

impl VirtualBus {
    /// A bus holding up to `capacity` unread frames per receiver (min 1).
    pub fn new(capacity: usize) -> Self {
        let (wire, _) = broadcast::channel(capacity.max(1));
        Self {
            shared: Arc::new(Shared {
                wire,
                up: AtomicBool::new(true),
            }),
        }
    }

    /// Opens a node. An empty `filters` slice accepts every identifier;
    /// `error_frames` enables delivery of error frames.
    pub fn open(&self, filters: &[IdFilter], error_frames: bool) -> (VirtualTx, VirtualRx) {
        let tx = VirtualTx {
            shared: Arc::clone(&self.shared),
        };
        let rx = VirtualRx {
            rx: self.shared.wire.subscribe(),
            filters: filters.to_vec(),
            error_frames,
        };
        (tx, rx)
    }

    /// Takes the interface down (`false`) or up (`true`). Going down tells
    /// every receiver once; while down, sends fail with `InterfaceDown`.
    pub fn set_up(&self, up: bool) {
        let was = self.shared.up.swap(up, Ordering::SeqCst);
        if was && !up {
            let _ = self.shared.wire.send(Wire::Down);
        }
    }

    /// True while the interface is up.
    pub fn is_up(&self) -> bool {
        self.shared.up.load(Ordering::SeqCst)
    }

    /// Delivers an error frame to every node that enabled error frames
    /// (what a controller reports on bus errors).
    pub fn inject_error(&self, e: BusErrorFrame) {
        let _ = self.shared.wire.send(Wire::Error(e));
    }
}

/// Transmit half of a [`VirtualBus`] node.
#[derive(Debug, Clone)]
pub struct VirtualTx {
    shared: Arc<Shared>,
}

impl CanTx for VirtualTx {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        if !self.shared.up.load(Ordering::Acquire) {
            return Err(CanError::InterfaceDown);
        }
        // No receiver is not an error: on a real bus nobody may be listening.
        let _ = self.shared.wire.send(Wire::Frame(*frame));
        Ok(())
    }

    fn send(&mut self, frame: &CanFrame) -> impl Future<Output = Result<(), CanError>> + Send {
        let r = self.try_send(frame);
        async move { r }
    }
}

/// Receive half of a [`VirtualBus`] node.
#[derive(Debug)]
pub struct VirtualRx {
    rx: broadcast::Receiver<Wire>,
    filters: Vec<IdFilter>,
    error_frames: bool,
}

impl VirtualRx {
    fn passes(&self, frame: &CanFrame) -> bool {
        self.filters.is_empty() || self.filters.iter().any(|f| f.matches(frame.id()))
    }

    /// Returns the next pending event without waiting, if any.
    pub fn try_recv(&mut self) -> Option<Result<RxEvent, CanError>> {
        loop {
            match self.rx.try_recv() {
                Ok(w) => {
                    if let Some(r) = self.filter(w) {
                        return Some(r);
                    }
                }
                Err(broadcast::error::TryRecvError::Lagged(n)) => {
                    return Some(Err(CanError::RxOverrun { lost: n }))
                }
                Err(_) => return None,
            }
        }
    }

    fn filter(&self, w: Wire) -> Option<Result<RxEvent, CanError>> {
        match w {
            Wire::Frame(f) if self.passes(&f) => Some(Ok(RxEvent::Frame(f))),
            Wire::Frame(_) => None,
            Wire::Error(e) if self.error_frames => Some(Ok(RxEvent::Error(e))),
            Wire::Error(_) => None,
            Wire::Down => Some(Err(CanError::InterfaceDown)),
        }
    }
}

impl CanRx for VirtualRx {
    async fn recv(&mut self) -> Result<RxEvent, CanError> {
        loop {
            match self.rx.recv().await {
                Ok(w) => {
                    if let Some(r) = self.filter(w) {
                        return r;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    return Err(CanError::RxOverrun { lost: n })
                }
                // The bus itself keeps the sender alive, so this means the
                // bus was dropped: the interface is gone.
                Err(broadcast::error::RecvError::Closed) => return Err(CanError::InterfaceDown),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::CanId;

    fn frame(id: CanId) -> CanFrame {
        CanFrame::new(id, &[1, 2, 3]).unwrap()
    }

    #[tokio::test]
    async fn frames_reach_other_nodes_through_filters() {
        let bus = VirtualBus::new(16);
        let (mut tx, _own) = bus.open(&[], false);
        let (_, mut rx) = bus.open(&[IdFilter::standard_and_mixups(0x0B0)], false);
        let (_, mut all) = bus.open(&[], false);
        for id in [
            CanId::Standard(0x123),
            CanId::Standard(0x0B0),
            CanId::Extended(0x0B0),
            CanId::Extended(0x10B0),
        ] {
            tx.try_send(&frame(id)).unwrap();
        }
        assert_eq!(
            rx.recv().await.unwrap(),
            RxEvent::Frame(frame(CanId::Standard(0x0B0)))
        );
        // The extended mix-up passes so the decoder can report it.
        assert_eq!(
            rx.recv().await.unwrap(),
            RxEvent::Frame(frame(CanId::Extended(0x0B0)))
        );
        assert!(rx.try_recv().is_none(), "foreign IDs must be filtered");
        for _ in 0..4 {
            assert!(matches!(all.recv().await, Ok(RxEvent::Frame(_))));
        }
    }

    #[tokio::test]
    async fn exact_filter_rejects_other_format() {
        let bus = VirtualBus::new(4);
        let (mut tx, _) = bus.open(&[], false);
        let (_, mut rx) = bus.open(&[IdFilter::exact(CanId::Standard(0x0B0))], false);
        tx.try_send(&frame(CanId::Extended(0x0B0))).unwrap();
        tx.try_send(&frame(CanId::Standard(0x0B0))).unwrap();
        assert_eq!(
            rx.recv().await.unwrap(),
            RxEvent::Frame(frame(CanId::Standard(0x0B0)))
        );
        assert!(rx.try_recv().is_none());
    }

    #[tokio::test]
    async fn error_frames_only_when_enabled() {
        let bus = VirtualBus::new(4);
        let (_, mut with) = bus.open(&[], true);
        let (_, mut without) = bus.open(&[], false);
        let e = BusErrorFrame {
            class: BusErrorFrame::BUS_OFF,
            data: [0; 8],
        };
        bus.inject_error(e);
        assert_eq!(with.recv().await.unwrap(), RxEvent::Error(e));
        assert!(without.try_recv().is_none());
    }

    #[tokio::test]
    async fn interface_down_and_up() {
        let bus = VirtualBus::new(4);
        let (mut tx, _) = bus.open(&[], false);
        let (_, mut rx) = bus.open(&[], false);
        bus.set_up(false);
        assert_eq!(
            tx.try_send(&frame(CanId::Standard(1))),
            Err(CanError::InterfaceDown)
        );
        assert_eq!(
            tx.send(&frame(CanId::Standard(1))).await,
            Err(CanError::InterfaceDown)
        );
        assert_eq!(rx.recv().await, Err(CanError::InterfaceDown));
        bus.set_up(true);
        tx.try_send(&frame(CanId::Standard(2))).unwrap();
        assert_eq!(
            rx.recv().await.unwrap(),
            RxEvent::Frame(frame(CanId::Standard(2)))
        );
    }

    #[tokio::test]
    async fn overrun_is_reported_not_hidden() {
        let bus = VirtualBus::new(2);
        let (mut tx, _) = bus.open(&[], false);
        let (_, mut rx) = bus.open(&[], false);
        for i in 0..5 {
            tx.try_send(&frame(CanId::Standard(i))).unwrap();
        }
        assert_eq!(rx.recv().await, Err(CanError::RxOverrun { lost: 3 }));
        assert_eq!(
            rx.recv().await.unwrap(),
            RxEvent::Frame(frame(CanId::Standard(3)))
        );
    }
}
