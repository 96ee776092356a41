//! The straight closed loop of `tests/vcan_hil.rs` in simulated time, once
//! with the vehicle's CAN route target and once with the target planned from
//! GNSS: the plant's NMEA (GGA, RMC, HDT) read back as gpsd reports it (a TPV
//! per epoch, then the ATT of the HDT sentence) into the GNSS task's report
//! path and planner, the control core on the plant's frames. Both must hold
//! the CAN-target run's lateral bounds (`check_straight_tracking` there).
//!
//! No real time, no gpsd, no bus: the same drive every run, so the
//! difference between the two targets is the planner's alone.

use neat_can::codec::RuntimeState;
use neat_can::RxEvent;
use neat_plant::can::{NodeConfig, NodeControls, VehicleNode, MSG_ROUTE_TARGET};
use neat_plant::{Plant, PlantConfig, Route, VehicleParams};
use neat_route::RoutePlanner;
use neat_runtime::cell::latest_cell;
use neat_runtime::config::RuntimeConfig;
use neat_runtime::control::{ControlCore, TickInput};
use neat_runtime::gnss::{GnssFix, GnssLimits};
use neat_runtime::gnss_task::{GnssCounters, GnssReports};
use neat_runtime::rtlog::RtLogger;
use neat_runtime::{PerceptionResult, State};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

const MS: u64 = 1_000_000;
/// Control period, plant poll period and NMEA period of the HIL bench.
const TICK_NS: u64 = 50 * MS;
const POLL_NS: u64 = 5 * MS;
const FIX_NS: u64 = 100 * MS;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Target {
    /// `NEAT_RouteTarget` from the vehicle.
    Can,
    /// Planned from GNSS on a route file with points every `spacing_m`;
    /// `att_first`: the heading report comes before the position report.
    Gnss {
        spacing_m: f64,
        att_first: bool,
        delay_ns: u64,
    },
}

/// Degrees of an NMEA `ddmm.mmmmm` / `dddmm.mmmmm` field.
fn nmea_deg(field: &str, hemi: &str, deg_digits: usize) -> f64 {
    let d: f64 = field[..deg_digits].parse().expect("degrees");
    let m: f64 = field[deg_digits..].parse().expect("minutes");
    let v = d + m / 60.0;
    if hemi == "S" || hemi == "W" {
        -v
    } else {
        v
    }
}

/// gpsd's reports of one NMEA burst: a TPV (GGA position, RMC track, the
/// burst's time) and an ATT (HDT heading), in gpsd's order or reversed.
fn gpsd_reports(burst: &str, utc: SystemTime, att_first: bool) -> String {
    let (mut lat, mut lon, mut track, mut heading) = (0.0, 0.0, 0.0, 0.0);
    for l in burst.lines() {
        let body = l.trim_start_matches('$').split('*').next().expect("body");
        let f: Vec<&str> = body.split(',').collect();
        match f[0] {
            "GPGGA" => {
                lat = nmea_deg(f[2], f[3], 2);
                lon = nmea_deg(f[4], f[5], 3);
            }
            "GPRMC" => track = f[8].parse().expect("track"),
            "GPHDT" => heading = f[1].parse().expect("heading"),
            _ => {}
        }
    }
    // The drive lies in the first day of the epoch: UTC is the time of day.
    let ms = utc
        .duration_since(UNIX_EPOCH)
        .expect("after the epoch")
        .as_millis();
    assert!(ms < 86_400_000, "the drive fits the first day of the epoch");
    let time = format!(
        "1970-01-01T{:02}:{:02}:{:02}.{:03}Z",
        ms / 3_600_000,
        ms / 60_000 % 60,
        ms / 1000 % 60,
        ms % 1000
    );
    let tpv = format!(
        "{{\"class\":\"TPV\",\"device\":\"/dev/pts/0\",\"mode\":3,\"time\":\"{time}\",\
         \"lat\":{lat:.9},\"lon\":{lon:.9},\"alt\":500.0,\"track\":{track:.4},\"speed\":5.0}}\n"
    );
    let att = format!("{{\"class\":\"ATT\",\"device\":\"/dev/pts/0\",\"heading\":{heading:.3}}}\n");
    if att_first {
        att + &tpv
    } else {
        tpv + &att
    }
}

/// What a drive shows (the figures of `check_straight_tracking`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tracking {
    max_all_m: f64,
    overshoot_m: f64,
    max_late_m: f64,
    rms_late_m: f64,
    n_late: usize,
    progress_m: f64,
    /// Nearest and farthest target point used while driving, m.
    target_range_m: (f32, f32),
}

/// 330 ticks on `straight:200` from `start_m` right of the route.
fn drive(target: Target, start_m: f64) -> Tracking {
    let route = Route::parse_spec("straight:200").expect("route");
    let mut plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        route,
        None,
    )
    .expect("plant");
    let mut st = *plant.state();
    st.position_m.x += start_m;
    plant.set_state(st);
    let dir = tempfile::tempdir().expect("temp dir");
    let mut gnss = match target {
        Target::Gnss { spacing_m, .. } => {
            let p = dir.path().join("route.geojson");
            std::fs::write(
                &p,
                neat_plant::nmea::route_geojson(plant.route(), spacing_m),
            )
            .expect("write route");
            let points = neat_route::read_route_file(&p).expect("read route");
            let planner = RoutePlanner::official(&points).expect("planner");
            let (out, sub) = latest_cell(GnssFix::default());
            Some((
                GnssReports::new(planner),
                out,
                sub,
                GnssCounters::default(),
                std::collections::VecDeque::new(),
            ))
        }
        Target::Can => None,
    };
    let start_ns = 1_000_000_000u64;
    let mut node = VehicleNode::new(plant, NodeConfig::default(), start_ns / 1000);
    let controls = NodeControls::default();
    let mut cfg = RuntimeConfig::default();
    cfg.inputs.max_consecutive_errors = 1;
    let mut core = ControlCore::new(
        cfg.control_params(),
        &neat_models::ControllerConfig::default(),
        start_ns,
    );
    if gnss.is_some() {
        NodeControls::set(&controls.mute, MSG_ROUTE_TARGET, true);
        core.enable_gnss(GnssLimits {
            max_fix_age_ns: 1000 * MS,
            max_off_route_m: 10.0,
        });
    }
    let dropped = AtomicU64::new(0);
    let mut log = RtLogger::disabled(&dropped);
    let mut samples: Vec<(u64, f64, f64)> = Vec::new();
    let mut engaged_at = None;
    let mut target_range_m = (f32::INFINITY, 0.0f32);
    let mut tick = 0u64;
    let mut t = start_ns;
    let end = start_ns + 330 * TICK_NS;
    while t < end {
        t += POLL_NS;
        let mut frames = Vec::new();
        node.poll(t / 1000, &controls, |f| {
            frames.push(*f);
            Ok(())
        });
        for f in frames {
            core.link_mut().on_event(Ok(RxEvent::Frame(f)), t);
        }
        let tr = node.plant().tracking();
        samples.push((t, tr.lateral_error_m, tr.progress_m));
        if engaged_at.is_none()
            && node
                .last_command()
                .is_some_and(|c| c.state == RuntimeState::Engaged)
        {
            engaged_at = Some(t);
        }
        if let (
            Some((reports, out, sub, counters, delayed)),
            Target::Gnss {
                att_first,
                delay_ns,
                ..
            },
        ) = (gnss.as_mut(), target)
        {
            if (t - start_ns).is_multiple_of(FIX_NS) {
                let utc = UNIX_EPOCH + Duration::from_nanos(t);
                let mut burst = String::new();
                neat_plant::nmea::write_fix(&mut burst, node.plant().state(), utc);
                let lines = gpsd_reports(&burst, utc, att_first);
                reports.feed(lines.as_bytes(), t, utc, out, counters);
                delayed.push_back((t + delay_ns, sub.latest()));
            }
            while let Some((_, fix)) = delayed.front().filter(|(at, _)| *at <= t) {
                core.set_gnss_fix(*fix);
                delayed.pop_front();
            }
        }
        if (t - start_ns).is_multiple_of(TICK_NS) {
            if core.state() == State::Standby {
                controls.engage_request.store(true, Ordering::SeqCst);
            }
            let sc = node.plant().scripted();
            let input = TickInput {
                tick,
                deadline_ns: t,
                woke_ns: t,
                overran: false,
                perception: PerceptionResult::new(tick + 1, t, t, &sc.waypoints, false),
                perception_read_ns: t,
                shutdown: false,
                tx_overflow: false,
                task_failed: false,
            };
            tick += 1;
            let (out, _) = core.tick(&input, &mut || t, &mut log);
            for f in &out {
                node.receive(f, t / 1000);
            }
            if engaged_at.is_some() {
                let [x, y] = core.ego_inputs().target_m;
                let d = x.hypot(y);
                target_range_m = (target_range_m.0.min(d), target_range_m.1.max(d));
            }
        }
    }
    let t0 = engaged_at.expect("the runtime engaged");
    let lateral = |from_s: f64| -> Vec<f64> {
        samples
            .iter()
            .filter(|s| s.0 >= t0 + (from_s * 1e9) as u64 && s.2 < 190.0)
            .map(|s| s.1)
            .collect()
    };
    let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let (all, late) = (lateral(0.0), lateral(10.0));
    Tracking {
        max_all_m: max_abs(&all),
        overshoot_m: samples.iter().fold(0.0f64, |m, s| m.max(-s.1)),
        max_late_m: max_abs(&late),
        rms_late_m: (late.iter().map(|v| v * v).sum::<f64>() / late.len().max(1) as f64).sqrt(),
        n_late: late.len(),
        progress_m: samples.last().map_or(0.0, |s| s.2),
        target_range_m,
    }
}

/// The bounds of `check_straight_tracking` in `tests/vcan_hil.rs`.
fn check_straight_tracking(what: &str, start_m: f64, o: &Tracking) {
    eprintln!(
        "{what}: |lateral| max {:.3} m, overshoot {:.3} m, from 10 s after engaging max {:.3} m rms {:.3} m ({} samples); progress {:.1} m; target point {:.1} to {:.1} m away",
        o.max_all_m, o.overshoot_m, o.max_late_m, o.rms_late_m, o.n_late, o.progress_m,
        o.target_range_m.0, o.target_range_m.1
    );
    assert!(o.n_late >= 200, "{what}: {} samples after 10 s", o.n_late);
    assert!(
        o.max_all_m <= start_m + 0.05,
        "{what}: max |lateral| {} m",
        o.max_all_m
    );
    assert!(
        o.overshoot_m <= 0.35,
        "{what}: overshoot {} m",
        o.overshoot_m
    );
    assert!(
        o.max_late_m <= 0.2,
        "{what}: |lateral| after 10 s {} m",
        o.max_late_m
    );
    assert!(o.progress_m > 40.0, "{what}: progress {} m", o.progress_m);
}

/// The heading of an epoch reaches the planner with its position, whatever
/// the order of gpsd's reports, and the GNSS run holds the CAN-target run's
/// bounds: on a route file with a point every 8 m (the target 4 to 12 m
/// ahead, where the CAN target is always 8 m ahead) with fixes on time, and
/// on the route as the official agent gets it (points up to 50 m apart)
/// also with fixes 200 ms late.
#[test]
fn gnss_target_holds_the_can_target_bounds() {
    let start_m = 0.5;
    let can = drive(Target::Can, start_m);
    check_straight_tracking("CAN target", start_m, &can);
    let gnss = |spacing_m, att_first, delay_ms: u64| {
        drive(
            Target::Gnss {
                spacing_m,
                att_first,
                delay_ns: delay_ms * MS,
            },
            start_m,
        )
    };
    let dense = gnss(8.0, false, 0);
    check_straight_tracking("GNSS target, a point every 8 m", start_m, &dense);
    assert_eq!(
        dense,
        gnss(8.0, true, 0),
        "the order of gpsd's position and heading reports changes the drive"
    );
    let official = neat_plant::nmea::OFFICIAL_ROUTE_SPACING_M;
    for delay_ms in [0, 200] {
        let o = gnss(official, false, delay_ms);
        let what = format!("GNSS target, points {official} m apart, fixes {delay_ms} ms late");
        check_straight_tracking(&what, start_m, &o);
    }
}
