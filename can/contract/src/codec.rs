//! Encoding and decoding of the contract's messages.
//!
//! Everything here is allocation-free and never formats: the control tick
//! calls it. A frame is checked in this order: identifier (unknown, or
//! extended/standard mix-up), DLC, E2E CRC, then every data signal against
//! its DBC range and value table. Alive counters are checked by
//! [`crate::e2e::E2eReceiver`], which owns the per-message state.

use crate::crc::e2e_crc;
use crate::frame::{CanFrame, CanId};
use crate::spec::{
    actuation, driver_heartbeat, message_for_id, route_target, runtime_status, vehicle_speed,
    MessageKind, MessageSpec, SignalRole, SignalSpec, ACTUATION, DRIVER_HEARTBEAT, ROUTE_TARGET,
    RUNTIME_STATUS, VEHICLE_SPEED,
};
use crate::CanError;

pub use crate::camera_status::CameraStatus;
pub use crate::gnss_status::GnssStatus;

/// Most signals any contract message has (for fixed-size value arrays).
pub const MAX_SIGNALS: usize = 24;

/// State of the NEAT runtime: the supervisor's state machine, and the value
/// sent in actuation and status frames (the `VAL_` table of
/// `ACT_RuntimeState` / `STS_RuntimeState`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum RuntimeState {
    /// Starting up, no command yet.
    #[default]
    Init = 0,
    /// Healthy, waiting for the driver's engage request.
    Standby = 1,
    /// Driving: actuation commands are to be executed.
    Engaged = 2,
    /// Bringing the vehicle to a controlled stop after a fault or disengage.
    SafeStop = 3,
    /// Latched fault; the vehicle must not follow commands. The supervisor
    /// never enters it on its own; it is part of the wire contract.
    Fault = 4,
}

impl RuntimeState {
    /// From the raw DBC value.
    pub const fn from_raw(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(Self::Init),
            1 => Some(Self::Standby),
            2 => Some(Self::Engaged),
            3 => Some(Self::SafeStop),
            4 => Some(Self::Fault),
            _ => None,
        }
    }

    /// Lower-case name, for logs, telemetry and reports.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Init => "init",
            Self::Standby => "standby",
            Self::Engaged => "engaged",
            Self::SafeStop => "safe_stop",
            Self::Fault => "fault",
        }
    }

    /// The DBC value-table label.
    pub const fn label(self) -> &'static str {
        match self {
            Self::Init => "Init",
            Self::Standby => "Standby",
            Self::Engaged => "Engaged",
            Self::SafeStop => "SafeStop",
            Self::Fault => "Fault",
        }
    }
}

/// `NEAT_Actuation`: the command of one control tick and the runtime state
/// it was computed in. The one actuation type of the workspace: the
/// controller's request, the supervisor's limited output, the frame sent and
/// the command the plant executes (steer, throttle and brake are normalised,
/// without a unit).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Actuation {
    /// Steering, -1 (full left) .. 1 (full right).
    pub steer: f32,
    /// Throttle, 0 .. 1.
    pub throttle: f32,
    /// Brake, 0 .. 1.
    pub brake: f32,
    /// Runtime state when the command was computed.
    pub state: RuntimeState,
}

/// `NEAT_RuntimeStatus`: runtime health at 10 Hz. Counts and times
/// saturate at their field maximum on the wire instead of failing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RuntimeStatus {
    /// Current runtime state.
    pub state: RuntimeState,
    /// Active fault bits (meaning owned by `neat-runtime`'s `Faults`).
    pub fault_bits: u16,
    /// Deadline misses since start (saturates at 2047 on the wire).
    pub deadline_misses: u32,
    /// Age of the perception result used, ms (saturates at 1023).
    pub perception_age_ms: u32,
    /// Latency of the last perception result, ms (saturates at 1023).
    pub perception_latency_ms: u32,
    /// The flight recorder has lost records this run (does not stop the vehicle).
    pub log_degraded: bool,
}

/// `NEAT_VehicleSpeed`: speed and yaw rate from the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleSpeed {
    /// Longitudinal speed, m/s, 0 .. 100.
    pub speed_mps: f32,
    /// Yaw rate, rad/s, counter-clockwise positive, -3 .. 3.
    pub yaw_rate_radps: f32,
}

/// `NEAT_RouteTarget`: next route point in the NEAT ego frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RouteTarget {
    /// x, metres, positive to the right.
    pub x_m: f32,
    /// y, metres, forward negative (official NEAT agent convention).
    pub y_m: f32,
}

/// `NEAT_DriverHeartbeat`: driver intent and overrides.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriverHeartbeat {
    /// The driver requests autonomous driving.
    pub engage_request: bool,
    /// The driver presses the brake pedal.
    pub brake_pedal_override: bool,
    /// The driver applies steering torque.
    pub steering_override: bool,
    /// The driver presses the accelerator pedal.
    pub accelerator_override: bool,
}

impl DriverHeartbeat {
    /// True if any driver override is active.
    pub const fn any_override(&self) -> bool {
        self.brake_pedal_override || self.steering_override || self.accelerator_override
    }
}

/// A typed contract message: how its data signals map to the payload.
pub trait Message: Sized + Copy {
    /// The message's row of the contract tables.
    const SPEC: &'static MessageSpec;
    /// Writes the data signals (not CRC or counter) into the payload word,
    /// range-checking each value.
    fn write_signals(&self, word: u64) -> Result<u64, CanError>;
    /// Reads and range-checks the data signals from the payload word.
    fn read_signals(word: u64) -> Result<Self, CanError>;
}

/// A field of a typed message and the physical value of its signal.
pub(crate) trait Field: Sized {
    /// Writes the field into the payload word, range-checked.
    fn write(self, signal: &SignalSpec, word: u64) -> Result<u64, CanError>;
    /// Reads the field from the payload word, range-checked.
    fn read(signal: &SignalSpec, word: u64) -> Result<Self, CanError>;
}

impl Field for f32 {
    fn write(self, signal: &SignalSpec, word: u64) -> Result<u64, CanError> {
        signal.put(word, f64::from(self))
    }
    fn read(signal: &SignalSpec, word: u64) -> Result<Self, CanError> {
        Ok(signal.decode(word)? as f32)
    }
}

impl Field for bool {
    fn write(self, signal: &SignalSpec, word: u64) -> Result<u64, CanError> {
        signal.put(word, f64::from(u8::from(self)))
    }
    fn read(signal: &SignalSpec, word: u64) -> Result<Self, CanError> {
        Ok(signal.decode(word)? != 0.0)
    }
}

/// Counts and times saturate at their signal's maximum instead of failing.
macro_rules! saturating_field {
    ($($t:ty),+) => {$(
        impl Field for $t {
            fn write(self, signal: &SignalSpec, word: u64) -> Result<u64, CanError> {
                signal.put(word, f64::from(self).min(signal.max))
            }
            fn read(signal: &SignalSpec, word: u64) -> Result<Self, CanError> {
                Ok(signal.decode(word)? as $t)
            }
        }
    )+};
}
saturating_field!(u8, u16, u32);

impl Field for RuntimeState {
    fn write(self, signal: &SignalSpec, word: u64) -> Result<u64, CanError> {
        signal.put(word, f64::from(self as u8))
    }
    fn read(signal: &SignalSpec, word: u64) -> Result<Self, CanError> {
        let raw = signal.extract_raw(word);
        RuntimeState::from_raw(raw as u8).ok_or(CanError::InvalidEnum {
            signal: signal.name,
            raw: raw as u64,
        })
    }
}

/// Implements [`Message`] for a struct whose fields map one to one onto the
/// named data signals, listed in DBC order (the order values are checked in).
macro_rules! field_message {
    ($ty:ty, $spec:expr, { $($field:ident: $signal:expr),+ $(,)? }) => {
        impl Message for $ty {
            const SPEC: &'static MessageSpec = &$spec;
            fn write_signals(&self, word: u64) -> Result<u64, CanError> {
                let mut word = word;
                $(word = Field::write(self.$field, &$signal, word)?;)+
                Ok(word)
            }
            fn read_signals(word: u64) -> Result<Self, CanError> {
                Ok(Self { $($field: Field::read(&$signal, word)?,)+ })
            }
        }
    };
}

field_message!(Actuation, ACTUATION, {
    state: actuation::RUNTIME_STATE,
    steer: actuation::STEER,
    throttle: actuation::THROTTLE,
    brake: actuation::BRAKE,
});

field_message!(RuntimeStatus, RUNTIME_STATUS, {
    state: runtime_status::RUNTIME_STATE,
    fault_bits: runtime_status::FAULT_BITS,
    deadline_misses: runtime_status::DEADLINE_MISSES,
    log_degraded: runtime_status::LOG_DEGRADED,
    perception_age_ms: runtime_status::PERCEPTION_AGE,
    perception_latency_ms: runtime_status::PERCEPTION_LATENCY,
});

field_message!(VehicleSpeed, VEHICLE_SPEED, {
    speed_mps: vehicle_speed::SPEED,
    yaw_rate_radps: vehicle_speed::YAW_RATE,
});

field_message!(RouteTarget, ROUTE_TARGET, {
    x_m: route_target::TARGET_X,
    y_m: route_target::TARGET_Y,
});

field_message!(DriverHeartbeat, DRIVER_HEARTBEAT, {
    engage_request: driver_heartbeat::ENGAGE_REQUEST,
    brake_pedal_override: driver_heartbeat::BRAKE_PEDAL_OVERRIDE,
    steering_override: driver_heartbeat::STEERING_OVERRIDE,
    accelerator_override: driver_heartbeat::ACCELERATOR_OVERRIDE,
});

/// Finishes a payload word into a protected frame: sets the alive counter
/// (low nibble of byte 1) and the E2E CRC (byte 0).
pub fn seal(spec: &MessageSpec, word: u64, counter: u8) -> CanFrame {
    let word = spec
        .counter_signal()
        .insert_raw(word, i64::from(counter & 0x0F));
    let mut data = word.to_le_bytes();
    let len = usize::from(spec.dlc);
    data[len..].fill(0);
    data[0] = e2e_crc(spec.data_id, &data[..len]);
    CanFrame::sealed(spec.can_id(), spec.dlc, data)
}

/// Encodes a typed message with the given alive counter (0..=15, higher
/// bits ignored). Prefer [`crate::e2e::E2eSender`], which counts for you.
pub fn encode<M: Message>(msg: &M, counter: u8) -> Result<CanFrame, CanError> {
    let word = msg.write_signals(0)?;
    Ok(seal(M::SPEC, word, counter))
}

/// Checks identifier format, DLC and E2E CRC of a frame against `spec`,
/// without looking at the counter. Returns the payload word.
pub fn check_frame(spec: &'static MessageSpec, frame: &CanFrame) -> Result<u64, CanError> {
    match frame.id() {
        CanId::Standard(id) if id == spec.id => {}
        CanId::Extended(id) if id == u32::from(spec.id) => {
            return Err(CanError::IdFormatMismatch {
                message: spec.name,
                id: frame.id(),
            })
        }
        id => return Err(CanError::UnknownId { id }),
    }
    if frame.len() != spec.dlc {
        return Err(CanError::WrongDlc {
            message: spec.name,
            expected: spec.dlc,
            got: frame.len(),
        });
    }
    let len = usize::from(spec.dlc);
    let computed = e2e_crc(spec.data_id, &frame.data()[..len]);
    if computed != frame.data()[0] {
        return Err(CanError::CrcMismatch {
            message: spec.name,
            received: frame.data()[0],
            computed,
        });
    }
    let mut bytes = [0u8; 8];
    bytes[..len].copy_from_slice(&frame.data()[..len]);
    Ok(u64::from_le_bytes(bytes))
}

/// The alive counter of a payload word.
pub fn counter_of(spec: &MessageSpec, word: u64) -> u8 {
    spec.counter_signal().extract_raw(word) as u8
}

/// Checks and decodes a frame as message `M` (no counter check). Returns the
/// message and its alive counter.
pub fn decode<M: Message>(frame: &CanFrame) -> Result<(M, u8), CanError> {
    let word = check_frame(M::SPEC, frame)?;
    Ok((M::read_signals(word)?, counter_of(M::SPEC, word)))
}

/// Any contract message, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AnyMessage {
    /// `NEAT_DriverHeartbeat`.
    DriverHeartbeat(DriverHeartbeat),
    /// `NEAT_VehicleSpeed`.
    VehicleSpeed(VehicleSpeed),
    /// `NEAT_Actuation`.
    Actuation(Actuation),
    /// `NEAT_RouteTarget`.
    RouteTarget(RouteTarget),
    /// `NEAT_RuntimeStatus`.
    RuntimeStatus(RuntimeStatus),
    /// `NEAT_CameraStatus`.
    CameraStatus(CameraStatus),
    /// `NEAT_GnssStatus`.
    GnssStatus(GnssStatus),
}

/// Reads the data signals of a payload word as message `kind`: the one
/// identifier dispatch, exhaustive over the DBC's messages.
pub fn read_any(kind: MessageKind, word: u64) -> Result<AnyMessage, CanError> {
    Ok(match kind {
        MessageKind::DriverHeartbeat => {
            AnyMessage::DriverHeartbeat(DriverHeartbeat::read_signals(word)?)
        }
        MessageKind::VehicleSpeed => AnyMessage::VehicleSpeed(VehicleSpeed::read_signals(word)?),
        MessageKind::Actuation => AnyMessage::Actuation(Actuation::read_signals(word)?),
        MessageKind::RouteTarget => AnyMessage::RouteTarget(RouteTarget::read_signals(word)?),
        MessageKind::RuntimeStatus => AnyMessage::RuntimeStatus(RuntimeStatus::read_signals(word)?),
        MessageKind::CameraStatus => AnyMessage::CameraStatus(CameraStatus::read_signals(word)?),
        MessageKind::GnssStatus => AnyMessage::GnssStatus(GnssStatus::read_signals(word)?),
    })
}

/// Identifies and decodes any contract frame (no counter check). Returns the
/// message and its alive counter; an identifier outside the contract is
/// [`CanError::UnknownId`].
pub fn decode_any(frame: &CanFrame) -> Result<(AnyMessage, u8), CanError> {
    let spec = message_for_id(frame.id())?;
    let word = check_frame(spec, frame)?;
    Ok((read_any(spec.kind, word)?, counter_of(spec, word)))
}

/// Physical values of every signal of a message, in DBC order (generic view
/// for tools: index `i` belongs to `spec.signals[i]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalValues {
    /// The message.
    pub spec: &'static MessageSpec,
    /// Values; entries past `spec.signals.len()` are 0.
    pub values: [f64; MAX_SIGNALS],
}

impl SignalValues {
    /// All data signals zero (the counter and CRC are filled in on encode).
    pub fn zeroed(spec: &'static MessageSpec) -> Self {
        Self {
            spec,
            values: [0.0; MAX_SIGNALS],
        }
    }

    /// Iterates (signal, physical value) pairs.
    pub fn iter(&self) -> impl Iterator<Item = (&'static SignalSpec, f64)> + '_ {
        self.spec.signals.iter().zip(self.values)
    }

    /// Encodes the data signals generically (range-checked) and seals the
    /// frame with `counter` and the CRC.
    pub fn encode(&self, counter: u8) -> Result<CanFrame, CanError> {
        let mut word = 0u64;
        for (s, v) in self.iter() {
            if s.role == SignalRole::Data {
                if !s.values.is_empty() && !s.values.iter().any(|&(r, _)| r as f64 == v) {
                    return Err(CanError::InvalidEnum {
                        signal: s.name,
                        raw: v as u64,
                    });
                }
                word = s.insert_raw(word, s.to_raw(v)?);
            }
        }
        Ok(seal(self.spec, word, counter))
    }

    /// Checks (ID, DLC, CRC) and decodes any contract frame generically,
    /// including the CRC and counter values.
    pub fn decode(frame: &CanFrame) -> Result<Self, CanError> {
        let spec = message_for_id(frame.id())?;
        let word = check_frame(spec, frame)?;
        let mut out = Self::zeroed(spec);
        for (i, s) in spec.signals.iter().enumerate() {
            out.values[i] = match s.role {
                SignalRole::Data => s.decode(word)?,
                _ => s.physical(s.extract_raw(word)),
            };
        }
        Ok(out)
    }
}

#[cfg(test)]
#[path = "codec_tests.rs"]
mod tests;
