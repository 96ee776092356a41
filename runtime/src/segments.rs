//! The files of one recorded stream: run-file names, the newest-file link,
//! rotation at the size cap and pruning to `logging.keep_files`
//! ([`crate::recorder`] drives it).

use crate::framing::{ClockAnchor, RunHeader, FORMAT_VERSION};
use crate::recorder::{Health, RecorderStats, RecordingOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes a file's preamble (magic and run header) into a buffer.
pub(crate) type Preamble = fn(&RunHeader, &mut Vec<u8>);

pub(crate) fn parent_dir(p: &Path) -> PathBuf {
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
pub(crate) struct Sink {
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
    write_preamble: Preamble,
    /// Clocks of the open segment's run header.
    anchor: Option<ClockAnchor>,
    scratch: Vec<u8>,
}

impl Sink {
    /// A stream of files for the configured path `configured`.
    pub(crate) fn new(
        configured: &Path,
        run_started_realtime_ns: u64,
        write_preamble: Preamble,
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
            anchor: None,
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
        self.anchor = Some(header.anchor);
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
    pub(crate) fn write(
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
    pub(crate) fn sync(&mut self, st: &mut RecorderStats, h: &Health) {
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

    /// The file written now.
    pub(crate) fn current(&self) -> Option<PathBuf> {
        self.file.as_ref().map(|(_, p)| p.clone())
    }

    /// The run header's clocks of the file written now (`None` before the
    /// first file opened).
    pub(crate) fn anchor(&self) -> Option<ClockAnchor> {
        self.anchor
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::{self, TickRecord};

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
        let (_dir, link) = crate::test_support::dir_with_file("t.bin", b"an older run");
        let opts = RecordingOptions {
            sync_period_ms: 1000,
            max_bytes: 600,
            keep_files: 3,
            can_log: None,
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
}
