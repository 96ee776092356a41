//! The one error type of the crate.
//!
//! Every variant that can arise on the control path (codec, E2E checks, bus
//! events) carries only `Copy` data (`&'static str` names and numbers), so
//! creating it neither allocates nor formats. Variants holding a `String`
//! or an `std::io::ErrorKind` only come from tooling and transport paths (log
//! files, name look-ups, sockets); they exist with the `std` feature.

use crate::frame::{BusErrorFrame, CanId};

/// Everything that can go wrong on the bus contract, as a typed fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CanError {
    /// The frame's data length does not match the DBC.
    #[error("{message}: wrong DLC {got}, the DBC says {expected}")]
    WrongDlc {
        /// Message name from the DBC.
        message: &'static str,
        /// DLC in the DBC.
        expected: u8,
        /// DLC received.
        got: u8,
    },
    /// No message of the contract has this identifier.
    #[error("unknown CAN identifier {id}")]
    UnknownId {
        /// The identifier received.
        id: CanId,
    },
    /// The identifier matches a contract message but in the other format
    /// (an extended frame carrying a standard ID's number, or the reverse).
    #[error("{message}: identifier {id} has the wrong format (the DBC uses 11-bit standard IDs)")]
    IdFormatMismatch {
        /// Message name from the DBC.
        message: &'static str,
        /// The identifier received.
        id: CanId,
    },
    /// A physical signal value lies outside its DBC range.
    #[error("signal {signal} = {value} is outside its DBC range [{min}, {max}]")]
    OutOfRange {
        /// Signal name from the DBC.
        signal: &'static str,
        /// The offending physical value.
        value: f64,
        /// DBC minimum.
        min: f64,
        /// DBC maximum.
        max: f64,
    },
    /// A physical signal value is NaN or infinite.
    #[error("signal {signal} is not a finite number")]
    NotFinite {
        /// Signal name from the DBC.
        signal: &'static str,
    },
    /// A raw enumeration value has no meaning in the DBC value table.
    #[error("signal {signal}: raw value {raw} is not in the DBC value table")]
    InvalidEnum {
        /// Signal name from the DBC.
        signal: &'static str,
        /// The raw value received.
        raw: u64,
    },
    /// The E2E CRC in byte 0 does not match the data.
    #[error("{message}: E2E CRC mismatch (received {received:#04x}, computed {computed:#04x})")]
    CrcMismatch {
        /// Message name from the DBC.
        message: &'static str,
        /// CRC found in the frame.
        received: u8,
        /// CRC computed over data ID and payload.
        computed: u8,
    },
    /// The alive counter did not change (frozen sender or replayed frame).
    #[error("{message}: E2E alive counter repeated ({counter})")]
    RepeatedCounter {
        /// Message name from the DBC.
        message: &'static str,
        /// The repeated counter value.
        counter: u8,
    },
    /// The alive counter advanced by more than the configured maximum delta.
    #[error(
        "{message}: E2E alive counter jumped {from} -> {to} (delta {delta} > max {max_delta})"
    )]
    CounterJump {
        /// Message name from the DBC.
        message: &'static str,
        /// Last accepted counter.
        from: u8,
        /// Counter received.
        to: u8,
        /// `(to - from) mod 16`.
        delta: u8,
        /// Configured maximum delta.
        max_delta: u8,
    },
    /// No valid frame of this message arrived within its timeout.
    #[error("{message}: no valid frame for {silent_us} us (timeout {timeout_us} us)")]
    Timeout {
        /// Message name from the DBC.
        message: &'static str,
        /// Time since the last valid frame (or since start), microseconds.
        silent_us: u64,
        /// Configured timeout, microseconds.
        timeout_us: u64,
    },
    /// The controller reported an error frame.
    #[error("bus error frame: {0}")]
    ErrorFrame(BusErrorFrame),
    /// A remote (RTR) or CAN FD frame, which the contract does not use.
    #[error("frame {id}: {kind} frames are not part of the contract")]
    UnsupportedFrame {
        /// The identifier received.
        id: CanId,
        /// `"remote"` or `"CAN FD"`.
        kind: &'static str,
    },
    /// A CAN identifier outside the 11-bit or 29-bit range.
    #[error("identifier {raw:#x} does not fit a {bits}-bit CAN identifier")]
    InvalidId {
        /// The raw number.
        raw: u32,
        /// 11 or 29.
        bits: u8,
    },
    /// More than 8 data bytes for a classical CAN frame.
    #[error("{len} data bytes do not fit a classical CAN frame (max 8)")]
    TooLong {
        /// Bytes offered.
        len: usize,
    },
    /// The network interface is down (or vanished); the transport reconnects.
    #[error("CAN interface is down")]
    InterfaceDown,
    /// The transmit queue is full; the frame was not sent.
    #[error("CAN transmit queue full")]
    TxQueueFull,
    /// The receiver could not keep up; frames were lost before we read them.
    #[error("receive queue overrun: {lost} frames lost")]
    RxOverrun {
        /// Frames lost.
        lost: u64,
    },
    /// Another I/O failure on the socket.
    #[cfg(feature = "std")]
    #[error("CAN socket {op}: {kind}")]
    Io {
        /// What was being done (`"read"`, `"write"`, `"open"`).
        op: &'static str,
        /// The error's kind.
        kind: std::io::ErrorKind,
    },
    /// Opening an interface failed (tooling path, allocates).
    #[cfg(feature = "std")]
    #[error("cannot open CAN interface {iface}: {reason}")]
    Open {
        /// Interface name.
        iface: String,
        /// The OS error text.
        reason: String,
    },
    /// A line of a candump log did not parse (tooling path, allocates).
    #[cfg(feature = "std")]
    #[error("candump log line {line}: {reason}")]
    LogParse {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a log file failed (tooling path, allocates).
    #[cfg(feature = "std")]
    #[error("candump log {path}: {reason}")]
    LogIo {
        /// The file.
        path: String,
        /// The OS error text.
        reason: String,
    },
    /// No message of that name in the DBC (tooling path, allocates).
    #[cfg(feature = "std")]
    #[error("no message named `{0}` in the DBC")]
    UnknownMessage(String),
    /// No signal of that name in the message (tooling path, allocates).
    #[cfg(feature = "std")]
    #[error("message {message} has no signal named `{signal}`")]
    UnknownSignal {
        /// Message name.
        message: &'static str,
        /// The name asked for.
        signal: String,
    },
    /// A signal of the message was given no value (tooling path).
    #[error("message {message}: no value given for signal {signal}")]
    MissingSignal {
        /// Message name.
        message: &'static str,
        /// The signal left out.
        signal: &'static str,
    },
}
