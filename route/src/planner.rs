//! The official agent's route planner, allocation-free per fix.
//!
//! Semantics (`RoutePlanner.run_step` of the NEAT agent): with one waypoint
//! left it is the answer. Otherwise the waypoints after the first are
//! scanned in order while the route length scanned so far (measured before
//! each step) is at most `max_distance`; among the scanned waypoints within
//! `min_distance` of the fix, the one *farthest* from the fix is taken, and
//! that many waypoints are dropped from the front, never leaving fewer than
//! two. The next waypoint (index 1 of what remains) is returned.

use crate::error::RouteError;
use crate::geo::{GeoPoint, LocalPoint};

/// The official agent's `min_distance`, m: a waypoint this close is reached.
pub const MIN_DISTANCE_M: f64 = 4.0;
/// The official agent's `max_distance`, m: how far ahead along the route a
/// reached waypoint is looked for.
pub const MAX_DISTANCE_M: f64 = 50.0;

/// Route planner over a route fixed at construction.
#[derive(Debug, Clone)]
pub struct RoutePlanner {
    /// Waypoints in the metric frame; allocated once, never resized.
    route: Vec<LocalPoint>,
    /// Index of the first waypoint not yet dropped.
    head: usize,
    min_distance_m: f64,
    max_distance_m: f64,
}

fn dist(a: LocalPoint, b: LocalPoint) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    (dx * dx + dy * dy).sqrt()
}

/// Distance from `p` to the segment `a`-`b`.
fn dist_to_segment(p: LocalPoint, a: LocalPoint, b: LocalPoint) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    if len2 == 0.0 {
        return dist(p, a);
    }
    let t = (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0);
    dist(p, [a[0] + t * ab[0], a[1] + t * ab[1]])
}

/// Indices `i` of the waypoints `live[i]` (segment `live[i-1]..live[i]`)
/// within the look-ahead: the route length before `live[i - 1]`, counted
/// from `live[0]`, is at most `max_distance_m` (the official planner's
/// `max_distance` cut).
fn look_ahead(live: &[LocalPoint], max_distance_m: f64) -> impl Iterator<Item = usize> + '_ {
    let mut cumulative_m = 0.0;
    (1..live.len()).take_while(move |&i| {
        // Written as "not past the cut": a NaN length does not end the look-ahead.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        let inside = !(cumulative_m > max_distance_m);
        cumulative_m += dist(live[i], live[i - 1]);
        inside
    })
}

impl RoutePlanner {
    /// A planner with the official distances ([`MIN_DISTANCE_M`],
    /// [`MAX_DISTANCE_M`]) over geodetic waypoints.
    pub fn official(route: &[GeoPoint]) -> Result<Self, RouteError> {
        Self::new(route, MIN_DISTANCE_M, MAX_DISTANCE_M)
    }

    /// A planner over geodetic waypoints (at least one, each valid).
    pub fn new(
        route: &[GeoPoint],
        min_distance_m: f64,
        max_distance_m: f64,
    ) -> Result<Self, RouteError> {
        if route.is_empty() {
            return Err(RouteError::EmptyRoute);
        }
        if let Some((i, p)) = route.iter().enumerate().find(|(_, p)| !p.is_valid()) {
            return Err(RouteError::BadWaypoint {
                index: i,
                lat_deg: p.lat_deg,
                lon_deg: p.lon_deg,
            });
        }
        Ok(Self {
            route: route.iter().map(|p| p.to_local()).collect(),
            head: 0,
            min_distance_m,
            max_distance_m,
        })
    }

    /// The waypoints not yet dropped (the first is the last one reached).
    pub fn remaining(&self) -> &[LocalPoint] {
        &self.route[self.head..]
    }

    /// How many waypoints were dropped so far.
    pub fn dropped(&self) -> usize {
        self.head
    }

    /// Starts the route over.
    pub fn reset(&mut self) {
        self.head = 0;
    }

    /// Feeds one fix (metric frame) and returns the next waypoint; drops
    /// the reached ones. No allocation.
    pub fn run_step(&mut self, pos: LocalPoint) -> LocalPoint {
        let live = &self.route[self.head..];
        if live.len() == 1 {
            return live[0];
        }
        let mut to_pop = 0;
        let mut farthest_in_range = f64::NEG_INFINITY;
        for i in look_ahead(live, self.max_distance_m) {
            let d = dist(live[i], pos);
            if d <= self.min_distance_m && d > farthest_in_range {
                farthest_in_range = d;
                to_pop = i;
            }
        }
        let len = live.len();
        // Never fewer than two waypoints remain.
        self.head += to_pop.min(len - 2);
        self.route[self.head + 1]
    }

    /// Distance from `pos` to the route ahead, m: the nearest point on the
    /// segments from the one leading to the last reached waypoint onwards
    /// (a waypoint counts as reached up to `min_distance` before the vehicle
    /// gets there), within the planner's look-ahead (`max_distance`). A
    /// route of one waypoint is measured directly.
    pub fn distance_to_route_m(&self, pos: LocalPoint) -> f64 {
        let live = &self.route[self.head.saturating_sub(1)..];
        if live.len() == 1 {
            return dist(pos, live[0]);
        }
        look_ahead(live, self.max_distance_m)
            .map(|i| dist_to_segment(pos, live[i - 1], live[i]))
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(points: &[[f64; 2]]) -> Vec<GeoPoint> {
        points.iter().map(|&p| GeoPoint::from_local(p)).collect()
    }

    #[test]
    fn drops_reached_waypoints_and_keeps_two() {
        let route = line(&[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]);
        let mut p = RoutePlanner::official(&route).unwrap();
        let next = p.run_step([1.0, 0.0]);
        assert!((next[0] - 10.0).abs() < 1e-6, "{next:?}");
        assert_eq!(p.dropped(), 0);
        // Within 4 m of the second waypoint: it is reached and dropped.
        let next = p.run_step([8.0, 0.0]);
        assert!((next[0] - 20.0).abs() < 1e-6, "{next:?}");
        assert_eq!(p.dropped(), 1);
        // At the end two waypoints are left, the last is the answer.
        let next = p.run_step([30.0, 0.0]);
        assert_eq!(p.remaining().len(), 2);
        assert!((next[0] - 30.0).abs() < 1e-6, "{next:?}");
    }

    #[test]
    fn farthest_reached_waypoint_wins() {
        // Dense waypoints: all of 1, 2, 3 m are within 4 m; the farthest
        // (3 m away from the fix at 0) is popped to.
        let route = line(&[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [9.0, 0.0]]);
        let mut p = RoutePlanner::official(&route).unwrap();
        let next = p.run_step([0.0, 0.0]);
        assert_eq!(p.dropped(), 3);
        assert!((next[0] - 9.0).abs() < 1e-6);
    }

    #[test]
    fn off_route_distance() {
        let route = line(&[[0.0, 0.0], [100.0, 0.0]]);
        let p = RoutePlanner::official(&route).unwrap();
        assert!((p.distance_to_route_m([50.0, 7.0]) - 7.0).abs() < 1e-6);
        assert!((p.distance_to_route_m([-3.0, 4.0]) - 5.0).abs() < 1e-6);
        // A waypoint reached before the vehicle is there: the vehicle, 0.5 m
        // beside the route, is on the segment leading to it.
        let route = line(&[[0.0, 0.0], [8.0, 0.0], [16.0, 0.0], [24.0, 0.0]]);
        let mut p = RoutePlanner::official(&route).unwrap();
        p.run_step([4.5, 0.5]);
        assert_eq!(p.dropped(), 1);
        let d = p.distance_to_route_m([4.5, 0.5]);
        assert!((d - 0.5).abs() < 1e-6, "{d}");
    }

    #[test]
    fn refuses_empty_and_invalid() {
        assert!(matches!(
            RoutePlanner::official(&[]),
            Err(RouteError::EmptyRoute)
        ));
        let bad = [GeoPoint {
            lat_deg: f64::NAN,
            lon_deg: 0.0,
        }];
        assert!(matches!(
            RoutePlanner::official(&bad),
            Err(RouteError::BadWaypoint { index: 0, .. })
        ));
    }
}
