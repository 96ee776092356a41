//! defmt-like logging for the real-time path.
//!
//! An event is a callsite id plus up to [`MAX_ARGS`] binary field values and a
//! timestamp. The real-time side pushes it into a lock-free SPSC ring
//! ([`RtLogger::log`]): no formatting, no allocation, no blocking; when the
//! ring is full the event is dropped and counted. The lowest-priority task
//! drains the ring into a file ([`LogDrain`]); formatting happens only when
//! the file is decoded (`neat-rt log decode FILE`, [`decode`]).
//!
//! The file is `MAGIC` followed by [`crate::framing`] frames: a
//! [`RunHeader`], the callsite table ([`CALLSITES`], as text) and one frame
//! per event, so a file decodes without the binary that wrote it and a cut
//! or damaged file keeps every good event. (Hand-written because
//! `defmt` targets `no_std` firmware with a linker-section table, not a hosted
//! Linux process writing to a file.)

use crate::cell::Spsc;
use crate::framing::{self, Damage, RunHeader, TYPE_RUN_HEADER};
use std::sync::atomic::{AtomicU64, Ordering};

/// Most field values per event.
pub const MAX_ARGS: usize = 4;
/// Ring capacity of one logger (events; one slot stays free).
pub const RING_SLOTS: usize = 1024;
/// File magic (includes the format version).
pub const MAGIC: &[u8; 8] = b"NRTLOG02";
/// Record type of the callsite table frame.
pub const TYPE_CALLSITES: u8 = 3;
/// Record type of an event frame.
pub const TYPE_EVENT: u8 = 4;
/// Largest callsite table a reader accepts, bytes.
pub const MAX_TABLE_BYTES: usize = 16 * 1024;
/// Largest event payload, bytes (12 + 8 per field).
pub const MAX_EVENT_BYTES: usize = 12 + 8 * MAX_ARGS;
/// Largest log file read, bytes.
pub const MAX_FILE_BYTES: u64 = 1 << 32;

/// How a field's 64 raw bits are shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Unsigned integer.
    U,
    /// Signed integer (two's complement).
    I,
    /// `f32` bits in the low half.
    F,
    /// A [`crate::Faults`] bit set.
    Faults,
    /// A [`crate::State`].
    State,
}

impl Kind {
    fn code(self) -> char {
        match self {
            Kind::U => 'u',
            Kind::I => 'i',
            Kind::F => 'f',
            Kind::Faults => 'F',
            Kind::State => 'S',
        }
    }
    fn from_code(c: char) -> Option<Kind> {
        Some(match c {
            'u' => Kind::U,
            'i' => Kind::I,
            'f' => Kind::F,
            'F' => Kind::Faults,
            'S' => Kind::State,
            _ => return None,
        })
    }
}

/// Severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Informational.
    Info,
    /// Something degraded.
    Warn,
    /// A fault.
    Error,
}

/// A static logging callsite.
#[derive(Debug, Clone, Copy)]
pub struct Callsite {
    /// Severity.
    pub level: Level,
    /// Message text (shown by the decoder only).
    pub message: &'static str,
    /// Field names and kinds.
    pub fields: &'static [(&'static str, Kind)],
}

/// Defines the callsites in one list: each row's id (its place in the list)
/// in [`id`], its level, message and fields in [`CALLSITES`].
macro_rules! callsites {
    ($( $(#[$doc:meta])* $id:ident = $level:ident $message:literal ($($field:ident: $kind:ident),*); )*) => {
        /// The place of each callsite in the list.
        #[allow(non_camel_case_types, clippy::upper_case_acronyms)]
        #[repr(u16)]
        enum Place {
            $($id),*
        }

        /// Callsite ids (index into [`CALLSITES`]).
        pub mod id {
            $( $(#[$doc])* pub const $id: u16 = super::Place::$id as u16; )*
        }

        /// The callsite table; index = id.
        pub static CALLSITES: &[Callsite] = &[$(Callsite {
            level: Level::$level,
            message: $message,
            fields: &[$((stringify!($field), Kind::$kind)),*],
        }),*];
    };
}

callsites! {
    /// Runtime started.
    START = Info "runtime started" (period_ns: U, fifo: U, mlocked: U);
    /// State transition.
    STATE = Info "state change" (from: State, to: State, faults: Faults);
    /// Fault set changed.
    FAULTS = Warn "faults changed" (faults: Faults, previous: Faults);
    /// Deadline overrun.
    OVERRUN = Warn "deadline overrun" (tick: U, late_ns: U, consecutive: U);
    /// Stale perception result.
    PERCEPTION_STALE = Warn "perception stale" (age_ns: U, seq: U);
    /// Non-finite model output.
    PERCEPTION_NAN = Error "perception output not finite" (seq: U);
    /// Controller error.
    CONTROL_ERROR = Error "controller refused input" (tick: U);
    /// Transmit failure.
    TX_ERROR = Error "transmit failed" (tick: U, can_id: U);
    /// Events lost because a ring was full (written by the drainer).
    DROPPED = Warn "log events dropped (ring full)" (ring: U, dropped_total: U);
    /// Perception frame finished (perception thread).
    PERCEPTION_DONE = Info "perception frame" (seq: U, latency_ns: U, red_light: U);
    /// Shutdown requested.
    SHUTDOWN = Warn "shutdown requested" (tick: U);
    /// Finite waypoints beyond the plausible range.
    PERCEPTION_IMPLAUSIBLE = Warn "implausible waypoints" (seq: U, farthest_cm: U);
    /// A task failed: task (`neat_runtime::Task` as u8), how (2 panicked,
    /// 3 exited, 4 watchdog).
    TASK_FAILED = Error "task failed" (task: U, how: U);
    /// Perception frames failed (logged at most once per second).
    PERCEPTION_FAILED = Error "perception frames failed" (seq: U, since_last_report: U, total: U);
    /// The perception source is exhausted; the perception task ends.
    PERCEPTION_ENDED = Warn "perception source exhausted" (results: U, failures: U);
    /// GNSS route fault set changed (no fix, stale fix, off route).
    GNSS_FAULT = Warn "gnss route fault" (no_fix: U, stale: U, off_route: U, fix_age_ms: U);
}

/// One binary event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Event {
    /// Monotonic timestamp, ns.
    pub ts_ns: u64,
    /// Callsite id.
    pub callsite: u16,
    /// Number of valid args.
    pub n: u8,
    /// Raw field values.
    pub args: [u64; MAX_ARGS],
}

/// The ring between one real-time producer and the drainer.
pub type LogRing = Spsc<Event, RING_SLOTS>;

/// Raw bits of an `f32` field.
pub fn f(v: f32) -> u64 {
    u64::from(v.to_bits())
}

/// Real-time producer half: pushes events, counts drops.
pub struct RtLogger<'a> {
    tx: Option<heapless::spsc::Producer<'a, Event, RING_SLOTS>>,
    dropped: &'a AtomicU64,
}

impl<'a> RtLogger<'a> {
    /// A logger writing into `tx`, counting drops in `dropped`.
    pub fn new(
        tx: heapless::spsc::Producer<'a, Event, RING_SLOTS>,
        dropped: &'a AtomicU64,
    ) -> Self {
        Self {
            tx: Some(tx),
            dropped,
        }
    }

    /// A logger that discards everything (counts nothing).
    pub fn disabled(dropped: &'a AtomicU64) -> Self {
        Self { tx: None, dropped }
    }

    /// Logs one event: copies at most [`MAX_ARGS`] values, never blocks,
    /// never allocates; a full ring drops the event and counts it.
    #[inline]
    pub fn log(&mut self, ts_ns: u64, callsite: u16, args: &[u64]) {
        let Some(tx) = self.tx.as_mut() else { return };
        let mut e = Event {
            ts_ns,
            callsite,
            n: args.len().min(MAX_ARGS) as u8,
            args: [0; MAX_ARGS],
        };
        e.args[..e.n as usize].copy_from_slice(&args[..e.n as usize]);
        if tx.enqueue(e).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Appends one event frame (payload 12 + 8 n bytes).
pub fn push_event(out: &mut Vec<u8>, e: &Event) {
    let mut b = [0u8; MAX_EVENT_BYTES];
    b[..8].copy_from_slice(&e.ts_ns.to_le_bytes());
    b[8..10].copy_from_slice(&e.callsite.to_le_bytes());
    b[10] = e.n.min(MAX_ARGS as u8);
    let n = b[10] as usize;
    for i in 0..n {
        b[12 + 8 * i..20 + 8 * i].copy_from_slice(&e.args[i].to_le_bytes());
    }
    framing::push_frame(out, TYPE_EVENT, &b[..12 + 8 * n]);
}

/// The magic, run header and callsite table that open a log file.
pub fn file_preamble(header: &RunHeader, out: &mut Vec<u8>) {
    out.extend_from_slice(MAGIC);
    framing::push_frame(out, TYPE_RUN_HEADER, &header.encode());
    framing::push_frame(out, TYPE_CALLSITES, callsite_table_text().as_bytes());
}

/// Moves events from rings into file bytes and reports ring drops
/// (lowest-priority task; may allocate).
pub struct LogDrain {
    reported_drops: Vec<u64>,
}

impl LogDrain {
    /// A drain for `rings` rings.
    pub fn new(rings: usize) -> Self {
        Self {
            reported_drops: vec![0; rings],
        }
    }

    /// Appends every pending event of ring `ring` to `out`, and a
    /// [`id::DROPPED`] event when the ring's drop count grew; returns the
    /// number of events appended.
    pub fn drain(
        &mut self,
        ring: usize,
        rx: &mut heapless::spsc::Consumer<'_, Event, RING_SLOTS>,
        dropped: &AtomicU64,
        now_ns: u64,
        out: &mut Vec<u8>,
    ) -> usize {
        let mut n = 0;
        while let Some(e) = rx.dequeue() {
            push_event(out, &e);
            n += 1;
        }
        let d = dropped.load(Ordering::Relaxed);
        if let Some(seen) = self.reported_drops.get_mut(ring) {
            if d != *seen {
                *seen = d;
                let e = Event {
                    ts_ns: now_ns,
                    callsite: id::DROPPED,
                    n: 2,
                    args: [ring as u64, d, 0, 0],
                };
                push_event(out, &e);
                n += 1;
            }
        }
        n
    }
}

fn level_code(l: Level) -> char {
    match l {
        Level::Info => 'I',
        Level::Warn => 'W',
        Level::Error => 'E',
    }
}

/// The callsite table as text: one line per id, `L<TAB>message<TAB>name:k,...`.
pub fn callsite_table_text() -> String {
    let mut s = String::new();
    for c in CALLSITES {
        s.push(level_code(c.level));
        s.push('\t');
        s.push_str(c.message);
        s.push('\t');
        for (i, (name, k)) in c.fields.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            s.push_str(name);
            s.push(':');
            s.push(k.code());
        }
        s.push('\n');
    }
    s
}

/// Errors decoding a log file.
#[derive(Debug, thiserror::Error)]
pub enum LogDecodeError {
    /// I/O failure.
    #[error("log {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not a log file, or a format version this build does not read.
    #[error("log {path}: {source}")]
    Magic {
        /// File.
        path: String,
        /// What the magic says.
        source: framing::MagicError,
    },
    /// The callsite table passed its checksum but cannot be parsed.
    #[error("log {path}: {reason}")]
    Header {
        /// File.
        path: String,
        /// What is wrong.
        reason: &'static str,
    },
}

/// A decoded callsite from a file header.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedCallsite {
    /// 'I', 'W' or 'E'.
    pub level: char,
    /// Message.
    pub message: String,
    /// Field names and kinds.
    pub fields: Vec<(String, Kind)>,
}

/// A decoded, formatted event.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedEvent {
    /// The raw event.
    pub event: Event,
    /// Text line: `ts level message field=value ...`.
    pub text: String,
}

/// One decoded log file.
#[derive(Debug, Clone, Default)]
pub struct DecodedLog {
    /// The first run header found (`None` if it was damaged).
    pub header: Option<RunHeader>,
    /// The callsite table used (the file's, or this build's when the
    /// file's was damaged).
    pub callsites: Vec<DecodedCallsite>,
    /// Every event that passed its checksum, in file order.
    pub events: Vec<DecodedEvent>,
    /// Regions skipped (corruption, a cut at the end).
    pub damage: Vec<Damage>,
}

fn show(kind: Kind, raw: u64) -> String {
    match kind {
        Kind::U => raw.to_string(),
        Kind::I => (raw as i64).to_string(),
        Kind::F => f32::from_bits(raw as u32).to_string(),
        Kind::Faults => crate::Faults(raw as u32).to_string(),
        Kind::State => crate::State::from_raw(raw as u8)
            .map(|s| s.name().to_string())
            .unwrap_or_else(|| format!("state?{raw}")),
    }
}

/// Reads and decodes a log file (see [`decode`]).
pub fn open_file(path: &std::path::Path) -> Result<DecodedLog, LogDecodeError> {
    framing::open_record_file(
        path,
        MAX_FILE_BYTES,
        |path, source| LogDecodeError::Io { path, source },
        decode,
    )
}

/// Decodes a log file's good events (damage skipped; see [`open_file`] for
/// what was skipped).
pub fn decode_file(path: &std::path::Path) -> Result<Vec<DecodedEvent>, LogDecodeError> {
    Ok(open_file(path)?.events)
}

fn parse_table(table: &str) -> Result<Vec<DecodedCallsite>, &'static str> {
    let mut sites = Vec::new();
    for line in table.lines() {
        let mut parts = line.split('\t');
        let level = parts.next().and_then(|l| l.chars().next()).unwrap_or('?');
        let message = parts.next().unwrap_or("").to_string();
        let mut fields = Vec::new();
        for fd in parts
            .next()
            .unwrap_or("")
            .split(',')
            .filter(|s| !s.is_empty())
        {
            let (name, k) = fd.rsplit_once(':').ok_or("bad field in callsite table")?;
            let kind = k
                .chars()
                .next()
                .and_then(Kind::from_code)
                .ok_or("unknown field kind in callsite table")?;
            fields.push((name.to_string(), kind));
        }
        sites.push(DecodedCallsite {
            level,
            message,
            fields,
        });
    }
    Ok(sites)
}

fn max_len(t: u8) -> Option<usize> {
    match t {
        TYPE_RUN_HEADER => Some(RunHeader::SIZE),
        TYPE_CALLSITES => Some(MAX_TABLE_BYTES),
        TYPE_EVENT => Some(MAX_EVENT_BYTES),
        _ => None,
    }
}

/// Decodes one event payload (`None` if its length and field count disagree).
fn event_of(p: &[u8]) -> Option<Event> {
    let head = p.get(..12)?;
    let n = usize::from(head[10]);
    if n > MAX_ARGS || p.len() != 12 + 8 * n {
        return None;
    }
    let mut ts = [0u8; 8];
    ts.copy_from_slice(&head[..8]);
    let mut args = [0u64; MAX_ARGS];
    for (i, a) in args.iter_mut().enumerate().take(n) {
        let mut v = [0u8; 8];
        v.copy_from_slice(&p[12 + 8 * i..20 + 8 * i]);
        *a = u64::from_le_bytes(v);
    }
    Some(Event {
        ts_ns: u64::from_le_bytes(ts),
        callsite: u16::from_le_bytes([head[8], head[9]]),
        n: n as u8,
        args,
    })
}

/// Formats one event with a callsite table.
pub fn format_event(e: &Event, sites: &[DecodedCallsite]) -> String {
    let mut text = format!(
        "{:>10}.{:06} ",
        e.ts_ns / 1_000_000_000,
        (e.ts_ns % 1_000_000_000) / 1000
    );
    let site = sites.get(usize::from(e.callsite));
    match site {
        Some(s) => {
            text.push(s.level);
            text.push(' ');
            text.push_str(&s.message);
        }
        None => text.push_str(&format!("? unknown callsite {}", e.callsite)),
    }
    for (i, a) in e.args.iter().enumerate().take(usize::from(e.n)) {
        match site.and_then(|s| s.fields.get(i)) {
            Some((name, kind)) => text.push_str(&format!(" {name}={}", show(*kind, *a))),
            None => text.push_str(&format!(" arg{i}={a}")),
        }
    }
    text
}

/// Decodes log bytes (`origin` names them in errors): every event frame
/// that passes its checksum, the damaged regions listed. Fails only when the
/// bytes are not a log file of this format or its table is malformed.
pub fn decode(bytes: &[u8], origin: &str) -> Result<DecodedLog, LogDecodeError> {
    let scan =
        framing::read(bytes, MAGIC, "log", &max_len).map_err(|source| LogDecodeError::Magic {
            path: origin.to_string(),
            source,
        })?;
    let mut out = DecodedLog {
        damage: scan.damage,
        ..Default::default()
    };
    let mut table: Option<Vec<DecodedCallsite>> = None;
    let mut raw = Vec::with_capacity(scan.frames.len());
    for f in &scan.frames {
        match f.record_type {
            TYPE_RUN_HEADER if out.header.is_none() => out.header = RunHeader::decode(f.payload),
            TYPE_CALLSITES if table.is_none() => {
                let text = std::str::from_utf8(f.payload).map_err(|_| LogDecodeError::Header {
                    path: origin.to_string(),
                    reason: "callsite table is not UTF-8",
                })?;
                table = Some(parse_table(text).map_err(|reason| LogDecodeError::Header {
                    path: origin.to_string(),
                    reason,
                })?);
            }
            TYPE_EVENT => raw.extend(event_of(f.payload)),
            _ => {}
        }
    }
    let sites = match table {
        Some(t) => t,
        None => parse_table(&callsite_table_text()).unwrap_or_default(),
    };
    out.events = raw
        .into_iter()
        .map(|event| DecodedEvent {
            text: format_event(&event, &sites),
            event,
        })
        .collect();
    out.callsites = sites;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_drain_decode_roundtrip_with_drops() {
        let mut ring: Spsc<Event, RING_SLOTS> = Spsc::new();
        let dropped = AtomicU64::new(0);
        let (tx, mut rx) = ring.split();
        let mut log = RtLogger::new(tx, &dropped);
        log.log(1_500_000_000, id::STATE, &[1, 2, 0]);
        log.log(
            2_000_000_000,
            id::FAULTS,
            &[crate::Faults::OVERRUN.0 as u64, 0],
        );
        for i in 0..RING_SLOTS as u64 {
            log.log(3_000_000_000, id::OVERRUN, &[i, 10, 1]);
        }
        assert_eq!(dropped.load(Ordering::Relaxed), 3);
        let mut bytes = Vec::new();
        file_preamble(&RunHeader::default(), &mut bytes);
        let mut w = LogDrain::new(1);
        w.drain(0, &mut rx, &dropped, 4_000_000_000, &mut bytes);
        let ev = decode(&bytes, "t").unwrap().events;
        assert_eq!(ev.len(), RING_SLOTS - 1 + 1);
        assert!(
            ev[0]
                .text
                .contains("state change from=standby to=engaged faults=none"),
            "{}",
            ev[0].text
        );
        assert!(ev[1].text.contains("faults=overrun"), "{}", ev[1].text);
        let last = ev.last().unwrap();
        assert_eq!(last.event.callsite, id::DROPPED);
        assert!(last.text.contains("dropped_total=3"), "{}", last.text);
        // A cut file keeps every event before the cut and reports the cut.
        let cut = decode(&bytes[..bytes.len() - 3], "t").unwrap();
        assert_eq!(cut.events.len(), ev.len() - 1);
        assert_eq!(cut.damage[0].kind, framing::DamageKind::Cut);
        assert!(matches!(
            decode(b"garbage-file", "t"),
            Err(LogDecodeError::Magic { .. })
        ));
    }

    #[test]
    fn table_matches_ids() {
        assert_eq!(CALLSITES.len(), id::GNSS_FAULT as usize + 1);
        assert_eq!(
            CALLSITES[id::PERCEPTION_IMPLAUSIBLE as usize].message,
            "implausible waypoints"
        );
        assert_eq!(CALLSITES[id::TASK_FAILED as usize].message, "task failed");
        assert_eq!(
            CALLSITES[id::PERCEPTION_ENDED as usize].message,
            "perception source exhausted"
        );
        assert_eq!(CALLSITES[id::DROPPED as usize].fields.len(), 2);
        assert!(CALLSITES.iter().all(|c| c.fields.len() <= MAX_ARGS));
    }
}
