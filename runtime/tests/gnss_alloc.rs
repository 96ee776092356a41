//! Counting-allocator proof for the GNSS task's per-report path (bytes from
//! gpsd split into bounded lines, TPV / ATT / SKY reports parsed, the planner
//! stepped, the target planned and published): nothing allocated per report
//! after construction, over 1000 epochs of gpsd output.

use neat_route::{GeoPoint, RoutePlanner};
use neat_runtime::cell::latest_cell;
use neat_runtime::gnss::GnssFix;
use neat_runtime::gnss_task::{GnssCounters, GnssReports};
use std::sync::atomic::Ordering;
use std::time::{Duration, UNIX_EPOCH};

use neat_alloc_counter::set_counting;

#[global_allocator]
static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;

const EPOCHS: usize = 1000;

/// One epoch of gpsd output for a vehicle `north_m` up a route heading
/// north: TPV, ATT and SKY (satellites), as gpsd writes them.
fn epoch(origin: [f64; 2], i: usize) -> Vec<u8> {
    let north_m = 0.5 * i as f64;
    let g = GeoPoint::from_local([origin[0] + north_m, origin[1] + 0.3]);
    let utc = UNIX_EPOCH + Duration::from_millis(1_797_566_820_000 + 100 * i as u64);
    let time = humantime::format_rfc3339_millis(utc);
    format!(
        "{{\"class\":\"TPV\",\"device\":\"/dev/pts/0\",\"mode\":3,\"time\":\"{time}\",\
         \"ept\":0.005,\"lat\":{:.9},\"lon\":{:.9},\"alt\":500.000,\"track\":0.5000,\
         \"speed\":5.000,\"climb\":0.000}}\n\
         {{\"class\":\"ATT\",\"device\":\"/dev/pts/0\",\"heading\":{:.3}}}\n\
         {{\"class\":\"SKY\",\"device\":\"/dev/pts/0\",\"hdop\":0.80,\"satellites\":[\
         {{\"PRN\":5,\"el\":40.0,\"az\":120.0,\"ss\":38.0,\"used\":true}},\
         {{\"PRN\":12,\"el\":22.0,\"az\":300.0,\"ss\":31.0,\"used\":true}}]}}\n",
        g.lat_deg,
        g.lon_deg,
        0.25 * (i % 4) as f64
    )
    .into_bytes()
}

#[test]
fn gnss_report_path_allocates_nothing_per_report() {
    let origin = GeoPoint {
        lat_deg: 48.0,
        lon_deg: 11.0,
    }
    .to_local();
    // A route north, a waypoint every 8 m, longer than the drive.
    let route: Vec<GeoPoint> = (0..=80)
        .map(|i| GeoPoint::from_local([origin[0] + 8.0 * i as f64, origin[1]]))
        .collect();
    let planner = RoutePlanner::official(&route).expect("planner");
    let mut reports = GnssReports::new(planner);
    let (mut out, mut fixes) = latest_cell(GnssFix::default());
    let counters = GnssCounters::default();
    let header = b"{\"class\":\"VERSION\",\"release\":\"3.25\",\"proto_major\":3}\n\
        {\"class\":\"DEVICES\",\"devices\":[{\"class\":\"DEVICE\",\"path\":\"/dev/pts/0\"}]}\n\
        {\"class\":\"WATCH\",\"enable\":true,\"json\":true}\n";
    let epochs: Vec<Vec<u8>> = (0..EPOCHS + 10).map(|i| epoch(origin, i)).collect();
    let t0 = UNIX_EPOCH + Duration::from_millis(1_797_566_820_000);
    // Warm-up: the header and ten epochs.
    reports.feed(header, 1, t0, &mut out, &counters);
    for (i, e) in epochs[..10].iter().enumerate() {
        let t = t0 + Duration::from_millis(100 * i as u64 + 5);
        reports.feed(e, 1 + i as u64 * 100_000_000, t, &mut out, &counters);
    }
    let a0 = set_counting(true);
    for (i, e) in epochs[10..].iter().enumerate() {
        let k = i + 10;
        let read_ns = 1 + k as u64 * 100_000_000;
        let t = t0 + Duration::from_millis(100 * k as u64 + 5);
        // Reads end mid-line as often as not.
        let cut = (i * 37) % e.len();
        reports.feed(&e[..cut], read_ns, t, &mut out, &counters);
        reports.feed(&e[cut..], read_ns, t, &mut out, &counters);
    }
    let allocs = set_counting(false) - a0;
    assert_eq!(
        allocs, 0,
        "{allocs} allocations over {EPOCHS} epochs of gpsd reports"
    );
    let n = (EPOCHS + 10) as u64;
    assert_eq!(counters.tpv.load(Ordering::Relaxed), n);
    assert_eq!(counters.fixes.load(Ordering::Relaxed), n);
    assert_eq!(counters.bad_lines.load(Ordering::Relaxed), 0);
    // The last epoch: 0.3 m right of the route, the planner's target ahead.
    let f = fixes.latest();
    assert!(f.usable && f.mode == 3, "{f:?}");
    assert!((f.off_route_m - 0.3).abs() < 0.01, "{f:?}");
    assert!(f.target_m[1] < -3.9 && f.target_m[1] > -12.1, "{f:?}");
}
