//! The bus contract as constant tables: a mirror of `can/neat.dbc`.
//!
//! The DBC file is the single source of truth; these tables exist so that the
//! control path can encode and decode without parsing text or allocating. The
//! test `can/tests/dbc_contract.rs` parses the DBC with the `can-dbc` crate and
//! proves every message and signal here matches it (ID, DLC, sender, cycle
//! time, send type, data ID, start bit, length, byte order, signedness,
//! scale, offset, range, unit, value tables), so the two cannot drift apart.
//! The physical ranges of speed, yaw rate and route target are the shared
//! plausibility limits of [`crate::limits`], so that test also proves
//! those limits equal the DBC.

use crate::limits::{MAX_SPEED_MPS, MAX_TARGET_M, MAX_YAW_RATE_RADPS, MIN_SPEED_MPS};
use crate::{frame::CanId, CanError};

/// The DBC text, embedded so tools can print or re-parse it.
pub const DBC_TEXT: &str = include_str!("../../neat.dbc");

/// A node of the DBC (`BU_`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Node {
    /// The NEAT runtime.
    Neat,
    /// The vehicle gateway or HIL plant.
    Vehicle,
}

impl Node {
    /// The node's name in the DBC.
    pub const fn name(self) -> &'static str {
        match self {
            Node::Neat => "NEAT",
            Node::Vehicle => "VEHICLE",
        }
    }

    /// True if this node receives `m`: every message the other node sends.
    pub fn receives(self, m: &MessageSpec) -> bool {
        m.sender != self
    }

    /// The contract messages this node receives (its inbox, and its kernel
    /// acceptance filters).
    pub fn reads(self) -> impl Iterator<Item = &'static MessageSpec> {
        MESSAGES.into_iter().filter(move |m| self.receives(m))
    }
}

/// How a message is sent (`GenMsgSendType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendType {
    /// Sent every `cycle_ms`.
    Cyclic,
    /// Sent when something changes.
    OnEvent,
    /// Sent every `cycle_ms` while the sender's feature is in use (a
    /// receiver does not time out before its first frame).
    IfActive,
}

impl SendType {
    /// The DBC enumeration label.
    pub const fn label(self) -> &'static str {
        match self {
            SendType::Cyclic => "Cyclic",
            SendType::OnEvent => "OnEvent",
            SendType::IfActive => "IfActive",
        }
    }
}

/// What a signal carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignalRole {
    /// Application data.
    Data,
    /// E2E alive counter (4 bits).
    Counter,
    /// E2E CRC (byte 0).
    Crc,
}

/// One signal (`SG_`). All signals are Intel (little-endian) byte order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalSpec {
    /// Name in the DBC.
    pub name: &'static str,
    /// DBC start bit (Intel: bit index of the least significant bit).
    pub start_bit: u8,
    /// Length in bits.
    pub len: u8,
    /// Two's-complement signed raw value.
    pub signed: bool,
    /// Physical = raw * scale + offset.
    pub scale: f64,
    /// Physical = raw * scale + offset.
    pub offset: f64,
    /// DBC physical minimum.
    pub min: f64,
    /// DBC physical maximum.
    pub max: f64,
    /// DBC unit text.
    pub unit: &'static str,
    /// Data, counter or CRC.
    pub role: SignalRole,
    /// Value table (`VAL_`) as (raw, label) pairs; empty when none.
    pub values: &'static [(u64, &'static str)],
}

impl SignalSpec {
    /// Mask of `len` bits.
    pub const fn mask(&self) -> u64 {
        if self.len >= 64 {
            u64::MAX
        } else {
            (1u64 << self.len) - 1
        }
    }

    /// Extracts the raw value (sign-extended for signed signals) from the
    /// little-endian 64-bit view of the payload.
    pub const fn extract_raw(&self, word: u64) -> i64 {
        let v = (word >> self.start_bit) & self.mask();
        if self.signed && self.len < 64 && (v >> (self.len - 1)) & 1 == 1 {
            (v | !self.mask()) as i64
        } else {
            v as i64
        }
    }

    /// Inserts a raw value (two's complement for signed signals).
    pub const fn insert_raw(&self, word: u64, raw: i64) -> u64 {
        let m = self.mask() << self.start_bit;
        (word & !m) | (((raw as u64) & self.mask()) << self.start_bit)
    }

    /// Smallest and largest raw value the bit field can hold.
    pub const fn raw_limits(&self) -> (i64, i64) {
        if self.signed {
            (-(1i64 << (self.len - 1)), (1i64 << (self.len - 1)) - 1)
        } else {
            (0, self.mask() as i64)
        }
    }

    /// Raw to physical.
    pub fn physical(&self, raw: i64) -> f64 {
        raw as f64 * self.scale + self.offset
    }

    /// Checks a physical value against the DBC range.
    pub fn check_range(&self, value: f64) -> Result<(), CanError> {
        if !value.is_finite() {
            return Err(CanError::NotFinite { signal: self.name });
        }
        // Half a raw step of slack for rounding at the limits.
        let eps = self.scale.abs() * 1e-6;
        if value < self.min - eps || value > self.max + eps {
            return Err(CanError::OutOfRange {
                signal: self.name,
                value,
                min: self.min,
                max: self.max,
            });
        }
        Ok(())
    }

    /// Physical to raw, range-checked against the DBC range.
    pub fn to_raw(&self, value: f64) -> Result<i64, CanError> {
        self.check_range(value)?;
        let raw = libm::round((value - self.offset) / self.scale);
        let (lo, hi) = self.raw_limits();
        // The DBC ranges fit their bit fields (proved by the DBC test); this
        // clamp only guards against a future table edit.
        Ok((raw as i64).clamp(lo, hi))
    }

    /// Decodes one signal from the payload word, range-checked.
    pub fn decode(&self, word: u64) -> Result<f64, CanError> {
        let raw = self.extract_raw(word);
        if !self.values.is_empty() && !self.values.iter().any(|&(r, _)| r as i64 == raw) {
            return Err(CanError::InvalidEnum {
                signal: self.name,
                raw: raw as u64,
            });
        }
        let v = self.physical(raw);
        self.check_range(v)?;
        Ok(v)
    }
}

/// One message (`BO_`) with its attributes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageSpec {
    /// Name in the DBC.
    pub name: &'static str,
    /// 11-bit standard identifier.
    pub id: u16,
    /// Data length code.
    pub dlc: u8,
    /// Sending node.
    pub sender: Node,
    /// `GenMsgCycleTime`, milliseconds.
    pub cycle_ms: u32,
    /// `GenMsgSendType`.
    pub send_type: SendType,
    /// `E2EDataID`: the 16-bit data ID the CRC covers.
    pub data_id: u16,
    /// Signals, CRC first, counter second.
    pub signals: &'static [SignalSpec],
}

impl MessageSpec {
    /// The identifier as a [`CanId`].
    pub const fn can_id(&self) -> CanId {
        CanId::Standard(self.id)
    }

    /// The CRC signal (always byte 0).
    pub const fn crc_signal(&self) -> &'static SignalSpec {
        &self.signals[0]
    }

    /// The alive counter signal (always the low nibble of byte 1).
    pub const fn counter_signal(&self) -> &'static SignalSpec {
        &self.signals[1]
    }

    /// Looks a signal up by name (tooling path).
    #[cfg(feature = "std")]
    pub fn signal(&'static self, name: &str) -> Result<&'static SignalSpec, CanError> {
        self.signals
            .iter()
            .find(|s| s.name.eq_ignore_ascii_case(name))
            .ok_or_else(|| CanError::UnknownSignal {
                message: self.name,
                signal: name.to_string(),
            })
    }
}

const fn crc(name: &'static str) -> SignalSpec {
    SignalSpec {
        name,
        start_bit: 0,
        len: 8,
        signed: false,
        scale: 1.0,
        offset: 0.0,
        min: 0.0,
        max: 255.0,
        unit: "",
        role: SignalRole::Crc,
        values: &[],
    }
}

const fn counter(name: &'static str) -> SignalSpec {
    SignalSpec {
        name,
        start_bit: 8,
        len: 4,
        signed: false,
        scale: 1.0,
        offset: 0.0,
        min: 0.0,
        max: 15.0,
        unit: "",
        role: SignalRole::Counter,
        values: &[],
    }
}

#[allow(clippy::too_many_arguments)]
const fn data(
    name: &'static str,
    start_bit: u8,
    len: u8,
    signed: bool,
    scale: f64,
    min: f64,
    max: f64,
    unit: &'static str,
) -> SignalSpec {
    SignalSpec {
        name,
        start_bit,
        len,
        signed,
        scale,
        offset: 0.0,
        min,
        max,
        unit,
        role: SignalRole::Data,
        values: &[],
    }
}

const fn flag(name: &'static str, bit: u8) -> SignalSpec {
    data(name, bit, 1, false, 1.0, 0.0, 1.0, "")
}

/// Value table of the runtime state signals.
pub const RUNTIME_STATE_VALUES: &[(u64, &str)] = &[
    (0, "Init"),
    (1, "Standby"),
    (2, "Engaged"),
    (3, "SafeStop"),
    (4, "Fault"),
];

const fn state(name: &'static str) -> SignalSpec {
    let mut s = data(name, 12, 4, false, 1.0, 0.0, 4.0, "");
    s.values = RUNTIME_STATE_VALUES;
    s
}

/// `NEAT_DriverHeartbeat` (0x0A0, VEHICLE -> NEAT, cyclic 20 ms).
pub const DRIVER_HEARTBEAT: MessageSpec = MessageSpec {
    name: "NEAT_DriverHeartbeat",
    id: 0x0A0,
    dlc: 8,
    sender: Node::Vehicle,
    cycle_ms: 20,
    send_type: SendType::Cyclic,
    data_id: 0x4E41,
    signals: &[
        crc("DHB_CRC"),
        counter("DHB_Counter"),
        flag("DHB_EngageRequest", 16),
        flag("DHB_BrakePedalOverride", 17),
        flag("DHB_SteeringOverride", 18),
        flag("DHB_AcceleratorOverride", 19),
    ],
};

/// `NEAT_VehicleSpeed` (0x0B0, VEHICLE -> NEAT, cyclic 20 ms).
pub const VEHICLE_SPEED: MessageSpec = MessageSpec {
    name: "NEAT_VehicleSpeed",
    id: 0x0B0,
    dlc: 8,
    sender: Node::Vehicle,
    cycle_ms: 20,
    send_type: SendType::Cyclic,
    data_id: 0x4E42,
    signals: &[
        crc("VSP_CRC"),
        counter("VSP_Counter"),
        data(
            "VSP_Speed",
            16,
            16,
            false,
            0.01,
            MIN_SPEED_MPS,
            MAX_SPEED_MPS,
            "m/s",
        ),
        data(
            "VSP_YawRate",
            32,
            16,
            true,
            0.0001,
            -MAX_YAW_RATE_RADPS,
            MAX_YAW_RATE_RADPS,
            "rad/s",
        ),
    ],
};

/// `NEAT_Actuation` (0x120, NEAT -> VEHICLE, cyclic 50 ms = every control tick).
pub const ACTUATION: MessageSpec = MessageSpec {
    name: "NEAT_Actuation",
    id: 0x120,
    dlc: 8,
    sender: Node::Neat,
    cycle_ms: 50,
    send_type: SendType::Cyclic,
    data_id: 0x4E43,
    signals: &[
        crc("ACT_CRC"),
        counter("ACT_Counter"),
        state("ACT_RuntimeState"),
        data("ACT_Steer", 16, 16, true, 0.0001, -1.0, 1.0, ""),
        data("ACT_Throttle", 32, 16, false, 0.0001, 0.0, 1.0, ""),
        data("ACT_Brake", 48, 16, false, 0.0001, 0.0, 1.0, ""),
    ],
};

/// `NEAT_RouteTarget` (0x200, VEHICLE -> NEAT, cyclic 100 ms).
pub const ROUTE_TARGET: MessageSpec = MessageSpec {
    name: "NEAT_RouteTarget",
    id: 0x200,
    dlc: 8,
    sender: Node::Vehicle,
    cycle_ms: 100,
    send_type: SendType::Cyclic,
    data_id: 0x4E44,
    signals: &[
        crc("RTG_CRC"),
        counter("RTG_Counter"),
        data(
            "RTG_TargetX",
            16,
            16,
            true,
            0.01,
            -MAX_TARGET_M,
            MAX_TARGET_M,
            "m",
        ),
        data(
            "RTG_TargetY",
            32,
            16,
            true,
            0.01,
            -MAX_TARGET_M,
            MAX_TARGET_M,
            "m",
        ),
    ],
};

/// `NEAT_RuntimeStatus` (0x310, NEAT -> VEHICLE, cyclic 100 ms).
pub const RUNTIME_STATUS: MessageSpec = MessageSpec {
    name: "NEAT_RuntimeStatus",
    id: 0x310,
    dlc: 8,
    sender: Node::Neat,
    cycle_ms: 100,
    send_type: SendType::Cyclic,
    data_id: 0x4E45,
    signals: &[
        crc("STS_CRC"),
        counter("STS_Counter"),
        state("STS_RuntimeState"),
        data("STS_FaultBits", 16, 16, false, 1.0, 0.0, 65535.0, ""),
        data("STS_DeadlineMisses", 32, 11, false, 1.0, 0.0, 2047.0, ""),
        flag("STS_LogDegraded", 43),
        data("STS_PerceptionAge", 44, 10, false, 1.0, 0.0, 1023.0, "ms"),
        data(
            "STS_PerceptionLatency",
            54,
            10,
            false,
            1.0,
            0.0,
            1023.0,
            "ms",
        ),
    ],
};

/// `NEAT_CameraStatus` (0x320, NEAT -> VEHICLE, cyclic 100 ms; sent only
/// when the runtime reads V4L2 cameras): per-camera fault bits (one byte
/// each: missing, stalled, skew, format, gone, recovering), the exposure
/// skew of the last frame set and the stale buffers dropped.
pub const CAMERA_STATUS: MessageSpec = MessageSpec {
    name: "NEAT_CameraStatus",
    id: 0x320,
    dlc: 8,
    sender: Node::Neat,
    cycle_ms: 100,
    send_type: SendType::IfActive,
    data_id: 0x4E50,
    signals: &[
        crc("CAM_CRC"),
        counter("CAM_Counter"),
        flag("CAM_FrontMissing", 16),
        flag("CAM_FrontStalled", 17),
        flag("CAM_FrontSkew", 18),
        flag("CAM_FrontFormat", 19),
        flag("CAM_FrontGone", 20),
        flag("CAM_FrontRecovering", 21),
        flag("CAM_LeftMissing", 24),
        flag("CAM_LeftStalled", 25),
        flag("CAM_LeftSkew", 26),
        flag("CAM_LeftFormat", 27),
        flag("CAM_LeftGone", 28),
        flag("CAM_LeftRecovering", 29),
        flag("CAM_RightMissing", 32),
        flag("CAM_RightStalled", 33),
        flag("CAM_RightSkew", 34),
        flag("CAM_RightFormat", 35),
        flag("CAM_RightGone", 36),
        flag("CAM_RightRecovering", 37),
        data("CAM_SkewMs", 40, 16, false, 0.1, 0.0, 6553.5, "ms"),
        data("CAM_DroppedFrames", 56, 8, false, 1.0, 0.0, 255.0, ""),
    ],
};

/// `NEAT_GnssStatus` (0x330, NEAT -> VEHICLE, cyclic 100 ms; sent only
/// while the route target comes from GNSS).
pub const GNSS_STATUS: MessageSpec = MessageSpec {
    name: "NEAT_GnssStatus",
    id: 0x330,
    dlc: 8,
    sender: Node::Neat,
    cycle_ms: 100,
    send_type: SendType::IfActive,
    data_id: 0x4E47,
    signals: &[
        crc("GNS_CRC"),
        counter("GNS_Counter"),
        data("GNS_FixMode", 12, 4, false, 1.0, 0.0, 3.0, ""),
        data("GNS_FixAge", 16, 16, false, 1.0, 0.0, 65535.0, "ms"),
        data("GNS_DistToRoute", 32, 16, false, 0.01, 0.0, 655.35, "m"),
        flag("GNS_NoFix", 48),
        flag("GNS_FixStale", 49),
        flag("GNS_OffRoute", 50),
    ],
};

/// Every message of the contract, ordered by identifier.
pub const MESSAGES: [&MessageSpec; 7] = [
    &DRIVER_HEARTBEAT,
    &VEHICLE_SPEED,
    &ACTUATION,
    &ROUTE_TARGET,
    &RUNTIME_STATUS,
    &CAMERA_STATUS,
    &GNSS_STATUS,
];

/// Finds the message a frame identifier belongs to. An extended identifier
/// whose number equals a contract ID is reported as a format mix-up.
pub fn message_for_id(id: CanId) -> Result<&'static MessageSpec, CanError> {
    let raw = id.raw();
    for m in MESSAGES {
        if u32::from(m.id) == raw {
            return if id.is_extended() {
                Err(CanError::IdFormatMismatch {
                    message: m.name,
                    id,
                })
            } else {
                Ok(m)
            };
        }
    }
    Err(CanError::UnknownId { id })
}

/// Finds a message by DBC name, case-insensitive, with or without the
/// `NEAT_` prefix (tooling path).
#[cfg(feature = "std")]
pub fn message_by_name(name: &str) -> Result<&'static MessageSpec, CanError> {
    MESSAGES
        .iter()
        .copied()
        .find(|m| {
            m.name.eq_ignore_ascii_case(name)
                || m.name
                    .strip_prefix("NEAT_")
                    .is_some_and(|s| s.eq_ignore_ascii_case(name))
        })
        .ok_or_else(|| CanError::UnknownMessage(name.to_string()))
}
