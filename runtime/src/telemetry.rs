//! Per-tick telemetry: one fixed-size binary record per control tick (stage
//! timestamps, latencies, inputs, outputs, state, faults), pushed by the
//! control task into an SPSC ring and written to a file by the lowest-priority
//! task. The file is `MAGIC` followed by [`crate::framing`] frames: a
//! [`RunHeader`] and then one frame per record of [`TickRecord::SIZE`]
//! little-endian bytes; `neat-rt report` and `neat-rt log export` read it.

use crate::faults::Faults;
use crate::framing::{self, Damage, RunHeader, TYPE_RUN_HEADER};
use crate::supervisor::State;

/// File magic of a telemetry file (8 bytes, includes the format version).
pub const MAGIC: &[u8; 8] = b"NRTTEL02";
/// Record type of a [`TickRecord`] frame.
pub const TYPE_TICK: u8 = 2;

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
    /// Not a telemetry file, or a format version this build does not read.
    #[error("telemetry {path}: {source}")]
    BadMagic {
        /// File.
        path: String,
        /// What the magic says.
        source: framing::MagicError,
    },
}

/// Largest telemetry file read (bytes); the recorder rotates far below it.
pub const MAX_FILE_BYTES: u64 = 1 << 32;

/// One decoded telemetry file.
#[derive(Debug, Clone, Default)]
pub struct TelemetryFile {
    /// The first run header found (`None` if it was damaged).
    pub header: Option<RunHeader>,
    /// Every record that passed its checksum, in file order.
    pub records: Vec<TickRecord>,
    /// Regions skipped (corruption, a cut at the end).
    pub damage: Vec<Damage>,
}

fn max_len(t: u8) -> Option<usize> {
    match t {
        TYPE_RUN_HEADER => Some(RunHeader::SIZE),
        TYPE_TICK => Some(TickRecord::SIZE),
        _ => None,
    }
}

/// The magic and run header that open a telemetry file.
pub fn file_preamble(header: &RunHeader, out: &mut Vec<u8>) {
    out.extend_from_slice(MAGIC);
    framing::push_frame(out, TYPE_RUN_HEADER, &header.encode());
}

/// Appends one record frame.
pub fn push_record(out: &mut Vec<u8>, r: &TickRecord) {
    framing::push_frame(out, TYPE_TICK, &r.encode());
}

/// Reads a file's bytes, refusing one over `limit` bytes before allocating.
pub(crate) fn read_bounded(path: &std::path::Path, limit: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    if len > limit {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{len} bytes is more than the {limit}-byte limit"),
        ));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    f.take(limit).read_to_end(&mut bytes)?;
    Ok(bytes)
}

/// Reads and decodes a telemetry file (see [`parse`]).
pub fn open_file(path: &std::path::Path) -> Result<TelemetryFile, TelemetryError> {
    let p = path.display().to_string();
    let bytes = read_bounded(path, MAX_FILE_BYTES).map_err(|source| TelemetryError::Io {
        path: p.clone(),
        source,
    })?;
    parse(&bytes, &p)
}

/// Reads a telemetry file's good records (damage skipped; see [`open_file`]
/// for what was skipped).
pub fn read_file(path: &std::path::Path) -> Result<Vec<TickRecord>, TelemetryError> {
    Ok(open_file(path)?.records)
}

/// Decodes telemetry bytes (`origin` names them in errors): every frame
/// that passes its checksum, the damaged regions listed. Fails only when the
/// bytes are not a telemetry file of this format.
pub fn parse(bytes: &[u8], origin: &str) -> Result<TelemetryFile, TelemetryError> {
    let scan = framing::read(bytes, MAGIC, "telemetry", &max_len).map_err(|source| {
        TelemetryError::BadMagic {
            path: origin.to_string(),
            source,
        }
    })?;
    let mut out = TelemetryFile {
        records: Vec::with_capacity(scan.frames.len()),
        damage: scan.damage,
        ..Default::default()
    };
    for f in scan.frames {
        match f.record_type {
            TYPE_TICK => {
                if let Ok(arr) = <&[u8; TickRecord::SIZE]>::try_from(f.payload) {
                    out.records.push(TickRecord::decode(arr));
                }
            }
            _ => {
                if out.header.is_none() {
                    out.header = RunHeader::decode(f.payload);
                }
            }
        }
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
        let h = RunHeader {
            segment: 1,
            ..Default::default()
        };
        let mut buf = Vec::new();
        file_preamble(&h, &mut buf);
        push_record(&mut buf, &r);
        push_record(&mut buf, &r);
        let f = parse(&buf, "t").unwrap();
        assert_eq!((f.records.len(), f.header, f.damage.len()), (2, Some(h), 0));
        let f = parse(&buf[..buf.len() - 1], "t").unwrap();
        assert_eq!(f.records.len(), 1);
        assert_eq!(f.damage[0].kind, framing::DamageKind::Cut);
        assert!(matches!(
            parse(b"nope", "t"),
            Err(TelemetryError::BadMagic { .. })
        ));
        let e = parse(b"NRTTEL01rest", "t").unwrap_err().to_string();
        assert!(e.contains("format version 01"), "{e}");
    }
}
