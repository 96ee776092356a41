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
    message_for_id, MessageSpec, SignalRole, ACTUATION, DRIVER_HEARTBEAT, GNSS_STATUS,
    ROUTE_TARGET, RUNTIME_STATUS, VEHICLE_SPEED,
};
use crate::CanError;

pub use crate::gnss_status::GnssStatus;

/// Most signals any contract message has (for fixed-size value arrays).
pub const MAX_SIGNALS: usize = 24;

/// State of the NEAT runtime, as sent in actuation and status frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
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
    /// Latched fault; the vehicle must not follow commands.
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

/// `NEAT_Actuation`: the command of one control tick.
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

/// `NEAT_RuntimeStatus`: runtime health at 10 Hz.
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

#[inline]
pub(crate) fn put(
    spec: &'static MessageSpec,
    idx: usize,
    word: u64,
    value: f64,
) -> Result<u64, CanError> {
    let s = &spec.signals[idx];
    Ok(s.insert_raw(word, s.to_raw(value)?))
}

#[inline]
pub(crate) fn get(spec: &'static MessageSpec, idx: usize, word: u64) -> Result<f64, CanError> {
    spec.signals[idx].decode(word)
}

#[inline]
fn get_state(spec: &'static MessageSpec, idx: usize, word: u64) -> Result<RuntimeState, CanError> {
    let s = &spec.signals[idx];
    let raw = s.extract_raw(word);
    RuntimeState::from_raw(raw as u8).ok_or(CanError::InvalidEnum {
        signal: s.name,
        raw: raw as u64,
    })
}

#[inline]
fn saturate(v: u32, max: u32) -> f64 {
    f64::from(v.min(max))
}

impl Message for Actuation {
    const SPEC: &'static MessageSpec = &ACTUATION;
    fn write_signals(&self, w: u64) -> Result<u64, CanError> {
        let w = put(Self::SPEC, 2, w, self.state as u8 as f64)?;
        let w = put(Self::SPEC, 3, w, f64::from(self.steer))?;
        let w = put(Self::SPEC, 4, w, f64::from(self.throttle))?;
        put(Self::SPEC, 5, w, f64::from(self.brake))
    }
    fn read_signals(w: u64) -> Result<Self, CanError> {
        Ok(Self {
            state: get_state(Self::SPEC, 2, w)?,
            steer: get(Self::SPEC, 3, w)? as f32,
            throttle: get(Self::SPEC, 4, w)? as f32,
            brake: get(Self::SPEC, 5, w)? as f32,
        })
    }
}

impl Message for RuntimeStatus {
    const SPEC: &'static MessageSpec = &RUNTIME_STATUS;
    /// Counters and times saturate at their field maximum instead of failing.
    fn write_signals(&self, w: u64) -> Result<u64, CanError> {
        let w = put(Self::SPEC, 2, w, self.state as u8 as f64)?;
        let w = put(Self::SPEC, 3, w, f64::from(self.fault_bits))?;
        let w = put(Self::SPEC, 4, w, saturate(self.deadline_misses, 2047))?;
        let w = put(Self::SPEC, 5, w, f64::from(u8::from(self.log_degraded)))?;
        let w = put(Self::SPEC, 6, w, saturate(self.perception_age_ms, 1023))?;
        put(Self::SPEC, 7, w, saturate(self.perception_latency_ms, 1023))
    }
    fn read_signals(w: u64) -> Result<Self, CanError> {
        Ok(Self {
            state: get_state(Self::SPEC, 2, w)?,
            fault_bits: get(Self::SPEC, 3, w)? as u16,
            deadline_misses: get(Self::SPEC, 4, w)? as u32,
            log_degraded: get(Self::SPEC, 5, w)? != 0.0,
            perception_age_ms: get(Self::SPEC, 6, w)? as u32,
            perception_latency_ms: get(Self::SPEC, 7, w)? as u32,
        })
    }
}

impl Message for VehicleSpeed {
    const SPEC: &'static MessageSpec = &VEHICLE_SPEED;
    fn write_signals(&self, w: u64) -> Result<u64, CanError> {
        let w = put(Self::SPEC, 2, w, f64::from(self.speed_mps))?;
        put(Self::SPEC, 3, w, f64::from(self.yaw_rate_radps))
    }
    fn read_signals(w: u64) -> Result<Self, CanError> {
        Ok(Self {
            speed_mps: get(Self::SPEC, 2, w)? as f32,
            yaw_rate_radps: get(Self::SPEC, 3, w)? as f32,
        })
    }
}

impl Message for RouteTarget {
    const SPEC: &'static MessageSpec = &ROUTE_TARGET;
    fn write_signals(&self, w: u64) -> Result<u64, CanError> {
        let w = put(Self::SPEC, 2, w, f64::from(self.x_m))?;
        put(Self::SPEC, 3, w, f64::from(self.y_m))
    }
    fn read_signals(w: u64) -> Result<Self, CanError> {
        Ok(Self {
            x_m: get(Self::SPEC, 2, w)? as f32,
            y_m: get(Self::SPEC, 3, w)? as f32,
        })
    }
}

impl Message for DriverHeartbeat {
    const SPEC: &'static MessageSpec = &DRIVER_HEARTBEAT;
    fn write_signals(&self, w: u64) -> Result<u64, CanError> {
        let w = put(Self::SPEC, 2, w, f64::from(u8::from(self.engage_request)))?;
        let w = put(
            Self::SPEC,
            3,
            w,
            f64::from(u8::from(self.brake_pedal_override)),
        )?;
        let w = put(
            Self::SPEC,
            4,
            w,
            f64::from(u8::from(self.steering_override)),
        )?;
        put(
            Self::SPEC,
            5,
            w,
            f64::from(u8::from(self.accelerator_override)),
        )
    }
    fn read_signals(w: u64) -> Result<Self, CanError> {
        Ok(Self {
            engage_request: get(Self::SPEC, 2, w)? != 0.0,
            brake_pedal_override: get(Self::SPEC, 3, w)? != 0.0,
            steering_override: get(Self::SPEC, 4, w)? != 0.0,
            accelerator_override: get(Self::SPEC, 5, w)? != 0.0,
        })
    }
}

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
    CameraStatus(crate::camera_status::CameraStatus),
    /// `NEAT_GnssStatus`.
    GnssStatus(GnssStatus),
}

/// Identifies and decodes any contract frame (no counter check). Returns the
/// message and its alive counter.
pub fn decode_any(frame: &CanFrame) -> Result<(AnyMessage, u8), CanError> {
    let spec = message_for_id(frame.id())?;
    let word = check_frame(spec, frame)?;
    let c = counter_of(spec, word);
    let m = match spec.id {
        0x0A0 => AnyMessage::DriverHeartbeat(DriverHeartbeat::read_signals(word)?),
        0x0B0 => AnyMessage::VehicleSpeed(VehicleSpeed::read_signals(word)?),
        0x120 => AnyMessage::Actuation(Actuation::read_signals(word)?),
        0x200 => AnyMessage::RouteTarget(RouteTarget::read_signals(word)?),
        0x320 => AnyMessage::CameraStatus(crate::camera_status::CameraStatus::read_signals(word)?),
        id if id == GNSS_STATUS.id => AnyMessage::GnssStatus(GnssStatus::read_signals(word)?),
        _ => AnyMessage::RuntimeStatus(RuntimeStatus::read_signals(word)?),
    };
    Ok((m, c))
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
    pub fn iter(&self) -> impl Iterator<Item = (&'static crate::spec::SignalSpec, f64)> + '_ {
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
