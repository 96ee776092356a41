//! The planner against the float port of the official one
//! (`fixtures/port.py`, fixtures written by `fixtures/make_fixtures.py`):
//! random routes, noisy fixes with off-route jumps, the target point and
//! the number of waypoints left after every fix.

use neat_route::{target_point, GeoPoint, RoutePlanner};
use serde::Deserialize;

#[derive(Deserialize)]
struct Step {
    lat: f64,
    lon: f64,
    compass: f64,
    remaining: usize,
    target: [f64; 2],
}

#[derive(Deserialize)]
struct Case {
    route: Vec<[f64; 2]>,
    steps: Vec<Step>,
}

#[derive(Deserialize)]
struct Fixtures {
    cases: Vec<Case>,
}

#[test]
fn planner_matches_the_official_port() {
    let text = include_str!("fixtures/planner_cases.json");
    let fx: Fixtures = serde_json::from_str(text).unwrap();
    assert!(fx.cases.len() >= 20);
    let mut steps = 0;
    let mut drops = 0;
    for (ci, case) in fx.cases.iter().enumerate() {
        let route: Vec<GeoPoint> = case
            .route
            .iter()
            .map(|p| GeoPoint {
                lat_deg: p[0],
                lon_deg: p[1],
            })
            .collect();
        let mut planner = RoutePlanner::official(&route).unwrap();
        for (si, s) in case.steps.iter().enumerate() {
            let pos = GeoPoint {
                lat_deg: s.lat,
                lon_deg: s.lon,
            }
            .to_local();
            let next = planner.run_step(pos);
            let t = target_point(pos, s.compass, next);
            assert_eq!(
                planner.remaining().len(),
                s.remaining,
                "case {ci} step {si}: waypoints left"
            );
            for k in 0..2 {
                assert!(
                    (t[k] - s.target[k]).abs() <= 1e-6,
                    "case {ci} step {si}: target {t:?} vs port {:?}",
                    s.target
                );
            }
            steps += 1;
        }
        drops += planner.dropped();
    }
    // The fixtures exercise the planner: many fixes, many reached waypoints.
    assert!(steps > 1000 && drops > 500, "{steps} steps, {drops} drops");
}
