//! The plant's pose as a GNSS receiver would report it: NMEA 0183 GGA, RMC
//! and HDT sentences for gpsd (live, or as a file for `gpsfake`), and the
//! plant's route as a GeoJSON LineString for `route.file`.
//!
//! The world frame (x east, y north, metres) is put on the globe at a fixed
//! origin with the official NEAT planner's degree scales
//! ([`neat_route::LAT_SCALE_M_PER_DEG`], [`neat_route::LON_SCALE_M_PER_DEG`]),
//! so a planner reading these fixes sees the plant's geometry unchanged.

use crate::route::Route;
use crate::vehicle::VehicleState;
use nalgebra::Point2;
use neat_route::GeoPoint;
use std::fmt::Write;
use std::time::SystemTime;

/// Where the plant's world origin lies on the globe.
pub const GEO_ORIGIN: GeoPoint = GeoPoint {
    lat_deg: 48.0,
    lon_deg: 11.0,
};

/// Longest distance between the route points the official agent's planner
/// is given, m: the CARLA leaderboard downsamples each route to a point at
/// most this far from the last (`downsample_route(route, 50)`), besides the
/// points where the road option changes. On a straight route the target
/// point then lies between 4 m and this far ahead.
pub const OFFICIAL_ROUTE_SPACING_M: f64 = 50.0;

/// Metres per second in a knot.
const MPS_PER_KNOT: f64 = 1852.0 / 3600.0;

/// A world point (x east, y north) on the globe.
pub fn world_to_geo(p: Point2<f64>) -> GeoPoint {
    let o = GEO_ORIGIN.to_local();
    GeoPoint::from_local([o[0] + p.y, o[1] + p.x])
}

/// Heading of a world yaw (counter-clockwise from east) as a compass
/// heading: degrees clockwise from north in [0, 360).
pub fn compass_deg(yaw_rad: f64) -> f64 {
    (90.0 - yaw_rad.to_degrees()).rem_euclid(360.0)
}

/// `ddmm.mmmmm` / `dddmm.mmmmm` and the hemisphere letter.
fn nmea_angle(deg: f64, deg_digits: usize, pos: char, neg: char) -> (String, char) {
    let hemi = if deg < 0.0 { neg } else { pos };
    let a = deg.abs();
    let whole = a.trunc();
    let minutes = (a - whole) * 60.0;
    let w = deg_digits;
    (format!("{:0w$}{:08.5}", whole as u32, minutes), hemi)
}

/// Appends `$body*CS\r\n` (checksum: XOR of the body's bytes).
fn sentence(out: &mut String, body: &str) {
    let cs = body.bytes().fold(0u8, |a, b| a ^ b);
    let _ = write!(out, "${body}*{cs:02X}\r\n");
}

/// UTC `hhmmss.ss` and `ddmmyy` of `t`.
fn utc_fields(t: SystemTime) -> (String, String) {
    // RFC 3339 in UTC, e.g. 2026-12-18T03:47:00.250000000Z.
    let s = humantime::format_rfc3339_nanos(t).to_string();
    let b = s.as_bytes();
    let f = |r: std::ops::Range<usize>| std::str::from_utf8(&b[r]).unwrap_or("00");
    let centis = f(20..22);
    (
        format!("{}{}{}.{centis}", f(11..13), f(14..16), f(17..19)),
        format!("{}{}{}", f(8..10), f(5..7), f(2..4)),
    )
}

/// Appends the GGA, RMC and HDT sentences of `state` at time `utc`.
pub fn write_fix(out: &mut String, state: &VehicleState, utc: SystemTime) {
    let g = world_to_geo(state.position_m);
    let (lat, ns) = nmea_angle(g.lat_deg, 2, 'N', 'S');
    let (lon, ew) = nmea_angle(g.lon_deg, 3, 'E', 'W');
    let (time, date) = utc_fields(utc);
    let heading = compass_deg(state.yaw_rad);
    let knots = state.speed_mps / MPS_PER_KNOT;
    sentence(
        out,
        &format!("GPGGA,{time},{lat},{ns},{lon},{ew},1,12,0.8,500.0,M,47.0,M,,"),
    );
    sentence(
        out,
        &format!("GPRMC,{time},A,{lat},{ns},{lon},{ew},{knots:.2},{heading:.2},{date},,,A"),
    );
    sentence(out, &format!("GPHDT,{heading:.2},T"));
}

/// The route as a GeoJSON LineString (`[lon, lat]` positions), sampled every
/// `spacing_m` along it and at its end.
pub fn route_geojson(route: &Route, spacing_m: f64) -> String {
    let len = route.length_m();
    let n = (len / spacing_m.max(0.1)).ceil().max(1.0) as usize;
    let coords: Vec<[f64; 2]> = (0..=n)
        .map(|i| {
            let (p, _) = route.sample((i as f64 * spacing_m).min(len));
            let g = world_to_geo(p);
            [g.lon_deg, g.lat_deg]
        })
        .collect();
    serde_json::json!({ "type": "LineString", "coordinates": coords }).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sentences_carry_position_heading_and_checksums() {
        // 1 km north and 500 m east of the origin, heading east, 10 m/s.
        let mut s = VehicleState::at_rest(Point2::new(500.0, 1000.0), 0.0);
        s.speed_mps = 10.0;
        let t = SystemTime::UNIX_EPOCH + std::time::Duration::from_millis(1_797_566_820_250);
        let mut out = String::new();
        write_fix(&mut out, &s, t);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines.len(), 3);
        for l in &lines {
            let (body, cs) = l.trim_start_matches('$').split_once('*').unwrap();
            let x = body.bytes().fold(0u8, |a, b| a ^ b);
            assert_eq!(format!("{x:02X}"), cs, "{l}");
        }
        let g = world_to_geo(s.position_m);
        assert!((g.lat_deg - 48.0 - 1000.0 / neat_route::LAT_SCALE_M_PER_DEG).abs() < 1e-12);
        let gga: Vec<&str> = lines[0].split(',').collect();
        let lat = gga[2][..2].parse::<f64>().unwrap() + gga[2][2..].parse::<f64>().unwrap() / 60.0;
        assert!((lat - g.lat_deg).abs() < 1e-6, "{}", lines[0]);
        assert_eq!(gga[1], "040700.25");
        let rmc: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(rmc[8], "90.00");
        assert_eq!(rmc[9], "181226");
        assert!((rmc[7].parse::<f64>().unwrap() - 19.44).abs() < 0.01);
        assert!(lines[2].starts_with("$GPHDT,90.00,T*"));
        assert_eq!(compass_deg(std::f64::consts::FRAC_PI_2), 0.0);
    }

    #[test]
    fn route_file_round_trips_through_the_route_reader() {
        let route = Route::straight(100.0).unwrap();
        let text = route_geojson(&route, 8.0);
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.geojson");
        std::fs::write(&p, text).unwrap();
        let pts = neat_route::read_route_file(&p).unwrap();
        assert_eq!(pts.len(), 14);
        let end = pts.last().unwrap().to_local();
        let o = GEO_ORIGIN.to_local();
        assert!((end[0] - o[0] - 100.0).abs() < 1e-6 && (end[1] - o[1]).abs() < 1e-6);
    }
}
