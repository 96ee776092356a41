//! Plain, `Copy` CAN frame types, independent of the transport.

use crate::CanError;

/// Largest 11-bit identifier.
pub const SFF_MAX: u32 = 0x7FF;
/// Largest 29-bit identifier.
pub const EFF_MAX: u32 = 0x1FFF_FFFF;

/// A CAN identifier: standard (11-bit) or extended (29-bit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CanId {
    /// 11-bit identifier.
    Standard(u16),
    /// 29-bit identifier.
    Extended(u32),
}

impl CanId {
    /// A standard identifier, checked to fit 11 bits.
    pub const fn standard(raw: u32) -> Result<Self, CanError> {
        if raw <= SFF_MAX {
            Ok(CanId::Standard(raw as u16))
        } else {
            Err(CanError::InvalidId { raw, bits: 11 })
        }
    }

    /// An extended identifier, checked to fit 29 bits.
    pub const fn extended(raw: u32) -> Result<Self, CanError> {
        if raw <= EFF_MAX {
            Ok(CanId::Extended(raw))
        } else {
            Err(CanError::InvalidId { raw, bits: 29 })
        }
    }

    /// The identifier's number, whichever format.
    pub const fn raw(self) -> u32 {
        match self {
            CanId::Standard(v) => v as u32,
            CanId::Extended(v) => v,
        }
    }

    /// True for a 29-bit identifier.
    pub const fn is_extended(self) -> bool {
        matches!(self, CanId::Extended(_))
    }
}

impl core::fmt::Display for CanId {
    /// candump spelling: 3 hex digits standard, 8 hex digits extended.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CanId::Standard(v) => write!(f, "{v:03X}"),
            CanId::Extended(v) => write!(f, "{v:08X}"),
        }
    }
}

/// Most data bytes of a classical CAN frame.
pub const MAX_DATA_LEN: usize = 8;

/// A classical CAN data frame (at most 8 bytes). `Copy`, 16 bytes, no heap.
///
/// The fields are private so that a frame always holds a valid length
/// (0..=8) and zeros past it: every constructor checks the length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: CanId,
    len: u8,
    data: [u8; MAX_DATA_LEN],
}

impl CanFrame {
    /// A frame from an identifier and up to 8 data bytes.
    pub fn new(id: CanId, bytes: &[u8]) -> Result<Self, CanError> {
        if bytes.len() > MAX_DATA_LEN {
            return Err(CanError::TooLong { len: bytes.len() });
        }
        let mut data = [0u8; MAX_DATA_LEN];
        data[..bytes.len()].copy_from_slice(bytes);
        Ok(Self {
            id,
            len: bytes.len() as u8,
            data,
        })
    }

    /// A frame of the first (at most) 8 of `bytes`: for transports whose
    /// classic frames cannot carry more, so nothing is ever cut in practice.
    pub fn new_truncated(id: CanId, bytes: &[u8]) -> Self {
        let n = bytes.len().min(MAX_DATA_LEN);
        let mut data = [0u8; MAX_DATA_LEN];
        data[..n].copy_from_slice(&bytes[..n]);
        Self {
            id,
            len: n as u8,
            data,
        }
    }

    /// A frame from an identifier, a data length and an 8-byte buffer whose
    /// first `len` bytes are the data (the rest is ignored and stored as
    /// zero). A length over 8 is refused.
    pub const fn from_parts(
        id: CanId,
        len: u8,
        data: [u8; MAX_DATA_LEN],
    ) -> Result<Self, CanError> {
        if len as usize > MAX_DATA_LEN {
            return Err(CanError::TooLong { len: len as usize });
        }
        let mut kept = [0u8; MAX_DATA_LEN];
        let mut i = 0;
        while i < len as usize {
            kept[i] = data[i];
            i += 1;
        }
        Ok(Self {
            id,
            len,
            data: kept,
        })
    }

    /// A frame of the contract's own encoder: `len` is a DBC DLC (at most 8,
    /// proved against the DBC; clamped all the same) and `data` is zero past it.
    pub(crate) const fn sealed(id: CanId, len: u8, data: [u8; MAX_DATA_LEN]) -> Self {
        let len = if len as usize > MAX_DATA_LEN {
            MAX_DATA_LEN as u8
        } else {
            len
        };
        Self { id, len, data }
    }

    /// The identifier.
    pub const fn id(&self) -> CanId {
        self.id
    }

    /// The data length, 0..=8.
    pub const fn len(&self) -> u8 {
        self.len
    }

    /// True for a frame without data bytes.
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// All 8 data bytes; bytes past [`CanFrame::len`] are zero.
    pub const fn data(&self) -> &[u8; MAX_DATA_LEN] {
        &self.data
    }

    /// The valid data bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// The valid data bytes, to change in place (the length stays).
    pub fn payload_mut(&mut self) -> &mut [u8] {
        &mut self.data[..usize::from(self.len)]
    }

    /// The same frame under another identifier.
    pub const fn with_id(mut self, id: CanId) -> Self {
        self.id = id;
        self
    }

    /// The same frame cut or zero-extended to `len` bytes; a length over 8
    /// is refused.
    pub const fn with_len(self, len: u8) -> Result<Self, CanError> {
        Self::from_parts(self.id, len, self.data)
    }
}

impl core::fmt::Display for CanFrame {
    /// candump/cansend spelling `ID#DATA`.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}#", self.id)?;
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// An error frame reported by the CAN controller (SocketCAN `CAN_ERR_FLAG`).
///
/// `class` is the error class from the identifier (`CAN_ERR_*` bits of
/// `linux/can/error.h`: 0x1 TX timeout, 0x2 lost arbitration, 0x4 controller
/// problem, 0x8 protocol violation, 0x10 transceiver, 0x20 no ACK, 0x40 bus
/// off, 0x80 bus error, 0x100 restarted), `data` the detail bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BusErrorFrame {
    /// Error class bits (identifier without `CAN_ERR_FLAG`).
    pub class: u32,
    /// Detail bytes.
    pub data: [u8; 8],
}

impl BusErrorFrame {
    /// Error class: a transmission timed out.
    pub const TX_TIMEOUT: u32 = 0x1;
    /// Error class: this node lost arbitration (normal on a shared bus).
    pub const LOST_ARBITRATION: u32 = 0x2;
    /// Error class: controller problem, detail in `data[1]` (`CTRL_*`).
    pub const CONTROLLER: u32 = 0x4;
    /// Error class: protocol violation (a single bit, stuff or form error).
    pub const PROTOCOL: u32 = 0x8;
    /// Error class: transceiver status (wiring), detail in `data[4]`.
    pub const TRANSCEIVER: u32 = 0x10;
    /// Error class: no node acknowledged a transmission.
    pub const NO_ACK: u32 = 0x20;
    /// Error class: the controller went bus-off.
    pub const BUS_OFF: u32 = 0x40;
    /// Error class: bus error (reported per error when bus-error reporting is on).
    pub const BUS_ERROR: u32 = 0x80;
    /// Error class: the controller was restarted.
    pub const RESTARTED: u32 = 0x100;
    /// Error class: error counter values in `data[6..8]` (information).
    pub const COUNTERS: u32 = 0x200;

    /// Controller detail (`data[1]`): receive buffer overflow (frames lost).
    pub const CTRL_RX_OVERFLOW: u8 = 0x01;
    /// Controller detail: transmit buffer overflow (frames lost).
    pub const CTRL_TX_OVERFLOW: u8 = 0x02;
    /// Controller detail: receive error counter reached the warning level.
    pub const CTRL_RX_WARNING: u8 = 0x04;
    /// Controller detail: transmit error counter reached the warning level.
    pub const CTRL_TX_WARNING: u8 = 0x08;
    /// Controller detail: error-passive on receive.
    pub const CTRL_RX_PASSIVE: u8 = 0x10;
    /// Controller detail: error-passive on transmit.
    pub const CTRL_TX_PASSIVE: u8 = 0x20;
    /// Controller detail: back to error-active (recovery).
    pub const CTRL_ACTIVE: u8 = 0x40;

    /// An error frame of `class` whose controller detail (`data[1]`) is
    /// `controller_detail`, other bytes zero: what fault injection sends.
    pub const fn new(class: u32, controller_detail: u8) -> Self {
        let mut data = [0u8; 8];
        data[1] = controller_detail;
        Self { class, data }
    }

    /// True when the controller reports bus-off.
    pub const fn is_bus_off(&self) -> bool {
        self.class & Self::BUS_OFF != 0
    }

    /// True when the bus can no longer be trusted to carry actuation and
    /// inputs: frames are lost or not sent (TX timeout, no ACK, bus-off,
    /// buffer overflow), the controller is error-passive or reports an
    /// unspecified problem, or the transceiver reports a wiring fault.
    ///
    /// Lost arbitration, single protocol or bus errors (the CAN protocol
    /// retransmits; persistent ones escalate to error-passive and bus-off),
    /// error-warning levels, recovery (error-active, restarted) and counter
    /// reports are normal life on a shared vehicle bus: counted, not faults.
    /// A safe stop on each of them would stop the car on a busy bus.
    pub const fn is_severe(&self) -> bool {
        const SEVERE: u32 = BusErrorFrame::TX_TIMEOUT
            | BusErrorFrame::TRANSCEIVER
            | BusErrorFrame::NO_ACK
            | BusErrorFrame::BUS_OFF;
        const BENIGN_CTRL: u8 = BusErrorFrame::CTRL_RX_WARNING
            | BusErrorFrame::CTRL_TX_WARNING
            | BusErrorFrame::CTRL_ACTIVE;
        let ctrl = self.data[1];
        self.class & SEVERE != 0
            || (self.class & Self::CONTROLLER != 0 && (ctrl == 0 || ctrl & !BENIGN_CTRL != 0))
    }
}

impl core::fmt::Display for BusErrorFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        const NAMES: [&str; 10] = [
            "tx-timeout",
            "lost-arbitration",
            "controller",
            "protocol",
            "transceiver",
            "no-ack",
            "bus-off",
            "bus-error",
            "restarted",
            "counters",
        ];
        write!(f, "class {:#x}", self.class)?;
        for (i, n) in NAMES.iter().enumerate() {
            if self.class & (1 << i) != 0 {
                write!(f, " {n}")?;
            }
        }
        Ok(())
    }
}

/// What a receive path yields: a data frame or a controller error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RxEvent {
    /// A data frame.
    Frame(CanFrame),
    /// An error frame (surfaced, never dropped silently).
    Error(BusErrorFrame),
}

/// A kernel-style acceptance filter: a frame passes if
/// `frame_raw & mask == id & mask`, where `frame_raw` includes
/// [`IdFilter::EXTENDED_FLAG`] for extended frames (the SocketCAN rule).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdFilter {
    /// Identifier to match (with `EXTENDED_FLAG` for extended IDs).
    pub id: u32,
    /// Bits of the identifier that must match.
    pub mask: u32,
}

impl IdFilter {
    /// Flag bit marking extended identifiers (SocketCAN `CAN_EFF_FLAG`).
    pub const EXTENDED_FLAG: u32 = 0x8000_0000;

    /// Passes exactly one standard identifier, and an extended frame whose
    /// 29-bit number equals it (so a standard/extended mix-up by the sender
    /// reaches the decoder and is reported, instead of vanishing).
    pub const fn standard_and_mixups(id: u16) -> Self {
        Self {
            id: id as u32,
            mask: EFF_MAX,
        }
    }

    /// Passes exactly one identifier in exactly its format.
    pub const fn exact(id: CanId) -> Self {
        match id {
            CanId::Standard(v) => Self {
                id: v as u32,
                mask: Self::EXTENDED_FLAG | SFF_MAX,
            },
            CanId::Extended(v) => Self {
                id: v | Self::EXTENDED_FLAG,
                mask: Self::EXTENDED_FLAG | EFF_MAX,
            },
        }
    }

    /// True if the filter passes `id`.
    pub const fn matches(&self, id: CanId) -> bool {
        let raw = match id {
            CanId::Standard(v) => v as u32,
            CanId::Extended(v) => v | Self::EXTENDED_FLAG,
        };
        raw & self.mask == self.id & self.mask
    }
}

#[cfg(test)]
mod tests {
    use super::BusErrorFrame as E;
    use super::{CanFrame, CanId};
    use crate::CanError;

    #[test]
    fn a_frame_never_holds_more_than_8_bytes() {
        let id = CanId::Standard(0x120);
        for len in 9..=u8::MAX {
            assert_eq!(
                CanFrame::from_parts(id, len, [0xAA; 8]),
                Err(CanError::TooLong { len: len.into() })
            );
        }
        assert_eq!(
            CanFrame::new(id, &[0; 9]),
            Err(CanError::TooLong { len: 9 })
        );
        let f = CanFrame::from_parts(id, 3, [0xAA; 8]).unwrap();
        assert_eq!((f.len(), f.payload()), (3, &[0xAA; 3][..]));
        // Bytes past the length are stored as zero.
        assert_eq!(f.data(), &[0xAA, 0xAA, 0xAA, 0, 0, 0, 0, 0]);
        assert!(f.with_len(9).is_err());
        let longer = f.with_len(5).unwrap();
        assert_eq!(longer.payload(), &[0xAA, 0xAA, 0xAA, 0, 0]);
        assert_eq!(f.with_id(CanId::Extended(7)).id(), CanId::Extended(7));
        let mut g = f;
        g.payload_mut()[0] = 1;
        assert_eq!((g.data()[0], g.len()), (1, 3));
    }

    fn frame(class: u32, ctrl: u8) -> E {
        E::new(class, ctrl)
    }

    #[test]
    fn error_frames_that_lose_or_block_frames_are_severe() {
        for class in [E::TX_TIMEOUT, E::TRANSCEIVER, E::NO_ACK, E::BUS_OFF] {
            assert!(frame(class, 0).is_severe(), "class {class:#x}");
        }
        for ctrl in [
            E::CTRL_RX_OVERFLOW,
            E::CTRL_TX_OVERFLOW,
            E::CTRL_RX_PASSIVE,
            E::CTRL_TX_PASSIVE,
            // Unspecified controller problem: assume the worst.
            0,
            // A warning together with passive is still passive.
            E::CTRL_TX_WARNING | E::CTRL_TX_PASSIVE,
        ] {
            assert!(frame(E::CONTROLLER, ctrl).is_severe(), "ctrl {ctrl:#x}");
        }
        // A benign class does not hide a severe one in the same frame.
        assert!(frame(E::LOST_ARBITRATION | E::BUS_OFF, 0).is_severe());
    }

    #[test]
    fn normal_shared_bus_events_are_not_severe() {
        for class in [
            E::LOST_ARBITRATION,
            E::PROTOCOL,
            E::BUS_ERROR,
            E::RESTARTED,
            E::COUNTERS,
            E::PROTOCOL | E::BUS_ERROR,
        ] {
            assert!(!frame(class, 0).is_severe(), "class {class:#x}");
        }
        for ctrl in [E::CTRL_RX_WARNING, E::CTRL_TX_WARNING, E::CTRL_ACTIVE] {
            assert!(!frame(E::CONTROLLER, ctrl).is_severe(), "ctrl {ctrl:#x}");
        }
        // The detail byte only counts with the controller class.
        assert!(!frame(E::PROTOCOL, E::CTRL_TX_PASSIVE).is_severe());
    }
}
