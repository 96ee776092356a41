//! The flight recorder's CAN log (`logging.can = true`): every frame the
//! runtime received and sent, as a candump log (`(secs.usecs) IFACE
//! ID#DATA`, the lines `candump -L` writes and `canplayer`, cantools and
//! [`neat_can::candump::read_log`] read), next to the telemetry.
//!
//! The CAN I/O task hands each frame over through a bounded lock-free ring
//! ([`CanTap`]): one enqueue, no allocation, no wait. A full ring drops the
//! frame and counts it; the recorder turns the count into lost records
//! (`log_degraded`). The recorder writes the lines with CLOCK_REALTIME
//! timestamps: the monotonic receive or send time mapped through the clock
//! anchor of the run header of the telemetry file it writes at that moment
//! (the log's where no telemetry is recorded), so the CAN log lines up with
//! the telemetry exports.
//!
//! Sent frames: where the transport delivers a node's own frames to its own
//! receiver (the in-process virtual bus), the log takes them from that echo,
//! in bus order, and not a second time from the send; elsewhere (SocketCAN,
//! which does not echo) from the send.

use crate::cell::Spsc;
use crate::framing::ClockAnchor;
use neat_can::candump::LogRecord;
use neat_can::{CanFrame, RxEvent};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

/// Slots of the CAN log ring (CAN I/O -> recorder); capacity is one less.
pub const CAN_LOG_SLOTS: usize = 1024;

/// File name of the CAN log, in the directory of `logging.telemetry` (of
/// `logging.log` where no telemetry is recorded).
pub const CAN_LOG_NAME: &str = "can.log";

/// One frame on its way to the CAN log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanLogItem {
    /// CLOCK_MONOTONIC when the frame was received or sent, ns.
    pub t_ns: u64,
    /// The frame (or error frame).
    pub event: RxEvent,
}

/// The ring that carries frames to the CAN log.
pub type CanLogRing = Spsc<CanLogItem, CAN_LOG_SLOTS>;

/// Where and how a run writes its CAN log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CanLogOptions {
    /// The configured path (a link to the newest file, like the telemetry's).
    pub path: PathBuf,
    /// Interface name written on every line.
    pub iface: String,
    /// The transport delivers this node's own frames to its receiver: sent
    /// frames are logged from that echo, not from the send.
    pub sent_frames_echoed: bool,
}

/// The CAN I/O task's end of the CAN log ring.
pub(crate) struct CanTap<'a> {
    q: heapless::spsc::Producer<'a, CanLogItem, CAN_LOG_SLOTS>,
    dropped: &'a AtomicU64,
    echoed: bool,
}

impl<'a> CanTap<'a> {
    /// A tap writing into `q`, counting full-ring drops in `dropped`.
    pub(crate) fn new(
        q: heapless::spsc::Producer<'a, CanLogItem, CAN_LOG_SLOTS>,
        dropped: &'a AtomicU64,
        sent_frames_echoed: bool,
    ) -> Self {
        Self {
            q,
            dropped,
            echoed: sent_frames_echoed,
        }
    }

    /// Logs a frame or error frame (real-time safe: one enqueue or a count).
    pub(crate) fn record(&mut self, t_ns: u64, event: RxEvent) {
        if self.q.enqueue(CanLogItem { t_ns, event }).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Logs a frame this node sent, unless its echo is logged instead.
    pub(crate) fn sent(&mut self, t_ns: u64, f: &CanFrame) {
        if !self.echoed {
            self.record(t_ns, RxEvent::Frame(*f));
        }
    }

    /// True where sent frames come back through the receiver.
    pub(crate) fn echoed(&self) -> bool {
        self.echoed
    }
}

/// The recorder's end: turns drained frames into candump lines.
pub(crate) struct CanLogLines {
    rec: LogRecord,
    dropped_seen: u64,
}

impl CanLogLines {
    /// Lines for interface `iface`.
    pub(crate) fn new(iface: &str) -> Self {
        Self {
            rec: LogRecord {
                t_us: 0,
                iface: iface.to_string(),
                event: RxEvent::Error(neat_can::BusErrorFrame {
                    class: 0,
                    data: [0; 8],
                }),
            },
            dropped_seen: 0,
        }
    }

    /// Appends one line per queued frame to `out`, timestamps through
    /// `anchor`. Returns the lines written and the frames lost since the
    /// last call (dropped by a full ring, or not representable as a line).
    pub(crate) fn drain(
        &mut self,
        q: &mut heapless::spsc::Consumer<'_, CanLogItem, CAN_LOG_SLOTS>,
        dropped: &AtomicU64,
        anchor: &ClockAnchor,
        out: &mut Vec<u8>,
    ) -> (u64, u64) {
        let (mut lines, mut lost) = (0u64, 0u64);
        while let Some(item) = q.dequeue() {
            self.rec.t_us = anchor.to_realtime_ns(item.t_ns) / 1000;
            self.rec.event = item.event;
            match self.rec.to_line() {
                Ok(line) => {
                    out.extend_from_slice(line.as_bytes());
                    out.push(b'\n');
                    lines += 1;
                }
                Err(_) => lost += 1,
            }
        }
        let d = dropped.load(Ordering::Relaxed);
        lost += d - self.dropped_seen;
        self.dropped_seen = d;
        (lines, lost)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use neat_can::CanId;

    #[test]
    fn frames_become_candump_lines_in_realtime_and_a_full_ring_counts_drops() {
        let mut ring: CanLogRing = Spsc::new();
        let dropped = AtomicU64::new(0);
        let (p, mut c) = ring.split();
        let mut tap = CanTap::new(p, &dropped, false);
        let f = CanFrame::new(CanId::standard(0x101).unwrap(), &[0xDE, 0xAD]).unwrap();
        let anchor = ClockAnchor {
            monotonic_ns: 5_000_000_000,
            realtime_ns: 1_797_552_000_000_000_000,
            tai_ns: None,
        };
        tap.record(5_000_000_000 + 1_234_567, RxEvent::Frame(f));
        tap.sent(5_000_000_000 + 2_000_000, &f);
        for _ in 0..CAN_LOG_SLOTS {
            tap.sent(5_000_000_000 + 3_000_000, &f);
        }
        let mut lines = CanLogLines::new("vcan0");
        let mut out = Vec::new();
        let (n, lost) = lines.drain(&mut c, &dropped, &anchor, &mut out);
        // 2 + CAN_LOG_SLOTS offered, CAN_LOG_SLOTS - 1 fit.
        assert_eq!((n, lost), (CAN_LOG_SLOTS as u64 - 1, 3));
        let text = String::from_utf8(out).unwrap();
        let first = text.lines().next().unwrap();
        assert_eq!(first, "(1797552000.001234) vcan0 101#DEAD");
        let recs = neat_can::candump::read_log(text.as_bytes()).unwrap();
        assert_eq!(recs.len(), CAN_LOG_SLOTS - 1);
        assert_eq!(recs[1].t_us, 1_797_552_000_002_000);
        // Counted once: a later drain reports only new drops.
        assert_eq!(
            lines.drain(&mut c, &dropped, &anchor, &mut Vec::new()),
            (0, 0)
        );
        // An echoing transport logs sent frames from the echo only.
        let mut ring: CanLogRing = Spsc::new();
        let (p, mut c) = ring.split();
        let mut tap = CanTap::new(p, &dropped, true);
        tap.sent(1, &f);
        assert!(tap.echoed() && c.dequeue().is_none());
    }
}
