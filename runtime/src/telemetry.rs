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

/// A field type of a wire record: its little-endian size and bytes.
trait Wire: Sized {
    /// Encoded size in bytes.
    const SIZE: usize;
    /// Writes the value into `out` (exactly [`Wire::SIZE`] bytes).
    fn put(&self, out: &mut [u8]);
    /// Reads a value from `b` (exactly [`Wire::SIZE`] bytes).
    fn get(b: &[u8]) -> Self;
}

/// [`Wire`] for the number types, in their little-endian bytes.
macro_rules! wire_number {
    ($($ty:ty),*) => {$(
        impl Wire for $ty {
            const SIZE: usize = std::mem::size_of::<$ty>();
            fn put(&self, out: &mut [u8]) {
                out.copy_from_slice(&self.to_le_bytes());
            }
            fn get(b: &[u8]) -> Self {
                <$ty>::from_le_bytes(b.try_into().unwrap_or([0; std::mem::size_of::<$ty>()]))
            }
        }
    )*};
}
wire_number!(u64, u32, f32, u8);

impl Wire for bool {
    const SIZE: usize = 1;
    fn put(&self, out: &mut [u8]) {
        u8::from(*self).put(out);
    }
    fn get(b: &[u8]) -> Self {
        u8::get(b) != 0
    }
}

impl Wire for Faults {
    const SIZE: usize = u32::SIZE;
    fn put(&self, out: &mut [u8]) {
        self.0.put(out);
    }
    fn get(b: &[u8]) -> Self {
        Faults(u32::get(b))
    }
}

/// Declares a record struct whose wire form is its fields in declaration
/// order, each in its [`Wire`] bytes, with `SIZE`, `encode` and `decode`: the
/// layout is written once, in the struct.
macro_rules! wire_record {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $($(#[$field_meta:meta])* pub $field:ident: $ty:ty,)*
        }
    ) => {
        $(#[$meta])*
        pub struct $name {
            $($(#[$field_meta])* pub $field: $ty,)*
        }

        impl $name {
            /// Encoded size in bytes.
            pub const SIZE: usize = 0 $(+ <$ty as Wire>::SIZE)*;

            /// Little-endian encoding.
            pub fn encode(&self) -> [u8; Self::SIZE] {
                let mut b = [0u8; Self::SIZE];
                let mut o = 0;
                $(
                    Wire::put(&self.$field, &mut b[o..o + <$ty as Wire>::SIZE]);
                    o += <$ty as Wire>::SIZE;
                )*
                debug_assert_eq!(o, Self::SIZE);
                b
            }

            /// Decodes [`Self::encode`]'s bytes.
            pub fn decode(b: &[u8; Self::SIZE]) -> Self {
                let mut o = 0;
                $(
                    let $field = <$ty as Wire>::get(&b[o..o + <$ty as Wire>::SIZE]);
                    o += <$ty as Wire>::SIZE;
                )*
                debug_assert_eq!(o, Self::SIZE);
                Self { $($field),* }
            }
        }
    };
}

wire_record! {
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
}

impl TickRecord {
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
        State::from_raw(self.state)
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

/// Reads and decodes a telemetry file (see [`parse`]).
pub fn open_file(path: &std::path::Path) -> Result<TelemetryFile, TelemetryError> {
    framing::open_record_file(
        path,
        MAX_FILE_BYTES,
        |path, source| TelemetryError::Io { path, source },
        parse,
    )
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
    fn record_layout_is_the_file_format() {
        // NRTTEL02: ten u64, nine f32, the fault bits (u32), three bytes.
        assert_eq!(TickRecord::SIZE, 123);
        let r = TickRecord {
            tick: 0x0102_0304_0506_0708,
            overruns: 9,
            speed_mps: 1.5,
            desired_speed_mps: -2.0,
            faults: Faults(0xA0B0_C0D0),
            state: 4,
            red_light: true,
            limited: false,
            ..Default::default()
        };
        let b = r.encode();
        assert_eq!(b[0..8], 0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(b[72..80], 9u64.to_le_bytes());
        assert_eq!(b[80..84], 1.5f32.to_le_bytes());
        assert_eq!(b[112..116], (-2.0f32).to_le_bytes());
        assert_eq!(b[116..120], 0xA0B0_C0D0u32.to_le_bytes());
        assert_eq!(b[120..123], [4, 1, 0]);
        assert_eq!(TickRecord::decode(&b), r);
    }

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
