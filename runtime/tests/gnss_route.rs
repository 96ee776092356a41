//! GNSS route targets: the gpsd client against a scripted gpsd on TCP
//! (reports, bad and over-long lines, a dropped connection), and the
//! control tick with `route.source = "gnss"` (no fix, stale fix, off route
//! as route faults; the planner's target in use; `NEAT_GnssStatus` sent).

use neat_can::codec::{decode, DriverHeartbeat, VehicleSpeed};
use neat_can::{E2eSender, GnssStatus, RxEvent};
use neat_models::ControllerConfig;
use neat_route::gpsd::MAX_GPSD_LINE_BYTES;
use neat_route::{GeoPoint, RoutePlanner};
use neat_runtime::cell::latest_cell;
use neat_runtime::control::{ControlCore, ControlParams, TickInput};
use neat_runtime::gnss::{GnssFix, GnssLimits};
use neat_runtime::gnss_task::{gnss_task, GnssCounters, GnssTask};
use neat_runtime::rtlog::RtLogger;
use neat_runtime::{Faults, PerceptionResult, State};
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

const MS: u64 = 1_000_000;
const ORIGIN: GeoPoint = GeoPoint {
    lat_deg: 48.0,
    lon_deg: 11.0,
};

/// A straight route north from the origin, a waypoint every 8 m.
fn north_route() -> Vec<GeoPoint> {
    let o = ORIGIN.to_local();
    (0..=12)
        .map(|i| GeoPoint::from_local([o[0] + 8.0 * i as f64, o[1]]))
        .collect()
}

fn tpv(north_m: f64, east_m: f64, track_deg: f64) -> String {
    let o = ORIGIN.to_local();
    let g = GeoPoint::from_local([o[0] + north_m, o[1] + east_m]);
    let time = humantime::format_rfc3339_millis(std::time::SystemTime::now());
    format!(
        "{{\"class\":\"TPV\",\"device\":\"/dev/pts/3\",\"mode\":3,\"time\":\"{time}\",\
         \"lat\":{:.9},\"lon\":{:.9},\"track\":{track_deg},\"speed\":4.0}}\n",
        g.lat_deg, g.lon_deg
    )
}

#[test]
fn gpsd_client_plans_counts_bad_lines_and_reconnects() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let server = std::thread::spawn(move || {
        // First connection: the watch request, then reports and junk, then hang up.
        let (s, _) = listener.accept().unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        let mut watch = String::new();
        r.read_line(&mut watch).unwrap();
        let mut w = s;
        w.write_all(b"{\"class\":\"VERSION\",\"release\":\"3.25\"}\n")
            .unwrap();
        w.write_all(b"{\"class\":\"TPV\",\"mode\":\n").unwrap();
        w.write_all(&vec![b'{'; MAX_GPSD_LINE_BYTES + 100]).unwrap();
        w.write_all(b"\n").unwrap();
        w.write_all(tpv(1.0, 0.0, 0.0).as_bytes()).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        // Hang up (the reader holds a clone of the socket).
        w.shutdown(std::net::Shutdown::Both).unwrap();
        drop((w, r));
        // Second connection: an ATT heading east wins over TPV's track, 30 m off route.
        let (mut s, _) = listener.accept().unwrap();
        s.write_all(b"{\"class\":\"ATT\",\"heading\":90.0}\n")
            .unwrap();
        s.write_all(tpv(20.0, 30.0, 0.0).as_bytes()).unwrap();
        std::thread::sleep(Duration::from_millis(500));
        watch
    });
    let (out, mut fixes) = latest_cell(GnssFix::default());
    let counters = GnssCounters::default();
    let done = AtomicBool::new(false);
    let planner = RoutePlanner::official(&north_route()).unwrap();
    let mut seen = Vec::new();
    std::thread::scope(|s| {
        s.spawn(|| {
            gnss_task(GnssTask {
                addr,
                planner,
                out,
                counters: &counters,
                done: &done,
            })
        });
        let t0 = Instant::now();
        while seen.len() < 2 && t0.elapsed() < Duration::from_secs(20) {
            if fixes.has_new() {
                seen.push(fixes.latest());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        done.store(true, Ordering::SeqCst);
    });
    let watch = server.join().unwrap();
    assert!(
        watch.starts_with("?WATCH={\"enable\":true,\"json\":true}"),
        "{watch}"
    );
    assert_eq!(seen.len(), 2, "fixes published: {seen:?}");
    let a = seen[0];
    assert!(a.usable && a.mode == 3);
    // 1 m north heading north: the waypoint at 8 m is 7 m ahead.
    assert!(
        a.target_m[0].abs() < 0.01 && (a.target_m[1] + 7.0).abs() < 0.01,
        "{a:?}"
    );
    assert!(a.off_route_m < 0.01);
    let b = seen[1];
    // Heading east (ATT), 20 m north and 30 m east of the route start, no
    // waypoint reached: the next one (8 m north) is 12 m to the right and
    // 30 m behind.
    assert!((b.off_route_m - 30.0).abs() < 0.01, "{b:?}");
    assert!(
        (b.target_m[0] - 12.0).abs() < 0.01 && (b.target_m[1] - 30.0).abs() < 0.01,
        "{b:?}"
    );
    assert_eq!(counters.bad_lines.load(Ordering::SeqCst), 1);
    assert_eq!(counters.long_lines.load(Ordering::SeqCst), 1);
    assert_eq!(counters.connects.load(Ordering::SeqCst), 2);
    assert!(counters.disconnects.load(Ordering::SeqCst) >= 1);
}

/// A control core on GNSS: speed and heartbeat over "CAN", no route frames.
struct Rig {
    core: ControlCore,
    speed: E2eSender,
    hb: E2eSender,
    tick: u64,
}

impl Rig {
    fn new() -> Self {
        let mut core = ControlCore::new(ControlParams::default(), &ControllerConfig::default(), 0);
        core.enable_gnss(GnssLimits {
            max_fix_age_ns: 500 * MS,
            max_off_route_m: 10.0,
        });
        Self {
            core,
            speed: E2eSender::default(),
            hb: E2eSender::default(),
            tick: 0,
        }
    }

    /// One 50 ms tick at `t`, with `fix` (if any) as the latest fix.
    /// Returns the faults and the GNSS status frame, if one was sent.
    fn tick(&mut self, t: u64, fix: Option<GnssFix>, engage: bool) -> (Faults, Option<GnssStatus>) {
        let link = self.core.link_mut();
        let f = self.speed.protect(&VehicleSpeed {
            speed_mps: 3.0,
            yaw_rate_radps: 0.0,
        });
        link.on_event(Ok(RxEvent::Frame(f.unwrap())), t);
        let h = DriverHeartbeat {
            engage_request: engage,
            ..Default::default()
        };
        link.on_event(Ok(RxEvent::Frame(self.hb.protect(&h).unwrap())), t);
        if let Some(f) = fix {
            self.core.set_gnss_fix(f);
        }
        let wps = [[0.0, -3.0], [0.0, -6.0], [0.0, -9.0], [0.0, -12.0]];
        let input = TickInput {
            tick: self.tick,
            deadline_ns: t,
            woke_ns: t,
            overran: false,
            perception: PerceptionResult::new(self.tick + 1, t - 10 * MS, t - 5 * MS, &wps, false),
            perception_read_ns: t,
            shutdown: false,
            tx_overflow: false,
            task_failed: false,
        };
        self.tick += 1;
        let d = AtomicU64::new(0);
        let mut log = RtLogger::disabled(&d);
        let (frames, rec) = self.core.tick(&input, &mut || t, &mut log);
        let status = frames
            .iter()
            .find(|f| f.id().raw() == 0x330)
            .map(|f| decode::<GnssStatus>(f).unwrap().0);
        (rec.faults, status)
    }
}

fn fix(seq: u64, fix_ns: u64, off_route_m: f32) -> GnssFix {
    GnssFix {
        seq,
        fix_ns,
        mode: 3,
        usable: true,
        target_m: [0.5, -8.0],
        off_route_m,
    }
}

#[test]
fn gnss_faults_stop_the_vehicle_through_the_route_bits() {
    let mut r = Rig::new();
    // No fix: route_timeout (no route frame is needed or looked at).
    let mut t = 50 * MS;
    let (f, st) = r.tick(t, None, false);
    assert!(f.contains(Faults::ROUTE_TIMEOUT), "{f}");
    assert!(st.unwrap().no_fix);
    t += 50 * MS;
    let (_, st) = r.tick(t, None, false);
    assert!(st.is_none(), "status frames go out every second tick");
    // Fresh fixes on route: no route fault, engaged (the request pressed
    // once healthy), the planner's target in use.
    for i in 0..20 {
        t += 50 * MS;
        let (f, st) = r.tick(t, Some(fix(t, t - 20 * MS, 1.5)), i >= 10);
        assert!(
            !f.contains(Faults::ROUTE_TIMEOUT) && !f.contains(Faults::ROUTE_INVALID),
            "{f}"
        );
        if let Some(s) = st {
            assert!(!s.no_fix && !s.fix_stale && !s.off_route);
            assert_eq!((s.fix_mode, s.fix_age_ms), (3, 20));
            assert!((s.dist_to_route_m - 1.5).abs() < 0.01);
        }
    }
    assert_eq!(r.core.state(), State::Engaged);
    assert_eq!(r.core.ego_inputs().target_m, [0.5, -8.0]);
    // The fix stops coming: stale after 500 ms, a safe stop.
    let last_fix_ns = t - 20 * MS;
    let mut stale_at = None;
    for _ in 0..20 {
        t += 50 * MS;
        let (f, st) = r.tick(t, None, true);
        if f.contains(Faults::ROUTE_TIMEOUT) && stale_at.is_none() {
            stale_at = Some(t);
        }
        if let (Some(s), Some(_)) = (st, stale_at) {
            assert!(s.fix_stale && !s.no_fix);
        }
    }
    let stale_at = stale_at.expect("a stale fix is a route fault");
    assert!(stale_at - last_fix_ns > 500 * MS && stale_at - last_fix_ns <= 550 * MS);
    assert_eq!(r.core.state(), State::SafeStop);
    // Off route: route_invalid.
    let mut r = Rig::new();
    let t = 100 * MS;
    let (f, st) = r.tick(t, Some(fix(1, t, 12.0)), false);
    assert!(
        f.contains(Faults::ROUTE_INVALID) && !f.contains(Faults::ROUTE_TIMEOUT),
        "{f}"
    );
    assert!(st.unwrap().off_route);
}

#[test]
fn can_mode_sends_no_gnss_status() {
    let mut core = ControlCore::new(ControlParams::default(), &ControllerConfig::default(), 0);
    let d = AtomicU64::new(0);
    let mut log = RtLogger::disabled(&d);
    for tick in 0..4u64 {
        let t = (tick + 1) * 50 * MS;
        let input = TickInput {
            tick,
            deadline_ns: t,
            woke_ns: t,
            overran: false,
            perception: PerceptionResult::NONE,
            perception_read_ns: t,
            shutdown: false,
            tx_overflow: false,
            task_failed: false,
        };
        let (frames, rec) = core.tick(&input, &mut || t, &mut log);
        assert!(frames.iter().all(|f| f.id().raw() != 0x330));
        // Without route frames the CAN route target is missing.
        assert!(rec.faults.contains(Faults::ROUTE_TIMEOUT));
    }
}
