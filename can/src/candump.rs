//! candump log files (`candump -l` format: `(seconds.micros) iface ID#DATA`).
//!
//! Reading and the line spelling come from the `socketcan` crate's `dump`
//! module (the can-utils grammar: 3 hex digits standard, 8 extended or error
//! frame, `R` remote, `##` CAN FD); this module maps its records onto our
//! frame types and turns every bad line into a typed error naming the line.
//! Logs are a tooling path (recording, replay, inspection with can-utils),
//! not the control tick, so they may allocate.

use crate::frame::RxEvent;
use crate::socketcan_bus::{data_event, error_event, id_of, to_socketcan};
use crate::CanError;
use socketcan::dump::CanDumpRecord;
use socketcan::CanAnyFrame;
use std::io::{BufRead, Read, Write};
use std::path::{Path, PathBuf};

/// SocketCAN `CAN_ERR_FLAG`: marks an error frame's identifier.
const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// One line of a candump log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRecord {
    /// Timestamp, microseconds (candump writes wall-clock time).
    pub t_us: u64,
    /// Interface name.
    pub iface: String,
    /// The frame or error frame.
    pub event: RxEvent,
}

impl LogRecord {
    /// The line in `candump -l` spelling (no newline).
    pub fn to_line(&self) -> Result<String, CanError> {
        let frame = match self.event {
            RxEvent::Frame(f) => CanAnyFrame::Normal(to_socketcan(&f)?),
            RxEvent::Error(e) => {
                let ef = socketcan::CanErrorFrame::new_error(e.class & !CAN_ERR_FLAG, &e.data)
                    .map_err(|_| CanError::InvalidId {
                        raw: e.class,
                        bits: 29,
                    })?;
                CanAnyFrame::Error(ef)
            }
        };
        Ok(CanDumpRecord {
            t_us: self.t_us,
            device: self.iface.clone(),
            frame,
            direction: None,
        }
        .to_string())
    }
}

/// Parses one log line (1-based `line` number for errors).
pub fn parse_line(text: &str, line: usize) -> Result<LogRecord, CanError> {
    let bad = |reason: String| CanError::LogParse { line, reason };
    let mut rdr = socketcan::dump::Reader::from_reader(text.as_bytes());
    let rec = match rdr.next_record() {
        Ok(Some(r)) => r,
        Ok(None) => return Err(bad("empty line".into())),
        Err(e) => return Err(bad(format!("{e} in `{}`", text.trim_end()))),
    };
    let event = match rec.frame {
        CanAnyFrame::Normal(d) => data_event(&d),
        CanAnyFrame::Error(e) => error_event(&e),
        CanAnyFrame::Remote(r) => {
            return Err(bad(format!(
                "remote frame {} is not part of the contract",
                id_of(&r)
            )))
        }
        CanAnyFrame::Fd(f) => {
            return Err(bad(format!(
                "CAN FD frame {} is not part of the contract",
                id_of(&f)
            )))
        }
    };
    Ok(LogRecord {
        t_us: rec.t_us,
        iface: rec.device,
        event,
    })
}

/// Longest line a candump log may hold, bytes (a classical frame's line is
/// under 100); a longer one is refused before it is buffered whole.
pub const MAX_LINE_BYTES: usize = 4096;

/// Streams the records of a candump log, one line at a time (no line is
/// buffered beyond [`MAX_LINE_BYTES`]); blank lines are skipped and the
/// first bad line is an error naming it, after which the stream ends.
#[derive(Debug)]
pub struct LogReader<R> {
    rdr: R,
    line: usize,
    buf: Vec<u8>,
    done: bool,
}

impl<R: BufRead> LogReader<R> {
    /// Reads records from `rdr`.
    pub fn new(rdr: R) -> Self {
        Self {
            rdr,
            line: 0,
            buf: Vec::with_capacity(128),
            done: false,
        }
    }

    /// The next line and its 1-based number; `None` at the end.
    fn next_line(&mut self) -> Result<Option<(&str, usize)>, CanError> {
        self.buf.clear();
        self.line += 1;
        let line = self.line;
        let bad = |reason: String| CanError::LogParse { line, reason };
        let limit = MAX_LINE_BYTES as u64 + 1;
        let n = (&mut self.rdr)
            .take(limit)
            .read_until(b'\n', &mut self.buf)
            .map_err(|e| bad(e.to_string()))?;
        if n == 0 {
            return Ok(None);
        }
        if self.buf.last() == Some(&b'\n') {
            self.buf.pop();
        }
        if self.buf.len() > MAX_LINE_BYTES {
            return Err(bad(format!(
                "line longer than {MAX_LINE_BYTES} bytes (MAX_LINE_BYTES)"
            )));
        }
        std::str::from_utf8(&self.buf)
            .map(|text| Some((text, line)))
            .map_err(|e| bad(format!("not UTF-8 text: {e}")))
    }
}

impl<R: BufRead> Iterator for LogReader<R> {
    type Item = Result<LogRecord, CanError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let item = match self.next_line() {
                Ok(None) => None,
                Ok(Some((text, _))) if text.trim().is_empty() => continue,
                Ok(Some((text, line))) => Some(parse_line(text, line)),
                Err(e) => Some(Err(e)),
            };
            self.done = !matches!(item, Some(Ok(_)));
            return item;
        }
        None
    }
}

/// Reads a whole candump log; blank lines are skipped, the first bad line
/// is an error naming it.
pub fn read_log(reader: impl BufRead) -> Result<Vec<LogRecord>, CanError> {
    LogReader::new(reader).collect()
}

/// Opens a candump log file for streaming.
pub fn open_log_file(
    path: &Path,
) -> Result<LogReader<std::io::BufReader<std::fs::File>>, CanError> {
    let f = std::fs::File::open(path).map_err(|e| CanError::LogIo {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(LogReader::new(std::io::BufReader::new(f)))
}

/// Reads a candump log file.
pub fn read_log_file(path: &Path) -> Result<Vec<LogRecord>, CanError> {
    open_log_file(path)?.collect()
}

/// Writes records as a candump log, atomically (temp file, then rename,
/// through [`CandumpWriter`]).
pub fn write_log_file(path: &Path, records: &[LogRecord]) -> Result<(), CanError> {
    let mut w = CandumpWriter::create(path)?;
    for r in records {
        if let Err(e) = w.write(r) {
            w.abandon();
            return Err(e);
        }
    }
    w.finish()
}

/// Streams records into a candump log: lines go to a temp file next to the
/// target, and [`CandumpWriter::finish`] syncs and renames it into place, so
/// a reader never sees a half-written log under the final name.
#[derive(Debug)]
pub struct CandumpWriter {
    out: std::io::BufWriter<std::fs::File>,
    tmp: PathBuf,
    path: PathBuf,
}

impl CandumpWriter {
    /// Starts a log that will appear at `path` on `finish`.
    pub fn create(path: &Path) -> Result<Self, CanError> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        let f = std::fs::File::create(&tmp).map_err(|e| CanError::LogIo {
            path: tmp.display().to_string(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            out: std::io::BufWriter::new(f),
            tmp,
            path: path.to_path_buf(),
        })
    }

    fn io(&self, e: std::io::Error) -> CanError {
        CanError::LogIo {
            path: self.path.display().to_string(),
            reason: e.to_string(),
        }
    }

    /// Appends one record.
    pub fn write(&mut self, rec: &LogRecord) -> Result<(), CanError> {
        let line = rec.to_line()?;
        writeln!(self.out, "{line}").map_err(|e| self.io(e))
    }

    /// Flushes, syncs and renames the log into place, then syncs the
    /// folder so that the rename is durable. On failure the temp file is
    /// removed.
    pub fn finish(self) -> Result<(), CanError> {
        let Self { out, tmp, path } = self;
        let io = |e: std::io::Error| CanError::LogIo {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let placed = out
            .into_inner()
            .map_err(|e| e.into_error())
            .and_then(|f| f.sync_all())
            .and_then(|()| std::fs::rename(&tmp, &path));
        if let Err(e) = placed {
            let _ = std::fs::remove_file(&tmp);
            return Err(io(e));
        }
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        std::fs::File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io)
    }

    /// Drops the unfinished log and its temp file.
    pub fn abandon(self) {
        let Self { out, tmp, .. } = self;
        drop(out);
        let _ = std::fs::remove_file(&tmp);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{BusErrorFrame, CanFrame, CanId};

    #[test]
    fn parses_candump_l_lines() {
        let log = "(1436509052.249713) vcan0 120#7B203CF688130000\n\
                   \n\
                   (1436509052.250000) can1 12345678#DEAD\n\
                   (1436509053.000001) vcan0 0B0#\n\
                   (1436509053.000002) vcan0 20000040#0000000000000000\n";
        let r = read_log(log.as_bytes()).unwrap();
        assert_eq!(r.len(), 4);
        assert_eq!(r[0].t_us, 1_436_509_052_249_713);
        assert_eq!(r[0].iface, "vcan0");
        let RxEvent::Frame(f) = r[0].event else {
            panic!()
        };
        assert_eq!(f.id(), CanId::Standard(0x120));
        assert_eq!(f.payload(), [0x7B, 0x20, 0x3C, 0xF6, 0x88, 0x13, 0, 0]);
        let RxEvent::Frame(f) = r[1].event else {
            panic!()
        };
        assert_eq!(
            (f.id(), f.payload()),
            (CanId::Extended(0x1234_5678), &[0xDE, 0xAD][..])
        );
        let RxEvent::Frame(f) = r[2].event else {
            panic!()
        };
        assert_eq!(f.len(), 0);
        assert_eq!(
            r[3].event,
            RxEvent::Error(BusErrorFrame {
                class: 0x40,
                data: [0; 8]
            })
        );
    }

    #[test]
    fn bad_lines_name_the_line() {
        for (bad, what) in [
            ("(1.000000) vcan0 120#7B2\n", "odd hex"),
            ("1.000000 vcan0 120#00\n", "no parentheses"),
            ("(1.000000) vcan0 800#00\n", "11-bit overflow"),
            ("(1.000000) vcan0 120#R\n", "remote"),
            ("(1.000000) vcan0 120##0112233\n", "fd"),
            ("(1.000000) vcan0 120#001122334455667788\n", "9 bytes"),
        ] {
            let text = format!("(0.000001) vcan0 0B0#00\n{bad}");
            let e = read_log(text.as_bytes()).unwrap_err();
            assert!(
                matches!(e, CanError::LogParse { line: 2, .. }),
                "{what}: {e}"
            );
        }
    }

    #[test]
    fn long_and_binary_lines_are_refused_by_line() {
        let long = format!(
            "(0.000001) vcan0 0B0#00\n(1.000000) {} 0B0#00\n",
            "x".repeat(10_000)
        );
        let e = read_log(long.as_bytes()).unwrap_err();
        assert!(matches!(e, CanError::LogParse { line: 2, .. }), "{e}");
        assert!(e.to_string().contains("MAX_LINE_BYTES"), "{e}");
        let bin = b"(0.000001) vcan0 0B0#00\n\xff\xfe(1.0)\n";
        let e = read_log(&bin[..]).unwrap_err();
        assert!(matches!(e, CanError::LogParse { line: 2, .. }), "{e}");
        let mut r = LogReader::new(&b"x\n(0.000001) vcan0 0B0#00\n"[..]);
        assert!(r.next().unwrap().is_err());
        assert!(r.next().is_none(), "the stream ends at the first bad line");
    }

    #[test]
    fn lines_round_trip() {
        let recs = [
            LogRecord {
                t_us: 12_000_345,
                iface: "vcan0".into(),
                event: RxEvent::Frame(CanFrame::new(CanId::Standard(0x0A0), &[0xAB, 1]).unwrap()),
            },
            LogRecord {
                t_us: 1,
                iface: "can1".into(),
                event: RxEvent::Frame(CanFrame::new(CanId::Extended(0x0A0), &[]).unwrap()),
            },
            LogRecord {
                t_us: 2,
                iface: "can1".into(),
                event: RxEvent::Error(BusErrorFrame {
                    class: 0x4,
                    data: [0, 4, 0, 0, 0, 0, 0, 0],
                }),
            },
        ];
        assert_eq!(recs[0].to_line().unwrap(), "(12.000345) vcan0 0A0#AB01");
        assert_eq!(recs[1].to_line().unwrap(), "(0.000001) can1 000000A0#");
        assert_eq!(
            recs[2].to_line().unwrap(),
            "(0.000002) can1 20000004#0004000000000000"
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.log");
        write_log_file(&p, &recs).unwrap();
        assert_eq!(read_log_file(&p).unwrap(), recs);
        let p2 = dir.path().join("y.log");
        let mut w = CandumpWriter::create(&p2).unwrap();
        for r in &recs {
            w.write(r).unwrap();
        }
        assert!(!p2.exists(), "log must appear only on finish");
        w.finish().unwrap();
        assert_eq!(read_log_file(&p2).unwrap(), recs);
    }
}
