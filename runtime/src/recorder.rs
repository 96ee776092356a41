//! The flight recorder: the lowest-priority task that drains the telemetry
//! and log rings into files that survive a crash.
//!
//! - **A new file per run.** A configured path `DIR/NAME.EXT` is a symbolic
//!   link to the newest file of the stream, `DIR/NAME-<UTC start,
//!   YYYYMMDDTHHMMSSZ>-<pid>-<segment, 4 digits>.EXT`; nothing is ever
//!   truncated. A regular file found at the configured path is kept under
//!   that pattern (its modification time as the stamp) before the link
//!   replaces it. Readers given the configured path read the newest file.
//! - **Flushed at every drain** (every [`DRAIN_PERIOD_MS`]): each drain's
//!   records go to the kernel in one `write`, so a killed process loses at
//!   most what was still in the rings. `fdatasync` every
//!   `logging.sync_period_ms`, so a power cut loses at most one sync period.
//! - **Size cap with rotation**: a file reaching `logging.max_bytes` is
//!   closed and the next segment opened (each with its own header and clock
//!   anchor); of the files matching a stream's pattern the oldest are
//!   removed while more than `logging.keep_files` exist.
//! - **Write errors** (disk full, I/O error, the file removed) are counted,
//!   the records of a failed write counted as lost, and [`Health`] latches
//!   `log_degraded`, which the control task reads into the status frame
//!   (`STS_LogDegraded`); the vehicle is not stopped for it. The control
//!   loop never waits on the disk: a stalled recorder fills the rings and
//!   the control task drops records instead.

use crate::config::{LoggingSection, RuntimeConfigError};
use crate::framing::{ClockAnchor, RunHeader, FORMAT_VERSION};
use crate::realtime::TELEMETRY_SLOTS;
use crate::rt::monotonic_ns;
use crate::rtlog::{self, Event, LogDrain};
use crate::stats::LatencyHistogram;
use crate::telemetry::{self, TickRecord};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// How often the recorder drains the rings, ms.
pub const DRAIN_PERIOD_MS: u64 = 20;

/// Recording limits of one run (`[logging]` in `neat.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordingOptions {
    /// `fdatasync` period, ms.
    pub sync_period_ms: u64,
    /// A file is rotated before it would grow past this many bytes.
    pub max_bytes: u64,
    /// Files kept per stream (the oldest removed first), >= 1.
    pub keep_files: u32,
}

impl Default for RecordingOptions {
    fn default() -> Self {
        Self {
            sync_period_ms: 1000,
            max_bytes: 64 << 20,
            keep_files: 16,
        }
    }
}

impl RecordingOptions {
    /// The limits of a `[logging]` section.
    pub fn from_config(l: &LoggingSection) -> Self {
        Self {
            sync_period_ms: l.sync_period_ms,
            max_bytes: l.max_bytes,
            keep_files: l.keep_files,
        }
    }
}

/// Recorder health shared with the control task (lock-free).
#[derive(Debug, Default)]
pub struct Health {
    degraded: AtomicBool,
    write_errors: AtomicU64,
    records_lost: AtomicU64,
}

impl Health {
    /// True once a record could not be written (latched for the run).
    pub fn degraded(&self) -> bool {
        self.degraded.load(Ordering::Relaxed)
    }

    /// Write, open and sync errors so far.
    pub fn write_errors(&self) -> u64 {
        self.write_errors.load(Ordering::Relaxed)
    }

    fn error(&self, lost_records: u64) {
        self.write_errors.fetch_add(1, Ordering::Relaxed);
        self.lose(lost_records);
    }

    fn lose(&self, records: u64) {
        self.records_lost.fetch_add(records, Ordering::Relaxed);
        self.degraded.store(true, Ordering::Relaxed);
    }
}

/// What the recorder did in one run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// The telemetry file written last.
    pub telemetry_file: Option<PathBuf>,
    /// The log file written last.
    pub log_file: Option<PathBuf>,
    /// Bytes written (both streams).
    pub bytes_written: u64,
    /// Files opened (both streams, rotations included).
    pub files_opened: u32,
    /// Old files removed by the `keep_files` limit.
    pub files_removed: u32,
    /// `fdatasync` calls.
    pub syncs: u64,
    /// Write, open and sync errors.
    pub write_errors: u64,
    /// Records (ticks and events) that could not be written.
    pub records_lost: u64,
    /// Some record was not written (`STS_LogDegraded`).
    pub log_degraded: bool,
}

/// Refuses, before a run, recording paths that cannot work: telemetry and
/// log at the same file, a directory, or a directory that cannot be
/// created or written. The error names the `[logging]` key.
pub fn preflight(l: &LoggingSection) -> Result<(), RuntimeConfigError> {
    let bad =
        |key: &str, path: &Path, why: String, reason: &'static str| RuntimeConfigError::Invalid {
            field: key.to_string(),
            value: format!("{} ({why})", path.display()),
            reason,
        };
    let resolve = |p: &Path| {
        let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        let real = match (abs.parent(), abs.file_name()) {
            (Some(d), Some(n)) => d.canonicalize().ok().map(|d| d.join(n)),
            _ => None,
        };
        real.unwrap_or(abs)
    };
    if let (Some(t), Some(g)) = (&l.telemetry, &l.log) {
        if resolve(t) == resolve(g) {
            return Err(bad(
                "logging.log",
                g,
                "also logging.telemetry".into(),
                "telemetry and log must be different files (both would be undecodable)",
            ));
        }
    }
    for (key, p) in [("logging.telemetry", &l.telemetry), ("logging.log", &l.log)] {
        let Some(p) = p else { continue };
        if p.is_dir() || p.file_name().is_none() {
            return Err(bad(key, p, "a directory".into(), "must name a file"));
        }
        let dir = parent_dir(p);
        std::fs::create_dir_all(&dir)
            .map_err(|e| bad(key, p, e.to_string(), "its directory cannot be created"))?;
        let probe = dir.join(format!(".neat-rt-probe-{}", std::process::id()));
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&probe)
        {
            Ok(_) => {
                let _ = std::fs::remove_file(&probe);
            }
            Err(e) => return Err(bad(key, p, e.to_string(), "its directory is not writable")),
        }
    }
    Ok(())
}

fn parent_dir(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// `YYYYMMDDTHHMMSSZ` of a CLOCK_REALTIME instant.
pub fn utc_stamp(realtime_ns: u64) -> String {
    let t = std::time::UNIX_EPOCH + std::time::Duration::from_nanos(realtime_ns);
    humantime::format_rfc3339_seconds(t)
        .to_string()
        .replace(['-', ':'], "")
}

/// The pieces of a configured path: directory, stem, extension (with its dot).
fn split_name(p: &Path) -> (PathBuf, String, String) {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = p
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    (parent_dir(p), stem, ext)
}

/// A run file's name: `<stem>-<stamp>-<pid>-<segment:04><ext>`.
pub fn segment_name(stem: &str, ext: &str, stamp: &str, pid: u32, segment: u32) -> String {
    format!("{stem}-{stamp}-{pid}-{segment:04}{ext}")
}

/// `(stamp, pid, segment)` of a file name made by [`segment_name`] for
/// `stem` and `ext`; `None` for any other name.
pub fn parse_segment_name(name: &str, stem: &str, ext: &str) -> Option<(String, u32, u32)> {
    let rest = name.strip_prefix(stem)?.strip_prefix('-')?;
    let rest = rest.strip_suffix(ext)?;
    let mut parts = rest.split('-');
    let (stamp, pid, seg) = (parts.next()?, parts.next()?, parts.next()?);
    let stamp_ok = stamp.len() == 16
        && stamp.is_ascii()
        && stamp.as_bytes()[8] == b'T'
        && stamp.ends_with('Z')
        && stamp[..8]
            .bytes()
            .chain(stamp[9..15].bytes())
            .all(|b| b.is_ascii_digit());
    if parts.next().is_some() || !stamp_ok || seg.len() != 4 {
        return None;
    }
    Some((stamp.to_string(), pid.parse().ok()?, seg.parse().ok()?))
}

/// The files of a stream named by its configured path, oldest first.
pub fn stream_files(configured: &Path) -> Vec<PathBuf> {
    let (dir, stem, ext) = split_name(configured);
    let mut found: Vec<((String, u32, u32), PathBuf)> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let key = parse_segment_name(&name, &stem, &ext)?;
            Some(((key.0, key.2, key.1), e.path()))
        })
        .collect();
    found.sort();
    found.into_iter().map(|(_, p)| p).collect()
}

/// The files of the run that wrote `file` (a run file, or a configured
/// path linking to one), in segment order; just `file` for any other name.
pub fn run_files(file: &Path) -> Vec<PathBuf> {
    let real = std::fs::read_link(file)
        .map(|t| parent_dir(file).join(t))
        .unwrap_or_else(|_| file.to_path_buf());
    let Some(name) = real.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return vec![file.to_path_buf()];
    };
    let ext = real
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    // The stem ends before the stamp: the fourth field from the end.
    let base = name.strip_suffix(&ext).unwrap_or(&name);
    let fields: Vec<&str> = base.rsplitn(4, '-').collect();
    if fields.len() != 4 {
        return vec![file.to_path_buf()];
    }
    let stem = fields[3];
    let Some((stamp, pid, _)) = parse_segment_name(&name, stem, &ext) else {
        return vec![file.to_path_buf()];
    };
    let configured = parent_dir(&real).join(format!("{stem}{ext}"));
    stream_files(&configured)
        .into_iter()
        .filter(|p| {
            p.file_name()
                .and_then(|n| parse_segment_name(&n.to_string_lossy(), stem, &ext))
                .is_some_and(|(s, q, _)| s == stamp && q == pid)
        })
        .collect()
}

/// One stream's files: the open segment, its size, rotation and pruning.
struct Sink {
    configured: PathBuf,
    dir: PathBuf,
    stem: String,
    ext: String,
    stamp: String,
    pid: u32,
    run_started_realtime_ns: u64,
    segment: u32,
    file: Option<(std::fs::File, PathBuf)>,
    bytes: u64,
    preamble_len: u64,
    dirty: bool,
    warned: bool,
    write_preamble: fn(&RunHeader, &mut Vec<u8>),
    scratch: Vec<u8>,
}

impl Sink {
    fn new(
        configured: &Path,
        run_started_realtime_ns: u64,
        write_preamble: fn(&RunHeader, &mut Vec<u8>),
    ) -> Self {
        let (dir, stem, ext) = split_name(configured);
        Self {
            configured: configured.to_path_buf(),
            dir,
            stem,
            ext,
            stamp: utc_stamp(run_started_realtime_ns),
            pid: std::process::id(),
            run_started_realtime_ns,
            segment: 0,
            file: None,
            bytes: 0,
            preamble_len: 0,
            dirty: false,
            warned: false,
            write_preamble,
            scratch: Vec::with_capacity(256),
        }
    }

    /// Keeps a regular file found at the configured path under the run-file
    /// pattern, so that the link can take its place.
    fn keep_existing(&self) -> std::io::Result<()> {
        let Ok(meta) = std::fs::symlink_metadata(&self.configured) else {
            return Ok(());
        };
        if !meta.file_type().is_file() {
            return Ok(());
        }
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as u64);
        let stamp = utc_stamp(mtime_ns);
        for n in 0..10_000u32 {
            let p = self
                .dir
                .join(segment_name(&self.stem, &self.ext, &stamp, 0, n));
            if !p.exists() {
                return std::fs::rename(&self.configured, p);
            }
        }
        Ok(())
    }

    fn open_segment(&mut self, opts: &RecordingOptions, st: &mut RecorderStats, h: &Health) {
        let name = segment_name(&self.stem, &self.ext, &self.stamp, self.pid, self.segment);
        let path = self.dir.join(&name);
        match self.create(&path) {
            Ok(f) => {
                self.bytes = self.scratch.len() as u64;
                self.preamble_len = self.bytes;
                st.bytes_written += self.bytes;
                st.files_opened += 1;
                self.file = Some((f, path.clone()));
                self.dirty = true;
                if let Err(e) = self.link_to(&name) {
                    tracing::warn!(path = %self.configured.display(), error = %e, "cannot link the newest recording");
                }
                st.files_removed += self.prune(opts.keep_files, &path);
            }
            Err(e) => {
                h.error(0);
                self.warn_once(&path, &e, "cannot open recording file");
            }
        }
    }

    /// The first error of a stream is logged; later ones are only counted.
    fn warn_once(&mut self, path: &Path, e: &std::io::Error, what: &str) {
        if !self.warned {
            self.warned = true;
            tracing::warn!(path = %path.display(), error = %e, "{what}; recording degraded (errors counted in the run summary)");
        }
    }

    /// Creates a segment file (never an existing one) and writes its preamble.
    fn create(&mut self, path: &Path) -> std::io::Result<std::fs::File> {
        if self.segment == 0 {
            self.keep_existing()?;
        }
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)?;
        self.scratch.clear();
        let header = RunHeader {
            format_version: FORMAT_VERSION,
            segment: self.segment,
            pid: self.pid,
            run_started_realtime_ns: self.run_started_realtime_ns,
            anchor: ClockAnchor::now(),
        };
        (self.write_preamble)(&header, &mut self.scratch);
        f.write_all(&self.scratch)?;
        Ok(f)
    }

    fn link_to(&self, name: &str) -> std::io::Result<()> {
        let tmp = self
            .dir
            .join(format!(".{}{}.link-{}", self.stem, self.ext, self.pid));
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(name, &tmp)?;
        std::fs::rename(&tmp, &self.configured)
    }

    fn prune(&self, keep: u32, current: &Path) -> u32 {
        let files = stream_files(&self.configured);
        let excess = files.len().saturating_sub(keep.max(1) as usize);
        let mut removed = 0;
        for p in files.iter().filter(|p| p.as_path() != current).take(excess) {
            if std::fs::remove_file(p).is_ok() {
                removed += 1;
            }
        }
        removed
    }

    /// Writes one drain's frames (`records` of them) in one call.
    fn write(
        &mut self,
        chunk: &[u8],
        records: u64,
        opts: &RecordingOptions,
        st: &mut RecorderStats,
        h: &Health,
    ) {
        if chunk.is_empty() {
            return;
        }
        let full = self.bytes + chunk.len() as u64 > opts.max_bytes;
        if self.file.is_some() && full && self.bytes > self.preamble_len {
            self.sync(st, h);
            self.file = None;
            self.segment += 1;
        }
        if self.file.is_none() {
            self.open_segment(opts, st, h);
        }
        let Some((f, path)) = self.file.as_mut() else {
            h.lose(records);
            return;
        };
        match f.write_all(chunk) {
            Ok(()) => {
                self.bytes += chunk.len() as u64;
                st.bytes_written += chunk.len() as u64;
                self.dirty = true;
            }
            Err(e) => {
                h.error(records);
                let path = path.clone();
                self.warn_once(&path, &e, "cannot write recording file");
            }
        }
    }

    /// `fdatasync`s what was written since the last call, and notices a file
    /// removed or replaced under the recorder (the next write opens a new
    /// segment).
    fn sync(&mut self, st: &mut RecorderStats, h: &Health) {
        let Some((f, path)) = self.file.as_ref() else {
            return;
        };
        if self.dirty {
            st.syncs += 1;
            if f.sync_data().is_err() {
                h.error(0);
            }
            self.dirty = false;
        }
        use std::os::unix::fs::MetadataExt;
        let same = match (std::fs::metadata(path), f.metadata()) {
            (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
            _ => false,
        };
        if !same {
            tracing::warn!(path = %path.display(), "recording file removed; opening a new one");
            h.error(0);
            self.file = None;
            self.segment += 1;
        }
    }

    fn current(&self) -> Option<PathBuf> {
        self.file.as_ref().map(|(_, p)| p.clone())
    }
}

/// The rings and shared state the recorder task reads.
pub(crate) struct Inputs<'q, 'a> {
    /// Telemetry ring (control -> recorder).
    pub tel: &'q mut heapless::spsc::Consumer<'a, TickRecord, TELEMETRY_SLOTS>,
    /// Control task's log ring.
    pub clog: &'q mut heapless::spsc::Consumer<'a, Event, { rtlog::RING_SLOTS }>,
    /// Perception task's log ring.
    pub plog: &'q mut heapless::spsc::Consumer<'a, Event, { rtlog::RING_SLOTS }>,
    /// Set once the control task has stopped.
    pub done: &'q AtomicBool,
    /// Control log ring drops.
    pub control_dropped: &'q AtomicU64,
    /// Perception log ring drops.
    pub perception_dropped: &'q AtomicU64,
    /// Health shared with the control task.
    pub health: &'q Health,
}

/// What the recorder hands back at the end of a run.
#[derive(Debug, Clone, Default)]
pub(crate) struct RecorderOut {
    pub wake: LatencyHistogram,
    pub perception_age: LatencyHistogram,
    pub faults: crate::Faults,
    pub state: Option<crate::State>,
    pub stats: RecorderStats,
}

/// The recorder task: drains every [`DRAIN_PERIOD_MS`] until the control
/// task is done, then once more, syncs and returns the run statistics.
pub(crate) fn recorder_task(
    telemetry_path: Option<&Path>,
    log_path: Option<&Path>,
    opts: &RecordingOptions,
    io: Inputs<'_, '_>,
) -> RecorderOut {
    // SAFETY: plain syscall; lowers this thread's priority only.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 10) };
    let started = ClockAnchor::now().realtime_ns;
    let mut tsink = telemetry_path.map(|p| Sink::new(p, started, telemetry::file_preamble));
    let mut lsink = log_path.map(|p| Sink::new(p, started, rtlog::file_preamble));
    let mut out = RecorderOut::default();
    let mut drain = LogDrain::new(2);
    let mut tbuf: Vec<u8> = Vec::with_capacity(TELEMETRY_SLOTS * 160);
    let mut lbuf: Vec<u8> = Vec::with_capacity(2 * rtlog::RING_SLOTS * 64);
    let h = io.health;
    let mut last_sync = monotonic_ns();
    let sync_ns = opts.sync_period_ms.saturating_mul(1_000_000);
    loop {
        let finished = io.done.load(Ordering::SeqCst);
        tbuf.clear();
        let mut n = 0u64;
        while let Some(r) = io.tel.dequeue() {
            out.wake.record(r.wake_latency_ns());
            if r.perception_seq != 0 {
                out.perception_age.record(r.perception_age_ns);
            }
            out.faults.insert(r.faults);
            out.state = r.state();
            if tsink.is_some() {
                telemetry::push_record(&mut tbuf, &r);
            }
            n += 1;
        }
        if let Some(s) = tsink.as_mut() {
            s.write(&tbuf, n, opts, &mut out.stats, h);
        }
        let now = monotonic_ns();
        lbuf.clear();
        let mut m = drain.drain(0, io.clog, io.control_dropped, now, &mut lbuf) as u64;
        m += drain.drain(1, io.plog, io.perception_dropped, now, &mut lbuf) as u64;
        if let Some(s) = lsink.as_mut() {
            s.write(&lbuf, m, opts, &mut out.stats, h);
        }
        if finished || now.saturating_sub(last_sync) >= sync_ns {
            for s in tsink.iter_mut().chain(lsink.iter_mut()) {
                s.sync(&mut out.stats, h);
            }
            last_sync = now;
        }
        if finished {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(DRAIN_PERIOD_MS));
    }
    out.stats.telemetry_file = tsink.as_ref().and_then(Sink::current);
    out.stats.log_file = lsink.as_ref().and_then(Sink::current);
    out.stats.write_errors = h.write_errors();
    out.stats.records_lost = h.records_lost.load(Ordering::Relaxed);
    out.stats.log_degraded = h.degraded();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_file_names_parse_back_and_sort() {
        let s = utc_stamp(1_797_552_000_123_000_000);
        assert_eq!(s, "20261218T000000Z");
        let n = segment_name("telemetry", ".bin", &s, 42, 3);
        assert_eq!(n, "telemetry-20261218T000000Z-42-0003.bin");
        assert_eq!(
            parse_segment_name(&n, "telemetry", ".bin"),
            Some((s.clone(), 42, 3))
        );
        // Another stream's or a foreign file never matches.
        assert_eq!(parse_segment_name(&n, "tele", ".bin"), None);
        assert_eq!(
            parse_segment_name("telemetry-x-1-0001.bin", "telemetry", ".bin"),
            None
        );
        assert_eq!(parse_segment_name(&n, "telemetry", ".log"), None);
    }

    #[test]
    fn rotation_keeps_the_newest_files_and_links_the_last() {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("t.bin");
        std::fs::write(&link, b"an older run").unwrap();
        let opts = RecordingOptions {
            sync_period_ms: 1000,
            max_bytes: 600,
            keep_files: 3,
        };
        let (mut st, h) = (RecorderStats::default(), Health::default());
        // The run starts after the older file was written.
        let now = ClockAnchor::now().realtime_ns + 2_000_000_000;
        let mut sink = Sink::new(&link, now, telemetry::file_preamble);
        for i in 0..40u64 {
            let mut b = Vec::new();
            telemetry::push_record(
                &mut b,
                &TickRecord {
                    tick: i,
                    ..Default::default()
                },
            );
            sink.write(&b, 1, &opts, &mut st, &h);
        }
        sink.sync(&mut st, &h);
        assert!(!h.degraded());
        let files = stream_files(&link);
        assert_eq!(files.len(), 3, "{files:?}");
        assert!(st.files_opened > 3 && st.files_removed >= st.files_opened - 3);
        // The link reads the newest segment; its run's files hold the latest ticks in order.
        let newest = telemetry::read_file(&link).unwrap();
        assert_eq!(newest.last().unwrap().tick, 39);
        let run = run_files(&link);
        let ticks: Vec<u64> = run
            .iter()
            .flat_map(|p| telemetry::read_file(p).unwrap())
            .map(|r| r.tick)
            .collect();
        assert!(ticks.windows(2).all(|w| w[1] == w[0] + 1), "{ticks:?}");
        assert_eq!(*ticks.last().unwrap(), 39);
        for p in &run {
            assert!(std::fs::metadata(p).unwrap().len() <= opts.max_bytes);
        }
    }

    #[test]
    fn same_or_unwritable_paths_are_refused_by_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bin");
        let same = LoggingSection {
            telemetry: Some(p.clone()),
            log: Some(dir.path().join(".").join("x.bin")),
            ..Default::default()
        };
        let e = preflight(&same).unwrap_err().to_string();
        assert!(
            e.contains("logging.log") && e.contains("different files"),
            "{e}"
        );
        let file = dir.path().join("plain");
        std::fs::write(&file, b"").unwrap();
        let under_file = LoggingSection {
            telemetry: Some(file.join("t.bin")),
            ..Default::default()
        };
        let e = preflight(&under_file).unwrap_err().to_string();
        assert!(e.contains("logging.telemetry"), "{e}");
        let fine = LoggingSection {
            telemetry: Some(p),
            log: Some(dir.path().join("sub/rt.log")),
            ..Default::default()
        };
        preflight(&fine).unwrap();
        assert!(dir.path().join("sub").is_dir());
    }
}
