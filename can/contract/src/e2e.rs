//! End-to-end protection in the AUTOSAR E2E profile 1 style.
//!
//! Sender side ([`E2eSender`]): a 4-bit alive counter that advances by one
//! per frame and wraps 15 -> 0, and a CRC-8 SAE J1850 over the message's data
//! ID and payload in byte 0 (see [`crate::crc::e2e_crc`]).
//!
//! Receiver side ([`E2eReceiver`]), one per message: accepts counter
//! increments `1..=max_delta_counter` (a gap means lost frames, counted),
//! rejects repeats (frozen sender, replay) and larger jumps, rejects CRC,
//! DLC, identifier and range errors, counts each kind, and declares the
//! message [`Health::Faulty`] after `max_consecutive_errors` errors in a row
//! or when no valid frame arrived for `timeout_cycles` DBC cycle times.
//!
//! Time is an explicit monotonic timestamp in microseconds supplied by the
//! caller, so a lockstep simulation drives the receivers exactly like the
//! real clock does. No method allocates, locks or formats.

use crate::codec::{check_frame, counter_of, encode, read_any, AnyMessage, Message};
use crate::frame::CanFrame;
use crate::spec::{MessageSpec, Node, SendType, MESSAGES};
use crate::CanError;

/// Receiver tuning, the same for every message unless set per receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct E2eConfig {
    /// Largest accepted counter increment (1 = no frame may be lost). 1..=14.
    pub max_delta_counter: u8,
    /// Errors in a row after which the message is declared faulty (>= 1).
    pub max_consecutive_errors: u8,
    /// Timeout as a multiple of the message's DBC cycle time (>= 1).
    pub timeout_cycles: u32,
    /// Valid frames in a row needed to leave the faulty state; 0 latches
    /// the fault until [`E2eReceiver::reset`].
    pub ok_to_recover: u8,
}

impl Default for E2eConfig {
    /// One lost frame tolerated, faulty after 3 errors in a row or 3 silent
    /// cycles, recovery after 3 good frames.
    fn default() -> Self {
        Self {
            max_delta_counter: 2,
            max_consecutive_errors: 3,
            timeout_cycles: 3,
            ok_to_recover: 3,
        }
    }
}

impl E2eConfig {
    /// Clamps the fields into their legal ranges (never panics on bad config).
    pub fn sanitized(self) -> Self {
        Self {
            max_delta_counter: self.max_delta_counter.clamp(1, 14),
            max_consecutive_errors: self.max_consecutive_errors.max(1),
            timeout_cycles: self.timeout_cycles.max(1),
            ok_to_recover: self.ok_to_recover,
        }
    }
}

/// Why a message was declared faulty.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultCause {
    /// No valid frame within the timeout.
    Timeout,
    /// `max_consecutive_errors` invalid frames in a row.
    ConsecutiveErrors,
}

/// Health of one received message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// No valid frame yet (and the timeout has not expired yet).
    Init,
    /// Receiving valid frames.
    Valid,
    /// Declared faulty; values must not be used.
    Faulty(FaultCause),
}

/// How an accepted frame relates to the previous one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckStatus {
    /// First frame (after start, a timeout or a reset): counter taken as is.
    Initial,
    /// Counter advanced by exactly one.
    Ok,
    /// Counter advanced by more than one but within the maximum delta; the
    /// value is how many frames were lost.
    OkSomeLost(u8),
}

/// Per-message event counts (saturating; never reset except by `reset`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct E2eCounters {
    /// Frames accepted.
    pub ok: u64,
    /// Frames lost inside accepted counter gaps.
    pub lost: u64,
    /// Frames with a repeated counter.
    pub repeated: u64,
    /// Frames whose counter jumped beyond the maximum delta.
    pub jumps: u64,
    /// Frames with a wrong CRC.
    pub crc_errors: u64,
    /// Frames with a wrong DLC.
    pub wrong_dlc: u64,
    /// Frames with the identifier in the wrong (extended/standard) format.
    pub id_format: u64,
    /// Frames with an out-of-range or undefined signal value.
    pub out_of_range: u64,
    /// Transitions into the timed-out state.
    pub timeouts: u64,
}

/// Sender side of one message: counts and seals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct E2eSender {
    counter: u8,
}

impl E2eSender {
    /// A sender whose first frame carries counter `first` (0..=15).
    pub const fn starting_at(first: u8) -> Self {
        Self {
            counter: first & 0x0F,
        }
    }

    /// The counter the next frame will carry.
    pub const fn next_counter(&self) -> u8 {
        self.counter
    }

    /// Encodes `msg` with the current counter and advances it (15 -> 0).
    /// On a range error nothing is sent and the counter does not advance.
    pub fn protect<M: Message>(&mut self, msg: &M) -> Result<CanFrame, CanError> {
        let f = encode(msg, self.counter)?;
        self.counter = (self.counter + 1) & 0x0F;
        Ok(f)
    }
}

/// Receiver side of one message: validates frames and tracks health.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct E2eReceiver {
    spec: &'static MessageSpec,
    cfg: E2eConfig,
    timeout_us: u64,
    last_counter: Option<u8>,
    last_valid_us: u64,
    consecutive_errors: u8,
    consecutive_ok: u8,
    timed_out: bool,
    health: Health,
    counters: E2eCounters,
}

impl E2eReceiver {
    /// A receiver for `spec`, started at monotonic time `now_us` (the
    /// timeout runs from here until the first valid frame).
    pub fn new(spec: &'static MessageSpec, cfg: E2eConfig, now_us: u64) -> Self {
        let cfg = cfg.sanitized();
        Self {
            spec,
            cfg,
            timeout_us: u64::from(spec.cycle_ms) * 1000 * u64::from(cfg.timeout_cycles),
            last_counter: None,
            last_valid_us: now_us,
            consecutive_errors: 0,
            consecutive_ok: 0,
            timed_out: false,
            health: Health::Init,
            counters: E2eCounters::default(),
        }
    }

    /// The message this receiver checks.
    pub const fn spec(&self) -> &'static MessageSpec {
        self.spec
    }

    /// Timeout in microseconds (`timeout_cycles * cycle time`).
    pub const fn timeout_us(&self) -> u64 {
        self.timeout_us
    }

    /// Current health (call [`Self::poll`] first to apply the timeout).
    pub const fn health(&self) -> Health {
        self.health
    }

    /// True while the message is healthy and its latest value may be used.
    pub const fn is_valid(&self) -> bool {
        matches!(self.health, Health::Valid)
    }

    /// Event counts so far.
    pub const fn counters(&self) -> &E2eCounters {
        &self.counters
    }

    /// Monotonic time of the last accepted frame (or the start time).
    pub const fn last_valid_us(&self) -> u64 {
        self.last_valid_us
    }

    /// Forgets the counter history and health (e.g. after re-engagement).
    pub fn reset(&mut self, now_us: u64) {
        *self = Self::new(self.spec, self.cfg, now_us);
    }

    /// Applies the timeout at time `now_us`. Returns the timeout error once,
    /// on the transition into [`FaultCause::Timeout`]. [`Self::check`] and
    /// [`Self::receive`] apply the timeout too (without returning it), so
    /// callers should judge usability by [`Self::health`], not by this error.
    pub fn poll(&mut self, now_us: u64) -> Result<Health, CanError> {
        // A message sent only while its feature is in use is not missing
        // before it was ever seen.
        if self.spec.send_type == SendType::IfActive && self.health == Health::Init {
            return Ok(self.health);
        }
        let silent_us = now_us.saturating_sub(self.last_valid_us);
        if silent_us > self.timeout_us && !self.timed_out {
            self.timed_out = true;
            self.health = Health::Faulty(FaultCause::Timeout);
            self.counters.timeouts = self.counters.timeouts.saturating_add(1);
            // Without a recent frame the counter history says nothing: the
            // next valid frame is taken as Initial.
            self.last_counter = None;
            self.consecutive_ok = 0;
            return Err(CanError::Timeout {
                message: self.spec.name,
                silent_us,
                timeout_us: self.timeout_us,
            });
        }
        Ok(self.health)
    }

    fn error(&mut self, e: CanError) -> CanError {
        let c = &mut self.counters;
        let slot = match e {
            CanError::CrcMismatch { .. } => &mut c.crc_errors,
            CanError::WrongDlc { .. } => &mut c.wrong_dlc,
            CanError::IdFormatMismatch { .. } => &mut c.id_format,
            CanError::RepeatedCounter { .. } => &mut c.repeated,
            CanError::CounterJump { .. } => &mut c.jumps,
            _ => &mut c.out_of_range,
        };
        *slot = slot.saturating_add(1);
        self.consecutive_ok = 0;
        self.consecutive_errors = self.consecutive_errors.saturating_add(1);
        if self.consecutive_errors >= self.cfg.max_consecutive_errors
            && !matches!(self.health, Health::Faulty(_))
        {
            self.health = Health::Faulty(FaultCause::ConsecutiveErrors);
        }
        e
    }

    /// Checks identifier, DLC, CRC and counter of a frame received at
    /// `now_us`; returns the status and the payload word for decoding.
    /// Does not decode signals: use [`Self::receive`] for typed messages.
    pub fn check(&mut self, frame: &CanFrame, now_us: u64) -> Result<(CheckStatus, u64), CanError> {
        let _ = self.poll(now_us);
        let word = check_frame(self.spec, frame).map_err(|e| self.error(e))?;
        let rx = counter_of(self.spec, word);
        let status = match self.last_counter {
            None => CheckStatus::Initial,
            Some(last) => {
                let delta = rx.wrapping_sub(last) & 0x0F;
                if delta == 0 {
                    return Err(self.error(CanError::RepeatedCounter {
                        message: self.spec.name,
                        counter: rx,
                    }));
                }
                if delta > self.cfg.max_delta_counter {
                    // Resynchronise on the new counter so that one jump costs
                    // one rejected frame, not a permanent fault.
                    self.last_counter = Some(rx);
                    return Err(self.error(CanError::CounterJump {
                        message: self.spec.name,
                        from: last,
                        to: rx,
                        delta,
                        max_delta: self.cfg.max_delta_counter,
                    }));
                }
                if delta == 1 {
                    CheckStatus::Ok
                } else {
                    CheckStatus::OkSomeLost(delta - 1)
                }
            }
        };
        self.last_counter = Some(rx);
        Ok((status, word))
    }

    fn accept(&mut self, status: CheckStatus, now_us: u64) {
        let c = &mut self.counters;
        c.ok = c.ok.saturating_add(1);
        if let CheckStatus::OkSomeLost(n) = status {
            c.lost = c.lost.saturating_add(u64::from(n));
        }
        self.last_valid_us = now_us;
        self.timed_out = false;
        self.consecutive_errors = 0;
        self.consecutive_ok = self.consecutive_ok.saturating_add(1);
        self.health = match self.health {
            Health::Init | Health::Valid => Health::Valid,
            Health::Faulty(_)
                if self.cfg.ok_to_recover > 0 && self.consecutive_ok >= self.cfg.ok_to_recover =>
            {
                Health::Valid
            }
            h => h,
        };
    }

    /// Checks a frame fully (identifier, DLC, CRC, counter, signal ranges)
    /// and decodes it as `M`. Counts every fault; never panics.
    pub fn receive<M: Message>(
        &mut self,
        frame: &CanFrame,
        now_us: u64,
    ) -> Result<(M, CheckStatus), CanError> {
        if M::SPEC.id != self.spec.id {
            return Err(CanError::UnknownId { id: frame.id() });
        }
        let (status, word) = self.check(frame, now_us)?;
        let msg = M::read_signals(word).map_err(|e| self.error(e))?;
        self.accept(status, now_us);
        Ok((msg, status))
    }

    /// Like [`Self::receive`] for whichever contract message this receiver
    /// checks, returned as [`AnyMessage`].
    pub fn receive_any(
        &mut self,
        frame: &CanFrame,
        now_us: u64,
    ) -> Result<(AnyMessage, CheckStatus), CanError> {
        let (status, word) = self.check(frame, now_us)?;
        let msg = read_any(self.spec.kind, word).map_err(|e| self.error(e))?;
        self.accept(status, now_us);
        Ok((msg, status))
    }
}

/// Bus-level counts not tied to one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusCounters {
    /// Frames whose identifier is not one this node reads.
    pub unknown_id: u64,
    /// Error frames reported by the controller.
    pub error_frames: u64,
    /// Bus-off reports among them.
    pub bus_off: u64,
}

/// All receivers of one node: dispatches each frame by identifier to the
/// E2E receiver of the message (sent by the other node) and counts the rest.
#[derive(Debug, Clone, PartialEq)]
pub struct Inbox {
    receivers: [Option<E2eReceiver>; MESSAGES.len()],
    bus: BusCounters,
}

impl Inbox {
    /// An inbox for `node`: it reads every contract message the other node
    /// sends (NEAT reads speed, route target and heartbeat; VEHICLE reads
    /// actuation and status).
    pub fn for_node(node: Node, cfg: E2eConfig, now_us: u64) -> Self {
        let mut receivers = [None; MESSAGES.len()];
        for (slot, m) in receivers.iter_mut().zip(MESSAGES) {
            if node.receives(m) {
                *slot = Some(E2eReceiver::new(m, cfg, now_us));
            }
        }
        Self {
            receivers,
            bus: BusCounters::default(),
        }
    }

    /// An inbox that reads every contract message (bus monitors, log checks).
    pub fn all(cfg: E2eConfig, now_us: u64) -> Self {
        let mut receivers = [None; MESSAGES.len()];
        for (slot, m) in receivers.iter_mut().zip(MESSAGES) {
            *slot = Some(E2eReceiver::new(m, cfg, now_us));
        }
        Self {
            receivers,
            bus: BusCounters::default(),
        }
    }

    /// The messages this inbox reads (for kernel filters).
    pub fn specs(&self) -> impl Iterator<Item = &'static MessageSpec> + '_ {
        self.receivers.iter().flatten().map(|r| r.spec())
    }

    /// The receiver of one message, if this inbox reads it.
    pub fn receiver(&self, spec: &MessageSpec) -> Option<&E2eReceiver> {
        self.receivers
            .iter()
            .flatten()
            .find(|r| r.spec().id == spec.id)
    }

    /// Mutable receiver of one message (to reset it).
    pub fn receiver_mut(&mut self, spec: &MessageSpec) -> Option<&mut E2eReceiver> {
        self.receivers
            .iter_mut()
            .flatten()
            .find(|r| r.spec().id == spec.id)
    }

    /// Bus-level counts.
    pub const fn bus_counters(&self) -> &BusCounters {
        &self.bus
    }

    /// Checks and decodes one data frame received at `now_us`.
    pub fn on_frame(
        &mut self,
        frame: &CanFrame,
        now_us: u64,
    ) -> Result<(AnyMessage, CheckStatus), CanError> {
        let raw = frame.id().raw();
        match self
            .receivers
            .iter_mut()
            .flatten()
            .find(|r| u32::from(r.spec().id) == raw)
        {
            Some(r) => r.receive_any(frame, now_us),
            None => {
                self.bus.unknown_id = self.bus.unknown_id.saturating_add(1);
                Err(CanError::UnknownId { id: frame.id() })
            }
        }
    }

    /// Counts an error frame and hands it back as a typed fault.
    pub fn on_error_frame(&mut self, e: crate::frame::BusErrorFrame) -> CanError {
        self.bus.error_frames = self.bus.error_frames.saturating_add(1);
        if e.is_bus_off() {
            self.bus.bus_off = self.bus.bus_off.saturating_add(1);
        }
        CanError::ErrorFrame(e)
    }

    /// Applies timeouts to every receiver at `now_us`; returns the first
    /// timeout that fired on this call, if any.
    pub fn poll(&mut self, now_us: u64) -> Result<(), CanError> {
        let mut first = Ok(());
        for r in self.receivers.iter_mut().flatten() {
            if let Err(e) = r.poll(now_us) {
                if first.is_ok() {
                    first = Err(e);
                }
            }
        }
        first
    }
}

#[cfg(test)]
#[path = "e2e_tests.rs"]
mod tests;
