//! Crash-safe record framing shared by the telemetry file and the real-time
//! log, and the per-file run header that anchors the monotonic clock to
//! wall-clock time.
//!
//! A file is an 8-byte magic (stream and format version) followed by frames:
//!
//! | bytes | field |
//! |---|---|
//! | 4 | sync marker [`SYNC`] |
//! | 2 | payload length, little-endian (at most the record type's bound) |
//! | 1 | record type |
//! | 1 | reserved, 0 |
//! | 4 | CRC-32C (Castagnoli) over the length, type, reserved byte and payload |
//! | n | payload |
//!
//! A reader checks the length against the record type's bound before it
//! looks at the payload, and the checksum before it decodes it. A frame that
//! fails either is skipped: the reader searches for the next sync marker and
//! goes on from there (resynchronisation). A damaged region that reaches the
//! end of the file is a cut (the writer stopped inside a record: a crash, a
//! full disk); one followed by a good frame is corruption. Every complete
//! frame before a cut decodes.

/// Reads a file's bytes, refusing one over `limit` bytes before allocating.
fn read_bounded(path: &std::path::Path, limit: u64) -> std::io::Result<Vec<u8>> {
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

/// Reads a record file of at most `limit` bytes (a longer one is refused
/// before it is read into memory) and decodes it with `decode`, which gets
/// the bytes and the path as text to name in its errors; a failed read
/// becomes `io_error(path, cause)`. The telemetry file and the real-time log
/// open this way.
pub(crate) fn open_record_file<T, E>(
    path: &std::path::Path,
    limit: u64,
    io_error: impl FnOnce(String, std::io::Error) -> E,
    decode: impl FnOnce(&[u8], &str) -> Result<T, E>,
) -> Result<T, E> {
    let origin = path.display().to_string();
    match read_bounded(path, limit) {
        Ok(bytes) => decode(&bytes, &origin),
        Err(source) => Err(io_error(origin, source)),
    }
}

/// Sync marker that starts every frame.
pub const SYNC: [u8; 4] = [0xF7, b'N', b'R', 0x1C];
/// Bytes of a frame before its payload.
pub const FRAME_HEADER_LEN: usize = 12;
/// Length of a file's magic.
pub const MAGIC_LEN: usize = 8;
/// Current format version (the last two characters of each magic).
pub const FORMAT_VERSION: u16 = 2;

/// Record type of the [`RunHeader`] that opens every file.
pub const TYPE_RUN_HEADER: u8 = 1;

const CASTAGNOLI: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// CRC-32C of a frame's length/type bytes and payload.
fn frame_crc(meta: &[u8], payload: &[u8]) -> u32 {
    let mut d = CASTAGNOLI.digest();
    d.update(meta);
    d.update(payload);
    d.finalize()
}

/// Appends one frame of `record_type` carrying `payload` (at most 65535
/// bytes; the writers' payloads are fixed-size records far below that).
pub fn push_frame(out: &mut Vec<u8>, record_type: u8, payload: &[u8]) {
    let len = payload.len().min(u16::MAX as usize);
    let payload = &payload[..len];
    let meta = [(len & 0xFF) as u8, (len >> 8) as u8, record_type, 0];
    out.extend_from_slice(&SYNC);
    out.extend_from_slice(&meta);
    out.extend_from_slice(&frame_crc(&meta, payload).to_le_bytes());
    out.extend_from_slice(payload);
}

/// A frame that passed its length bound and checksum.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    /// Byte offset of the frame in the file.
    pub offset: usize,
    /// Record type.
    pub record_type: u8,
    /// Payload (checksum verified).
    pub payload: &'a [u8],
}

/// What is wrong with a damaged region.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DamageKind {
    /// Bytes that are no valid frame, followed by a valid one (bit flips,
    /// overwritten bytes, a torn write the writer went on after).
    Corrupt,
    /// The file ends inside a frame (a cut: crash, kill, full disk).
    Cut,
}

/// A region of a file skipped by the reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Damage {
    /// First byte of the region.
    pub offset: usize,
    /// Length of the region, bytes.
    pub len: usize,
    /// Corruption or a cut.
    pub kind: DamageKind,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.kind {
            DamageKind::Corrupt => write!(
                f,
                "corrupt bytes {}..{} skipped (checksum, length or sync failed)",
                self.offset,
                self.offset + self.len
            ),
            DamageKind::Cut => write!(
                f,
                "file cut at byte {} inside a record ({} trailing bytes)",
                self.offset, self.len
            ),
        }
    }
}

/// Frames and damaged regions of one file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Scan<'a> {
    /// Valid frames in file order.
    pub frames: Vec<Frame<'a>>,
    /// Skipped regions in file order.
    pub damage: Vec<Damage>,
}

/// Why a file is not readable at all.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MagicError {
    /// Shorter than a magic, or another kind of file.
    #[error("not a neat-rt {expected} file (bad magic)")]
    NotOurs {
        /// The stream expected ("telemetry", "log").
        expected: &'static str,
    },
    /// Ours, but a format version this build does not read.
    #[error(
        "{expected} format version {found} is not readable by this build (it reads version 02)"
    )]
    Version {
        /// The stream expected.
        expected: &'static str,
        /// The version characters found.
        found: String,
    },
}

/// Checks a file's magic: the first six bytes name the stream, the last two
/// the format version.
pub fn check_magic(
    bytes: &[u8],
    magic: &[u8; MAGIC_LEN],
    expected: &'static str,
) -> Result<(), MagicError> {
    let Some(head) = bytes.get(..MAGIC_LEN) else {
        return Err(MagicError::NotOurs { expected });
    };
    if head[..6] != magic[..6] {
        return Err(MagicError::NotOurs { expected });
    }
    if head[6..] != magic[6..] {
        return Err(MagicError::Version {
            expected,
            found: String::from_utf8_lossy(&head[6..]).into_owned(),
        });
    }
    Ok(())
}

/// [`check_magic`], then [`scan`]. A file shorter than a magic whose bytes
/// start the magic is an empty file cut inside it.
pub fn read<'a>(
    bytes: &'a [u8],
    magic: &[u8; MAGIC_LEN],
    expected: &'static str,
    max_len: &dyn Fn(u8) -> Option<usize>,
) -> Result<Scan<'a>, MagicError> {
    if bytes.len() < MAGIC_LEN && magic.starts_with(bytes) {
        let mut s = Scan::default();
        if !bytes.is_empty() {
            s.damage.push(Damage {
                offset: 0,
                len: bytes.len(),
                kind: DamageKind::Cut,
            });
        }
        return Ok(s);
    }
    check_magic(bytes, magic, expected)?;
    Ok(scan(bytes, max_len))
}

fn next_sync(bytes: &[u8], from: usize) -> Option<usize> {
    bytes
        .get(from..)?
        .windows(SYNC.len())
        .position(|w| w == SYNC)
        .map(|p| p + from)
}

enum Try<'a> {
    Good(Frame<'a>, usize),
    Bad,
}

fn try_frame<'a>(bytes: &'a [u8], o: usize, max_len: &dyn Fn(u8) -> Option<usize>) -> Try<'a> {
    let Some(h) = bytes.get(o..o + FRAME_HEADER_LEN) else {
        return Try::Bad;
    };
    if h[..4] != SYNC {
        return Try::Bad;
    }
    let len = usize::from(u16::from_le_bytes([h[4], h[5]]));
    let record_type = h[6];
    // The bound is checked before the payload is touched.
    match max_len(record_type) {
        Some(max) if len <= max && h[7] == 0 => {}
        _ => return Try::Bad,
    }
    let start = o + FRAME_HEADER_LEN;
    let Some(payload) = bytes.get(start..start + len) else {
        return Try::Bad;
    };
    let crc = u32::from_le_bytes([h[8], h[9], h[10], h[11]]);
    if frame_crc(&h[4..8], payload) != crc {
        return Try::Bad;
    }
    Try::Good(
        Frame {
            offset: o,
            record_type,
            payload,
        },
        start + len,
    )
}

/// Splits the bytes after a file's magic into valid frames and damaged
/// regions. `max_len` gives each known record type's payload bound (`None`:
/// unknown type, treated as damage). Never panics, allocates only the
/// result lists.
pub fn scan<'a>(bytes: &'a [u8], max_len: &dyn Fn(u8) -> Option<usize>) -> Scan<'a> {
    let mut out = Scan::default();
    let mut o = MAGIC_LEN.min(bytes.len());
    let mut bad_from: Option<usize> = None;
    while o < bytes.len() {
        match try_frame(bytes, o, max_len) {
            Try::Good(frame, next) => {
                if let Some(b) = bad_from.take() {
                    out.damage.push(Damage {
                        offset: b,
                        len: o - b,
                        kind: DamageKind::Corrupt,
                    });
                }
                out.frames.push(frame);
                o = next;
            }
            Try::Bad => {
                bad_from.get_or_insert(o);
                o = next_sync(bytes, o + 1).unwrap_or(bytes.len());
            }
        }
    }
    if let Some(b) = bad_from {
        out.damage.push(Damage {
            offset: b,
            len: bytes.len() - b,
            kind: DamageKind::Cut,
        });
    }
    out
}

/// CLOCK_MONOTONIC tied to wall-clock time at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClockAnchor {
    /// CLOCK_MONOTONIC, ns (the clock of every record).
    pub monotonic_ns: u64,
    /// CLOCK_REALTIME at the same instant, ns since the Unix epoch (UTC).
    pub realtime_ns: u64,
    /// CLOCK_TAI at the same instant, ns (`None` where the kernel has no
    /// TAI clock). Equal to the realtime value while no time daemon has
    /// told the kernel the TAI offset.
    pub tai_ns: Option<u64>,
}

fn clock_ns(clock: libc::clockid_t) -> Option<u64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    (rc == 0 && ts.tv_sec >= 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

impl ClockAnchor {
    /// Reads the clocks now: monotonic before and after the wall clocks, the
    /// midpoint kept.
    pub fn now() -> Self {
        let m0 = clock_ns(libc::CLOCK_MONOTONIC).unwrap_or(0);
        let realtime_ns = clock_ns(libc::CLOCK_REALTIME).unwrap_or(0);
        let tai_ns = clock_ns(libc::CLOCK_TAI);
        let m1 = clock_ns(libc::CLOCK_MONOTONIC).unwrap_or(m0);
        Self {
            monotonic_ns: m0 + (m1.saturating_sub(m0)) / 2,
            realtime_ns,
            tai_ns,
        }
    }

    /// A monotonic timestamp as CLOCK_REALTIME ns (saturating at 0).
    pub fn to_realtime_ns(&self, monotonic_ns: u64) -> u64 {
        let d = i128::from(monotonic_ns) - i128::from(self.monotonic_ns);
        (i128::from(self.realtime_ns) + d).clamp(0, i128::from(u64::MAX)) as u64
    }

    /// A monotonic timestamp as CLOCK_TAI ns, where the TAI clock was read.
    pub fn to_tai_ns(&self, monotonic_ns: u64) -> Option<u64> {
        let tai = self.tai_ns?;
        let d = i128::from(monotonic_ns) - i128::from(self.monotonic_ns);
        Some((i128::from(tai) + d).clamp(0, i128::from(u64::MAX)) as u64)
    }
}

/// The first record of every file: format, run identity, segment and clock
/// anchor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunHeader {
    /// Format version of the file.
    pub format_version: u16,
    /// Index of this file within the run (0, 1, ... after each rotation).
    pub segment: u32,
    /// Process id of the writer.
    pub pid: u32,
    /// CLOCK_REALTIME when the run's recorder started, ns (identifies the run).
    pub run_started_realtime_ns: u64,
    /// Clocks when this file was opened.
    pub anchor: ClockAnchor,
}

impl RunHeader {
    /// Encoded payload size, bytes.
    pub const SIZE: usize = 2 + 2 + 4 + 4 + 8 * 4;

    /// Little-endian payload (`tai_ns` 0 = not available; flags bit 0 set
    /// when it is).
    pub fn encode(&self) -> [u8; Self::SIZE] {
        let mut b = [0u8; Self::SIZE];
        b[0..2].copy_from_slice(&self.format_version.to_le_bytes());
        b[2..4].copy_from_slice(&u16::from(self.anchor.tai_ns.is_some()).to_le_bytes());
        b[4..8].copy_from_slice(&self.segment.to_le_bytes());
        b[8..12].copy_from_slice(&self.pid.to_le_bytes());
        b[12..20].copy_from_slice(&self.run_started_realtime_ns.to_le_bytes());
        b[20..28].copy_from_slice(&self.anchor.monotonic_ns.to_le_bytes());
        b[28..36].copy_from_slice(&self.anchor.realtime_ns.to_le_bytes());
        b[36..44].copy_from_slice(&self.anchor.tai_ns.unwrap_or(0).to_le_bytes());
        b
    }

    /// Decodes [`Self::encode`]'s bytes (`None` for another length).
    pub fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != Self::SIZE {
            return None;
        }
        let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
        let u32_at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let u64_at = |o: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[o..o + 8]);
            u64::from_le_bytes(a)
        };
        let has_tai = u16_at(2) & 1 != 0;
        Some(Self {
            format_version: u16_at(0),
            segment: u32_at(4),
            pid: u32_at(8),
            run_started_realtime_ns: u64_at(12),
            anchor: ClockAnchor {
                monotonic_ns: u64_at(20),
                realtime_ns: u64_at(28),
                tai_ns: has_tai.then(|| u64_at(36)),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bound(t: u8) -> Option<usize> {
        (t == 2).then_some(16)
    }

    fn file(n: usize) -> Vec<u8> {
        let mut b = b"TESTFM02".to_vec();
        for i in 0..n {
            push_frame(&mut b, 2, &[i as u8; 10]);
        }
        b
    }

    #[test]
    fn cut_and_flipped_files_keep_every_good_frame() {
        let b = file(5);
        let s = scan(&b, &bound);
        assert_eq!(s.frames.len(), 5);
        assert!(s.damage.is_empty());
        // Cut inside the last frame: four frames and a cut.
        let s = scan(&b[..b.len() - 3], &bound);
        assert_eq!(s.frames.len(), 4);
        assert_eq!(s.damage.len(), 1);
        assert_eq!(s.damage[0].kind, DamageKind::Cut);
        // A flipped payload bit in frame 2: skipped, the rest resync.
        let mut c = b.clone();
        c[MAGIC_LEN + 2 * 22 + FRAME_HEADER_LEN + 3] ^= 0x10;
        let s = scan(&c, &bound);
        let got: Vec<u8> = s.frames.iter().map(|f| f.payload[0]).collect();
        assert_eq!(got, [0, 1, 3, 4]);
        assert_eq!(s.damage[0].kind, DamageKind::Corrupt);
        // An over-long length is refused before the payload is read.
        let mut c = b.clone();
        c[MAGIC_LEN + 4] = 200;
        assert_eq!(scan(&c, &bound).frames.len(), 4);
    }

    #[test]
    fn magic_names_stream_and_version() {
        assert!(check_magic(b"TESTFM02", b"TESTFM02", "t").is_ok());
        assert!(matches!(
            check_magic(b"TESTFM01xx", b"TESTFM02", "t"),
            Err(MagicError::Version { .. })
        ));
        assert!(matches!(
            check_magic(b"nope", b"TESTFM02", "t"),
            Err(MagicError::NotOurs { .. })
        ));
    }

    #[test]
    fn header_roundtrip_and_anchor() {
        let h = RunHeader {
            format_version: FORMAT_VERSION,
            segment: 3,
            pid: 77,
            run_started_realtime_ns: 5,
            anchor: ClockAnchor {
                monotonic_ns: 1_000,
                realtime_ns: 1_000_000,
                tai_ns: Some(1_000_037),
            },
        };
        assert_eq!(RunHeader::decode(&h.encode()), Some(h));
        assert_eq!(h.anchor.to_realtime_ns(1_500), 1_000_500);
        assert_eq!(h.anchor.to_tai_ns(500), Some(999_537));
        let now = ClockAnchor::now();
        assert!(now.realtime_ns > 1_600_000_000_000_000_000);
    }
}
