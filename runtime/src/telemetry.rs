//! Per-tick telemetry: one fixed-size binary record per control tick (stage
//! timestamps, latencies, inputs, outputs, state, faults), pushed by the
//! control task into an SPSC ring and written to a file by the lowest-priority
//! task. The file is `MAGIC` followed by records of [`TickRecord::SIZE`]
//! little-endian bytes; `neat-rt report` reads it.

use crate::faults::Faults;
use crate::supervisor::State;
use std::io::{Read, Write};

/// File magic of a telemetry file (8 bytes, includes the format version).
pub const MAGIC: &[u8; 8] = b"NRTTEL01";

/// One control tick. `Copy`, fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickRecord {
    /// Tick index.
    pub tick: u64,
    /// Scheduled deadline (tick release time), monotonic ns.
    pub deadline_ns: u64,
    /// Actual wake-up, monotonic ns.
    pub woke_ns: u64,
    /// Inputs drained and supervised, ns.
    pub inputs_done_ns: u64,
    /// Controller finished, ns.
    pub control_done_ns: u64,
    /// Frames handed to the transmit queue, ns.
    pub tx_done_ns: u64,
    /// Age of the perception result used (now - capture), ns; 0 if none.
    pub perception_age_ns: u64,
    /// Capture-to-result latency of that result, ns.
    pub perception_latency_ns: u64,
    /// Sequence number of the perception result used.
    pub perception_seq: u64,
    /// Overruns since start.
    pub overruns: u64,
    /// Vehicle speed used, m/s.
    pub speed_mps: f32,
    /// Yaw rate used, rad/s.
    pub yaw_rate_rps: f32,
    /// Controller's steer (before the supervisor), NaN if it did not run.
    pub ctrl_steer: f32,
    /// Controller's throttle.
    pub ctrl_throttle: f32,
    /// Controller's brake.
    pub ctrl_brake: f32,
    /// Steer sent.
    pub steer: f32,
    /// Throttle sent.
    pub throttle: f32,
    /// Brake sent.
    pub brake: f32,
    /// Desired speed of the control law, m/s (NaN if it did not run).
    pub desired_speed_mps: f32,
    /// Active faults.
    pub faults: Faults,
    /// State after the tick.
    pub state: u8,
    /// Red light in the perception result used.
    pub red_light: bool,
    /// A limit changed the controller's command.
    pub limited: bool,
}

impl TickRecord {
    /// Encoded size in bytes.
    pub const SIZE: usize = 10 * 8 + 9 * 4 + 4 + 3;

    /// Wake-up latency, ns.
    pub fn wake_latency_ns(&self) -> u64 {
        self.woke_ns.saturating_sub(self.deadline_ns)
    }

    /// Wake-up to frames queued, ns.
    pub fn compute_ns(&self) -> u64 {
        self.tx_done_ns.saturating_sub(self.woke_ns)
    }

    /// State after the tick.
    pub fn state(&self) -> Option<State> {
        State::from_u8(self.state)
    }

    /// Little-endian encoding.
    pub fn encode(&self) -> [u8; Self::SIZE] {
        let mut b = [0u8; Self::SIZE];
        let mut o = 0;
        for v in [
            self.tick,
            self.deadline_ns,
            self.woke_ns,
            self.inputs_done_ns,
            self.control_done_ns,
            self.tx_done_ns,
            self.perception_age_ns,
            self.perception_latency_ns,
            self.perception_seq,
            self.overruns,
        ] {
            b[o..o + 8].copy_from_slice(&v.to_le_bytes());
            o += 8;
        }
        for v in [
            self.speed_mps,
            self.yaw_rate_rps,
            self.ctrl_steer,
            self.ctrl_throttle,
            self.ctrl_brake,
            self.steer,
            self.throttle,
            self.brake,
            self.desired_speed_mps,
        ] {
            b[o..o + 4].copy_from_slice(&v.to_le_bytes());
            o += 4;
        }
        b[o..o + 4].copy_from_slice(&self.faults.0.to_le_bytes());
        o += 4;
        b[o] = self.state;
        b[o + 1] = self.red_light as u8;
        b[o + 2] = self.limited as u8;
        b
    }

    /// Decodes [`Self::encode`]'s bytes.
    pub fn decode(b: &[u8; Self::SIZE]) -> Self {
        let u = |i: usize| u64::from_le_bytes(b[i * 8..i * 8 + 8].try_into().unwrap_or([0; 8]));
        let f = |i: usize| {
            let o = 80 + i * 4;
            f32::from_le_bytes(b[o..o + 4].try_into().unwrap_or([0; 4]))
        };
        let o = 80 + 36;
        Self {
            tick: u(0),
            deadline_ns: u(1),
            woke_ns: u(2),
            inputs_done_ns: u(3),
            control_done_ns: u(4),
            tx_done_ns: u(5),
            perception_age_ns: u(6),
            perception_latency_ns: u(7),
            perception_seq: u(8),
            overruns: u(9),
            speed_mps: f(0),
            yaw_rate_rps: f(1),
            ctrl_steer: f(2),
            ctrl_throttle: f(3),
            ctrl_brake: f(4),
            steer: f(5),
            throttle: f(6),
            brake: f(7),
            desired_speed_mps: f(8),
            faults: Faults(u32::from_le_bytes(b[o..o + 4].try_into().unwrap_or([0; 4]))),
            state: b[o + 4],
            red_light: b[o + 5] != 0,
            limited: b[o + 6] != 0,
        }
    }
}

/// Errors reading a telemetry file.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    /// I/O failure.
    #[error("telemetry {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not a telemetry file.
    #[error("telemetry {path}: not a neat-rt telemetry file (bad magic)")]
    BadMagic {
        /// File.
        path: String,
    },
    /// The file ends inside a record.
    #[error("telemetry {path}: truncated record at byte {offset}")]
    Truncated {
        /// File.
        path: String,
        /// Offset of the partial record.
        offset: usize,
    },
}

/// Writes the file header.
pub fn write_header(w: &mut impl Write) -> std::io::Result<()> {
    w.write_all(MAGIC)
}

/// Appends one record.
pub fn write_record(w: &mut impl Write, r: &TickRecord) -> std::io::Result<()> {
    w.write_all(&r.encode())
}

/// Reads a whole telemetry file.
pub fn read_file(path: &std::path::Path) -> Result<Vec<TickRecord>, TelemetryError> {
    let p = path.display().to_string();
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| TelemetryError::Io {
            path: p.clone(),
            source,
        })?;
    parse(&bytes, &p)
}

/// Parses telemetry bytes (`origin` names them in errors).
pub fn parse(bytes: &[u8], origin: &str) -> Result<Vec<TickRecord>, TelemetryError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(TelemetryError::BadMagic {
            path: origin.to_string(),
        });
    }
    let body = &bytes[MAGIC.len()..];
    let mut out = Vec::with_capacity(body.len() / TickRecord::SIZE);
    for (i, chunk) in body.chunks(TickRecord::SIZE).enumerate() {
        let Ok(arr) = <&[u8; TickRecord::SIZE]>::try_from(chunk) else {
            return Err(TelemetryError::Truncated {
                path: origin.to_string(),
                offset: MAGIC.len() + i * TickRecord::SIZE,
            });
        };
        out.push(TickRecord::decode(arr));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_roundtrip_and_file_parse() {
        let r = TickRecord {
            tick: 7,
            deadline_ns: 100,
            woke_ns: 150,
            tx_done_ns: 400,
            speed_mps: 3.5,
            ctrl_steer: f32::NAN,
            steer: -0.25,
            brake: 0.6,
            faults: Faults::OVERRUN,
            state: State::SafeStop as u8,
            red_light: true,
            ..Default::default()
        };
        let d = TickRecord::decode(&r.encode());
        assert!(d.ctrl_steer.is_nan());
        assert_eq!(
            TickRecord {
                ctrl_steer: 0.0,
                ..d
            },
            TickRecord {
                ctrl_steer: 0.0,
                ..r
            }
        );
        assert_eq!(d.wake_latency_ns(), 50);
        assert_eq!(d.state(), Some(State::SafeStop));
        let mut buf = Vec::new();
        write_header(&mut buf).unwrap();
        write_record(&mut buf, &r).unwrap();
        write_record(&mut buf, &r).unwrap();
        assert_eq!(parse(&buf, "t").unwrap().len(), 2);
        assert!(matches!(
            parse(&buf[..buf.len() - 1], "t"),
            Err(TelemetryError::Truncated { .. })
        ));
        assert!(matches!(
            parse(b"nope", "t"),
            Err(TelemetryError::BadMagic { .. })
        ));
    }
}
