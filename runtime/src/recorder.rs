//! The flight recorder: the lowest-priority task that drains the telemetry,
//! log and CAN log rings into files that survive a crash (the CAN log, a
//! candump text file, is described in [`crate::canlog`]; the file naming
//! and rotation live in `segments.rs`).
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

use crate::canlog::{CanLogItem, CanLogLines, CanLogOptions, CAN_LOG_SLOTS};
use crate::config::{LoggingSection, RuntimeConfigError};
use crate::framing::ClockAnchor;
use crate::realtime::TELEMETRY_SLOTS;
use crate::rt::monotonic_ns;
use crate::rtlog::{self, Event, LogDrain};
use crate::segments::{parent_dir, Sink};
use crate::stats::LatencyHistogram;
use crate::telemetry::{self, TickRecord};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

pub use crate::segments::{parse_segment_name, run_files, segment_name, stream_files, utc_stamp};

/// How often the recorder drains the rings, ms.
pub const DRAIN_PERIOD_MS: u64 = 20;

/// Recording limits of one run (`[logging]` in `neat.toml`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingOptions {
    /// `fdatasync` period, ms.
    pub sync_period_ms: u64,
    /// A file is rotated before it would grow past this many bytes.
    pub max_bytes: u64,
    /// Files kept per stream (the oldest removed first), >= 1.
    pub keep_files: u32,
    /// The CAN log (`logging.can`; `None`: not written).
    pub can_log: Option<CanLogOptions>,
}

impl Default for RecordingOptions {
    fn default() -> Self {
        Self {
            sync_period_ms: 1000,
            max_bytes: 64 << 20,
            keep_files: 16,
            can_log: None,
        }
    }
}

impl RecordingOptions {
    /// The limits of a `[logging]` section, and its CAN log (`logging.can`)
    /// with the interface name its lines carry and whether the transport
    /// echoes sent frames ([`CanLogOptions`]).
    pub fn from_config(l: &LoggingSection, iface: &str, sent_frames_echoed: bool) -> Self {
        Self {
            sync_period_ms: l.sync_period_ms,
            max_bytes: l.max_bytes,
            keep_files: l.keep_files,
            can_log: l.can_log_path().map(|path| CanLogOptions {
                path,
                iface: iface.to_string(),
                sent_frames_echoed,
            }),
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

    pub(crate) fn error(&self, lost_records: u64) {
        self.write_errors.fetch_add(1, Ordering::Relaxed);
        self.lose(lost_records);
    }

    pub(crate) fn lose(&self, records: u64) {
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
    /// The CAN log file written last.
    pub can_log_file: Option<PathBuf>,
    /// CAN frames turned into CAN log lines.
    pub can_frames: u64,
    /// Bytes written (all streams).
    pub bytes_written: u64,
    /// Files opened (all streams, rotations included).
    pub files_opened: u32,
    /// Old files removed by the `keep_files` limit.
    pub files_removed: u32,
    /// `fdatasync` calls.
    pub syncs: u64,
    /// Write, open and sync errors.
    pub write_errors: u64,
    /// Records (ticks, events, CAN frames) that could not be written.
    pub records_lost: u64,
    /// Some record was not written (`STS_LogDegraded`).
    pub log_degraded: bool,
}

/// Refuses, before a run, recording paths that cannot work: telemetry, log
/// and CAN log at the same file, a directory, or a directory that cannot be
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
    if let Some(c) = l.can_log_path() {
        for (key, p) in [("logging.telemetry", &l.telemetry), ("logging.log", &l.log)] {
            if p.as_ref().is_some_and(|p| resolve(p) == resolve(&c)) {
                return Err(bad(
                    "logging.can",
                    &c,
                    format!("also {key}"),
                    "the CAN log is written next to the telemetry under this name; rename that file",
                ));
            }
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
    /// CAN log ring (CAN I/O -> recorder).
    pub can: &'q mut heapless::spsc::Consumer<'a, CanLogItem, CAN_LOG_SLOTS>,
    /// CAN log ring drops.
    pub can_dropped: &'q AtomicU64,
    /// Set once the CAN I/O task has ended (no more frames for the CAN log).
    pub can_io_done: &'q AtomicBool,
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
    let run_anchor = ClockAnchor::now();
    let started = run_anchor.realtime_ns;
    let mut tsink = telemetry_path.map(|p| Sink::new(p, started, telemetry::file_preamble));
    let mut lsink = log_path.map(|p| Sink::new(p, started, rtlog::file_preamble));
    // The candump log is plain text: no preamble.
    let mut csink = opts.can_log.as_ref().map(|c| {
        let sink = Sink::new(&c.path, started, |_, _| {});
        (sink, CanLogLines::new(&c.iface))
    });
    let mut cbuf: Vec<u8> = Vec::with_capacity(CAN_LOG_SLOTS * 48);
    let mut out = RecorderOut::default();
    let mut drain = LogDrain::new(2);
    let mut tbuf: Vec<u8> = Vec::with_capacity(TELEMETRY_SLOTS * 160);
    let mut lbuf: Vec<u8> = Vec::with_capacity(2 * rtlog::RING_SLOTS * 64);
    let h = io.health;
    let mut last_sync = monotonic_ns();
    let sync_ns = opts.sync_period_ms.saturating_mul(1_000_000);
    loop {
        let finished = io.done.load(Ordering::SeqCst)
            && (csink.is_none() || io.can_io_done.load(Ordering::SeqCst));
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
        if let Some((s, lines)) = csink.as_mut() {
            // The clocks of the telemetry file written now (see `canlog`).
            let anchor = tsink
                .as_ref()
                .and_then(Sink::anchor)
                .or_else(|| lsink.as_ref().and_then(Sink::anchor))
                .unwrap_or(run_anchor);
            cbuf.clear();
            let (k, lost) = lines.drain(io.can, io.can_dropped, &anchor, &mut cbuf);
            if lost > 0 {
                h.lose(lost);
            }
            out.stats.can_frames += k;
            s.write(&cbuf, k, opts, &mut out.stats, h);
        }
        if finished || now.saturating_sub(last_sync) >= sync_ns {
            let can = csink.iter_mut().map(|(s, _)| s);
            for s in tsink.iter_mut().chain(lsink.iter_mut()).chain(can) {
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
    out.stats.can_log_file = csink.as_ref().and_then(|(s, _)| s.current());
    out.stats.write_errors = h.write_errors();
    out.stats.records_lost = h.records_lost.load(Ordering::Relaxed);
    out.stats.log_degraded = h.degraded();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_or_unwritable_paths_are_refused_by_key() {
        let (dir, file) = crate::test_support::dir_with_file("plain", b"");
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
        // The CAN log's name next to the telemetry, taken by the log.
        let taken = LoggingSection {
            telemetry: Some(dir.path().join("t.bin")),
            log: Some(dir.path().join("can.log")),
            can: true,
            ..Default::default()
        };
        let e = preflight(&taken).unwrap_err().to_string();
        assert!(
            e.contains("logging.can") && e.contains("logging.log"),
            "{e}"
        );
        assert_eq!(
            LoggingSection {
                can: false,
                ..taken.clone()
            }
            .can_log_path(),
            None
        );
        let next_to_log = LoggingSection {
            log: Some(dir.path().join("sub/rt.log")),
            can: true,
            ..Default::default()
        };
        assert_eq!(
            next_to_log.can_log_path(),
            Some(dir.path().join("sub/can.log"))
        );
    }
}
