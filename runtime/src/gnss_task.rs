//! The GNSS task: a gpsd client on its own thread. It connects to gpsd
//! (TCP, `route.gpsd`), asks for JSON reports (`?WATCH`), reads TPV and ATT
//! reports, runs the route planner on each fix and publishes a [`GnssFix`]
//! through a latest-value cell. Lines are bounded in length; a bad line is
//! counted and skipped; a lost connection is counted and retried. The
//! control thread never waits on it: it reads the cell each tick.
//!
//! Written on `std::net` (blocking reads with a timeout): gpsd sends a few
//! short lines per second, and a thread of its own keeps the network off
//! the CAN I/O task's reactor.

use crate::cell::Publisher;
use crate::gnss::GnssFix;
use crate::rt::monotonic_ns;
use neat_route::gpsd::{parse_report, Report, MAX_GPSD_LINE_BYTES, WATCH_REQUEST};
use neat_route::{target_point, GeoPoint, LocalPoint, RoutePlanner};
use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, SystemTime};

/// How long to wait before reconnecting to gpsd.
pub const GPSD_RETRY: Duration = Duration::from_millis(500);
/// Read timeout on the gpsd socket (how often the stop flag is looked at).
const READ_POLL: Duration = Duration::from_millis(100);
/// An ATT heading older than this is not used; TPV's track is used instead.
const ATT_MAX_AGE_NS: u64 = 1_000_000_000;

/// Counters of the GNSS task (read by the run summary).
#[derive(Debug, Default)]
pub struct GnssCounters {
    /// TPV reports read.
    pub tpv: AtomicU64,
    /// Fixes published with a planned target.
    pub fixes: AtomicU64,
    /// Lines that were not valid reports (bad JSON, bad time).
    pub bad_lines: AtomicU64,
    /// Lines over [`MAX_GPSD_LINE_BYTES`] (dropped whole).
    pub long_lines: AtomicU64,
    /// Connections made (the first included).
    pub connects: AtomicU64,
    /// Connection attempts that failed or connections that were lost.
    pub disconnects: AtomicU64,
}

/// What the GNSS task needs.
pub struct GnssTask<'a> {
    /// gpsd address, `host:port`.
    pub addr: String,
    /// The route's planner.
    pub planner: RoutePlanner,
    /// Where fixes go.
    pub out: Publisher<GnssFix>,
    /// Counters.
    pub counters: &'a GnssCounters,
    /// Ends the task.
    pub done: &'a AtomicBool,
}

/// The last TPV with a position: what a later heading re-plans.
#[derive(Clone, Copy)]
struct LastPosition {
    pos: LocalPoint,
    next: LocalPoint,
    read_ns: u64,
    fix: GnssFix,
}

/// Turns reports into fixes: the planner, the newest heading and the newest
/// position. gpsd reports one epoch's position (TPV) and heading (ATT, from
/// a true-heading sentence such as HDT) as separate reports in the order
/// the receiver's sentences came, so the target is planned from the newest
/// of each: a TPV takes the newest heading, and an ATT after it re-plans
/// that TPV's target with the new heading.
struct Planning {
    planner: RoutePlanner,
    heading: Option<(f64, u64)>,
    last: Option<LastPosition>,
    seq: u64,
}

impl Planning {
    fn new(planner: RoutePlanner) -> Self {
        Self {
            planner,
            heading: None,
            last: None,
            seq: 0,
        }
    }

    /// A fix from a TPV read at `read_ns` (monotonic) / `read_utc`.
    fn on_tpv(&mut self, t: &neat_route::gpsd::Tpv, read_ns: u64, read_utc: SystemTime) -> GnssFix {
        // The fix time in the monotonic clock: its UTC age when it reached us.
        let late_ns = t
            .time
            .and_then(|ft| read_utc.duration_since(ft).ok())
            .map_or(0, |d| d.as_nanos().min(u128::from(u64::MAX)) as u64);
        self.seq += 1;
        let mut fix = GnssFix {
            seq: self.seq,
            fix_ns: read_ns.saturating_sub(late_ns),
            mode: t.mode,
            ..Default::default()
        };
        self.last = None;
        let (Some(lat), Some(lon)) = (t.lat_deg, t.lon_deg) else {
            return fix;
        };
        let geo = GeoPoint {
            lat_deg: lat,
            lon_deg: lon,
        };
        if t.mode < 2 || !geo.is_valid() {
            return fix;
        }
        let pos = geo.to_local();
        let next = self.planner.run_step(pos);
        fix.off_route_m = self.planner.distance_to_route_m(pos) as f32;
        let heading_deg = match self.heading {
            Some((h, at)) if read_ns.saturating_sub(at) <= ATT_MAX_AGE_NS => Some(h),
            _ => t.track_deg,
        };
        if let Some(h) = heading_deg {
            plan(&mut fix, pos, h, next);
        }
        self.last = Some(LastPosition {
            pos,
            next,
            read_ns,
            fix,
        });
        fix
    }

    /// Takes an ATT heading read at `read_ns`; returns the last TPV's fix
    /// re-planned with it (when that TPV is at most [`ATT_MAX_AGE_NS`] old),
    /// and whether that fix had no planned target before.
    fn on_heading(&mut self, heading_deg: f64, read_ns: u64) -> Option<(GnssFix, bool)> {
        self.heading = Some((heading_deg, read_ns));
        let last = self.last.as_mut()?;
        if read_ns.saturating_sub(last.read_ns) > ATT_MAX_AGE_NS {
            return None;
        }
        let was_usable = last.fix.usable;
        self.seq += 1;
        last.fix.seq = self.seq;
        plan(&mut last.fix, last.pos, heading_deg, last.next);
        Some((last.fix, last.fix.usable && !was_usable))
    }
}

/// Plans `fix`'s target: waypoint `next` seen from `pos` with compass
/// heading `heading_deg`.
fn plan(fix: &mut GnssFix, pos: LocalPoint, heading_deg: f64, next: LocalPoint) {
    let tp = target_point(pos, heading_deg.to_radians(), next);
    fix.target_m = [tp[0] as f32, tp[1] as f32];
    fix.usable = fix.target_m.iter().all(|v| v.is_finite());
}

/// The GNSS task's per-report path: bytes from gpsd in, fixes out. Lines
/// are bounded ([`MAX_GPSD_LINE_BYTES`]), reports parsed and planned, every
/// TPV (and every ATT that re-plans one) published. Allocates nothing per
/// report once built (a bad line's error text aside, which is counted and
/// dropped).
pub struct GnssReports {
    lines: LineReader,
    planning: Planning,
}

impl GnssReports {
    /// Reports planned on `planner`'s route.
    pub fn new(planner: RoutePlanner) -> Self {
        Self {
            lines: LineReader::new(),
            planning: Planning::new(planner),
        }
    }

    /// Starts over on a new connection: forgets an unfinished line and the
    /// last position (the route's progress is kept).
    pub fn reset(&mut self) {
        self.lines.reset();
        self.planning.last = None;
    }

    /// Handles `data` read from gpsd at `read_ns` (monotonic) / `read_utc`.
    pub fn feed(
        &mut self,
        data: &[u8],
        read_ns: u64,
        read_utc: SystemTime,
        out: &mut Publisher<GnssFix>,
        counters: &GnssCounters,
    ) {
        let planning = &mut self.planning;
        self.lines.feed(data, &counters.long_lines, |line| {
            let report = std::str::from_utf8(line)
                .ok()
                .map(|s| parse_report(s.trim_end_matches('\r')));
            match report {
                Some(Ok(Report::Tpv(t))) => {
                    counters.tpv.fetch_add(1, Ordering::Relaxed);
                    let fix = planning.on_tpv(&t, read_ns, read_utc);
                    if fix.usable {
                        counters.fixes.fetch_add(1, Ordering::Relaxed);
                    }
                    out.publish(fix);
                }
                Some(Ok(Report::Att(a))) => {
                    if let Some((fix, planned_now)) =
                        a.heading_deg.and_then(|h| planning.on_heading(h, read_ns))
                    {
                        if planned_now {
                            counters.fixes.fetch_add(1, Ordering::Relaxed);
                        }
                        out.publish(fix);
                    }
                }
                Some(Ok(Report::Other)) => {}
                Some(Err(_)) | None => {
                    counters.bad_lines.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
    }
}

/// Splits `buf` into lines, bounded in length. Returns the complete lines
/// through `f` and keeps the unfinished tail.
struct LineReader {
    buf: Vec<u8>,
    /// Dropping the rest of an over-long line.
    skipping: bool,
}

impl LineReader {
    fn new() -> Self {
        Self {
            buf: Vec::with_capacity(MAX_GPSD_LINE_BYTES),
            skipping: false,
        }
    }

    fn reset(&mut self) {
        self.buf.clear();
        self.skipping = false;
    }

    fn feed(&mut self, data: &[u8], long_lines: &AtomicU64, mut f: impl FnMut(&[u8])) {
        for chunk in data.split_inclusive(|&b| b == b'\n') {
            let complete = chunk.last() == Some(&b'\n');
            let body = if complete {
                &chunk[..chunk.len() - 1]
            } else {
                chunk
            };
            if !self.skipping {
                if self.buf.len() + body.len() > MAX_GPSD_LINE_BYTES {
                    long_lines.fetch_add(1, Ordering::Relaxed);
                    self.buf.clear();
                    self.skipping = true;
                } else {
                    self.buf.extend_from_slice(body);
                }
            }
            if complete {
                if !self.skipping {
                    f(&self.buf);
                }
                self.buf.clear();
                self.skipping = false;
            }
        }
    }
}

fn connect(addr: &str) -> std::io::Result<TcpStream> {
    let mut last = std::io::Error::new(std::io::ErrorKind::NotFound, "no address");
    for a in addr.to_socket_addrs()? {
        match TcpStream::connect_timeout(&a, Duration::from_secs(1)) {
            Ok(s) => return Ok(s),
            Err(e) => last = e,
        }
    }
    Err(last)
}

/// Runs until `done`: connect, watch, read, plan, publish; reconnects
/// after [`GPSD_RETRY`] when the connection fails or ends.
pub fn gnss_task(task: GnssTask<'_>) {
    let GnssTask {
        addr,
        planner,
        mut out,
        counters,
        done,
    } = task;
    let mut reports = GnssReports::new(planner);
    let mut chunk = [0u8; 4096];
    let mut warned = false;
    while !done.load(Ordering::SeqCst) {
        let stream = connect(&addr).and_then(|mut s| {
            s.set_read_timeout(Some(READ_POLL))?;
            s.write_all(WATCH_REQUEST)?;
            Ok(s)
        });
        let mut stream = match stream {
            Ok(s) => {
                counters.connects.fetch_add(1, Ordering::Relaxed);
                tracing::info!(gpsd = %addr, "connected to gpsd");
                warned = false;
                s
            }
            Err(e) => {
                counters.disconnects.fetch_add(1, Ordering::Relaxed);
                if !warned {
                    tracing::warn!(gpsd = %addr, error = %e, "cannot reach gpsd; retrying");
                    warned = true;
                }
                sleep_unless_done(done, GPSD_RETRY);
                continue;
            }
        };
        reports.reset();
        while !done.load(Ordering::SeqCst) {
            let n = match stream.read(&mut chunk) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    continue
                }
                Err(_) => break,
            };
            let read_ns = monotonic_ns();
            let read_utc = SystemTime::now();
            reports.feed(&chunk[..n], read_ns, read_utc, &mut out, counters);
        }
        if !done.load(Ordering::SeqCst) {
            counters.disconnects.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(gpsd = %addr, "gpsd connection ended; reconnecting");
            sleep_unless_done(done, GPSD_RETRY);
        }
    }
}

fn sleep_unless_done(done: &AtomicBool, total: Duration) {
    let step = Duration::from_millis(20);
    let mut left = total;
    while !left.is_zero() && !done.load(Ordering::SeqCst) {
        let d = left.min(step);
        std::thread::sleep(d);
        left -= d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_bounded_and_split_across_reads() {
        let long = AtomicU64::new(0);
        let mut r = LineReader::new();
        let mut got: Vec<Vec<u8>> = Vec::new();
        r.feed(b"ab", &long, |l| got.push(l.to_vec()));
        r.feed(b"c\nde\n", &long, |l| got.push(l.to_vec()));
        assert_eq!(got, vec![b"abc".to_vec(), b"de".to_vec()]);
        let big = vec![b'x'; MAX_GPSD_LINE_BYTES + 1];
        got.clear();
        r.feed(&big, &long, |l| got.push(l.to_vec()));
        r.feed(b"yy\nok\n", &long, |l| got.push(l.to_vec()));
        assert_eq!(got, vec![b"ok".to_vec()]);
        assert_eq!(long.load(Ordering::Relaxed), 1);
    }
}
