//! The route: a polyline in the world frame with arc-length parametrisation.
//!
//! Built from points, from a builder of straights and arcs, from a short spec
//! string (`straight:50,left:20:90,straight:30`) or from a file (JSON
//! `[[x, y], ...]` or one `x y` pair per line).

use crate::error::PlantError;
use crate::vehicle::wrap_angle;
use nalgebra::{Point2, Vector2};
use std::path::Path;

/// Spacing of the points the builder samples along arcs, metres.
pub const ARC_STEP_M: f64 = 0.25;

/// Longest route, metres (bounds the points a spec's arcs are sampled into).
pub const MAX_ROUTE_LENGTH_M: f64 = 100_000.0;

/// Largest coordinate magnitude of a route point, metres.
pub const MAX_COORD_M: f64 = 1_000_000.0;

/// Most points a route may have.
pub const MAX_POINTS: usize = 1_000_000;

/// Largest route file, bytes.
pub const MAX_FILE_BYTES: u64 = 64 << 20;

/// A polyline route with cumulative arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    points: Vec<Point2<f64>>,
    /// `cum_s[i]`: arc length from the start to `points[i]`, metres.
    cum_s: Vec<f64>,
}

/// Where a point lies relative to the route.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the nearest route point, metres from the start.
    pub s_m: f64,
    /// Signed distance from the route, metres, positive when the point is to
    /// the right of the route's direction (same sign as NEAT ego `x`).
    pub lateral_m: f64,
    /// Heading of the route at `s_m`, radians (world frame).
    pub heading_rad: f64,
}

impl Route {
    /// Builds a route from at least two finite points with no zero-length segment.
    pub fn from_points(points: Vec<Point2<f64>>) -> Result<Self, PlantError> {
        if points.len() < 2 {
            return Err(PlantError::Route(format!(
                "needs at least 2 points, got {}",
                points.len()
            )));
        }
        if points.len() > MAX_POINTS {
            return Err(PlantError::Route(format!(
                "has {} points, more than {MAX_POINTS} (MAX_POINTS)",
                points.len()
            )));
        }
        let mut cum_s = Vec::with_capacity(points.len());
        cum_s.push(0.0);
        for (i, w) in points.windows(2).enumerate() {
            for (j, p) in w.iter().enumerate() {
                if !(p.x.is_finite() && p.y.is_finite()) {
                    return Err(PlantError::Route(format!(
                        "point {} = ({}, {}) is not finite",
                        i + j,
                        p.x,
                        p.y
                    )));
                }
                if p.x.abs().max(p.y.abs()) > MAX_COORD_M {
                    return Err(PlantError::Route(format!(
                        "point {} = ({}, {}) lies beyond {MAX_COORD_M} m (MAX_COORD_M)",
                        i + j,
                        p.x,
                        p.y
                    )));
                }
            }
            let len = (w[1] - w[0]).norm();
            if len < 1e-6 {
                return Err(PlantError::Route(format!(
                    "points {} and {} coincide (zero-length segment)",
                    i,
                    i + 1
                )));
            }
            let s = cum_s[i] + len;
            if s > MAX_ROUTE_LENGTH_M {
                return Err(PlantError::Route(format!(
                    "longer than {MAX_ROUTE_LENGTH_M} m (MAX_ROUTE_LENGTH_M) at point {}",
                    i + 1
                )));
            }
            cum_s.push(s);
        }
        Ok(Self { points, cum_s })
    }

    /// A builder starting at `start_m` with heading `heading_rad`.
    pub fn builder(start_m: Point2<f64>, heading_rad: f64) -> RouteBuilder {
        RouteBuilder {
            points: vec![start_m],
            heading_rad,
            length_m: 0.0,
            error: None,
        }
    }

    /// A straight route of `length_m` from the origin heading north (`+y`).
    pub fn straight(length_m: f64) -> Result<Self, PlantError> {
        Self::builder(Point2::origin(), std::f64::consts::FRAC_PI_2)
            .straight(length_m)
            .build()
    }

    /// Parses a spec: comma-separated `straight:<m>`, `left:<radius m>:<deg>`,
    /// `right:<radius m>:<deg>`, starting at the origin heading north.
    pub fn parse_spec(spec: &str) -> Result<Self, PlantError> {
        let mut b = Self::builder(Point2::origin(), std::f64::consts::FRAC_PI_2);
        for (i, part) in spec.split(',').map(str::trim).enumerate() {
            let fields: Vec<&str> = part.split(':').collect();
            let num = |k: usize| -> Result<f64, PlantError> {
                fields
                    .get(k)
                    .and_then(|v| v.trim().parse::<f64>().ok())
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        PlantError::Route(format!(
                            "spec element {i} `{part}`: field {k} is not a finite number"
                        ))
                    })
            };
            b = match (fields[0], fields.len()) {
                ("straight", 2) => b.straight(num(1)?),
                ("left", 3) => b.turn(num(1)?, num(2)?),
                ("right", 3) => b.turn(num(1)?, -num(2)?),
                _ => {
                    return Err(PlantError::Route(format!(
                        "spec element {i} `{part}`: expected straight:<m>, left:<r>:<deg> or right:<r>:<deg>"
                    )))
                }
            };
        }
        b.build()
    }

    /// Reads a route file: JSON `[[x, y], ...]`, or text with one `x y` (or
    /// `x,y`) pair per line (`#` starts a comment).
    pub fn load(path: &Path) -> Result<Self, PlantError> {
        let name = path.display();
        let cannot = |e: std::io::Error| PlantError::Route(format!("cannot read {name}: {e}"));
        let bytes = std::fs::metadata(path).map_err(cannot)?.len();
        if bytes > MAX_FILE_BYTES {
            return Err(PlantError::Route(format!(
                "{name}: {bytes} bytes, more than {MAX_FILE_BYTES} (MAX_FILE_BYTES)"
            )));
        }
        let text = std::fs::read_to_string(path).map_err(cannot)?;
        let points: Vec<Point2<f64>> = if text.trim_start().starts_with('[') {
            let raw: Vec<[f64; 2]> = serde_json::from_str(&text).map_err(|e| {
                PlantError::Route(format!("{name}: not a JSON [[x, y], ...] list: {e}"))
            })?;
            raw.into_iter().map(|[x, y]| Point2::new(x, y)).collect()
        } else {
            let mut pts = Vec::new();
            for (n, line) in text.lines().enumerate() {
                let line = line.split('#').next().unwrap_or("").trim();
                if line.is_empty() {
                    continue;
                }
                let v: Vec<f64> = line
                    .split(|c: char| c == ',' || c.is_whitespace())
                    .filter(|t| !t.is_empty())
                    .map(str::parse)
                    .collect::<Result<_, _>>()
                    .map_err(|e| PlantError::Route(format!("{name} line {}: {e}", n + 1)))?;
                if v.len() != 2 {
                    return Err(PlantError::Route(format!(
                        "{name} line {}: expected 2 numbers, got {}",
                        n + 1,
                        v.len()
                    )));
                }
                pts.push(Point2::new(v[0], v[1]));
            }
            pts
        };
        Self::from_points(points).map_err(|e| PlantError::Route(format!("{name}: {e}")))
    }

    /// Loads `spec_or_path`: a file when such a file exists, else a spec.
    pub fn from_arg(spec_or_path: &str) -> Result<Self, PlantError> {
        let p = Path::new(spec_or_path);
        if p.is_file() {
            Self::load(p)
        } else {
            Self::parse_spec(spec_or_path)
        }
    }

    /// The route's points.
    pub fn points(&self) -> &[Point2<f64>] {
        &self.points
    }

    /// Total length, metres.
    pub fn length_m(&self) -> f64 {
        *self.cum_s.last().unwrap_or(&0.0)
    }

    /// Index of the segment holding arc length `s` (clamped to the route).
    fn segment_at(&self, s: f64) -> usize {
        let n = self.points.len() - 1;
        match self.cum_s.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i.min(n - 1),
            Err(i) => i.saturating_sub(1).min(n - 1),
        }
    }

    /// Point and heading at arc length `s_m`, clamped to `[0, length]` (a route
    /// planner gives nothing past the goal).
    pub fn sample(&self, s_m: f64) -> (Point2<f64>, f64) {
        let s = s_m.clamp(0.0, self.length_m());
        let i = self.segment_at(s);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = b - a;
        let len = self.cum_s[i + 1] - self.cum_s[i];
        let u = ((s - self.cum_s[i]) / len).clamp(0.0, 1.0);
        (a + seg * u, seg.y.atan2(seg.x))
    }

    /// Nearest route point to `p`, searching segments whose arc length lies in
    /// `[hint - back_m, hint + ahead_m]` (all segments when `hint` is `None`).
    /// The window keeps the projection from jumping across a route that comes
    /// back near itself.
    pub fn project(&self, p: Point2<f64>, hint: Option<(f64, f64, f64)>) -> Projection {
        let n = self.points.len() - 1;
        let (lo, hi) = match hint {
            Some((s, back, ahead)) => (self.segment_at(s - back), self.segment_at(s + ahead)),
            None => (0, n - 1),
        };
        let mut best = (f64::INFINITY, 0usize, 0.0f64);
        for i in lo..=hi {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let seg = b - a;
            let u = ((p - a).dot(&seg) / seg.norm_squared()).clamp(0.0, 1.0);
            let d2 = (p - (a + seg * u)).norm_squared();
            if d2 < best.0 {
                best = (d2, i, u);
            }
        }
        let (_, i, u) = best;
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = b - a;
        let dir = seg / seg.norm();
        let rel: Vector2<f64> = p - a;
        // Right of the direction (dx, dy) is (dy, -dx).
        let lateral = rel.x * dir.y - rel.y * dir.x;
        let s = self.cum_s[i] + u * (self.cum_s[i + 1] - self.cum_s[i]);
        Projection {
            s_m: s,
            lateral_m: if u > 0.0 && u < 1.0 {
                lateral
            } else {
                // Beyond a vertex: distance to it, signed by the side.
                lateral.signum() * (p - (a + seg * u)).norm()
            },
            heading_rad: seg.y.atan2(seg.x),
        }
    }
}

/// Builds a route from straights and constant-radius arcs.
#[derive(Debug, Clone)]
pub struct RouteBuilder {
    points: Vec<Point2<f64>>,
    heading_rad: f64,
    /// Length so far (arcs counted at their radius), metres.
    length_m: f64,
    error: Option<PlantError>,
}

impl RouteBuilder {
    fn last(&self) -> Point2<f64> {
        *self
            .points
            .last()
            .expect("builder always has a start point")
    }

    /// Adds `len_m` to the route's length; false (and the error recorded)
    /// past [`MAX_ROUTE_LENGTH_M`], before any point of the piece is made.
    fn grow(&mut self, len_m: f64) -> bool {
        self.length_m += len_m;
        if self.length_m <= MAX_ROUTE_LENGTH_M {
            return true;
        }
        self.error.get_or_insert(PlantError::Route(format!(
            "longer than {MAX_ROUTE_LENGTH_M} m (MAX_ROUTE_LENGTH_M)"
        )));
        false
    }

    /// Appends a straight of `length_m` (> 0) along the current heading.
    pub fn straight(mut self, length_m: f64) -> Self {
        if !(length_m.is_finite() && length_m > 0.0) {
            self.error.get_or_insert(PlantError::Route(format!(
                "straight length {length_m} must be > 0"
            )));
            return self;
        }
        if self.error.is_some() || !self.grow(length_m) {
            return self;
        }
        let d = Vector2::new(self.heading_rad.cos(), self.heading_rad.sin()) * length_m;
        let p = self.last() + d;
        self.points.push(p);
        self
    }

    /// Appends an arc of `radius_m` (> 0) turning `angle_deg` degrees,
    /// positive to the left (counter-clockwise), negative to the right.
    pub fn turn(mut self, radius_m: f64, angle_deg: f64) -> Self {
        if !(radius_m.is_finite() && radius_m > 0.0 && angle_deg.is_finite() && angle_deg != 0.0) {
            self.error.get_or_insert(PlantError::Route(format!(
                "turn radius {radius_m} must be > 0 and angle {angle_deg} non-zero"
            )));
            return self;
        }
        let angle = angle_deg.to_radians();
        if self.error.is_some() || !self.grow(radius_m * angle.abs()) {
            return self;
        }
        let side = angle.signum(); // +1 left: centre to the left of the heading
        let h0 = self.heading_rad;
        let centre = self.last() + Vector2::new(-h0.sin(), h0.cos()) * (side * radius_m);
        let steps = ((radius_m * angle.abs()) / ARC_STEP_M).ceil().max(1.0) as usize;
        for k in 1..=steps {
            let h = h0 + angle * k as f64 / steps as f64;
            self.points
                .push(centre + Vector2::new(h.sin(), -h.cos()) * (side * radius_m));
        }
        self.heading_rad = wrap_angle(h0 + angle);
        self
    }

    /// Finishes the route.
    pub fn build(self) -> Result<Route, PlantError> {
        match self.error {
            Some(e) => Err(e),
            None => Route::from_points(self.points),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn straight_sample_and_project() {
        let r = Route::straight(100.0).unwrap();
        assert!((r.length_m() - 100.0).abs() < 1e-9);
        let (p, h) = r.sample(40.0);
        assert!((p.y - 40.0).abs() < 1e-9 && p.x.abs() < 1e-9);
        assert!((h - FRAC_PI_2).abs() < 1e-12);
        // Heading north, east (+x) is to the right.
        let pr = r.project(Point2::new(1.5, 30.0), None);
        assert!((pr.s_m - 30.0).abs() < 1e-9 && (pr.lateral_m - 1.5).abs() < 1e-9);
        let pr = r.project(Point2::new(-2.0, 30.0), Some((29.0, 5.0, 20.0)));
        assert!((pr.lateral_m + 2.0).abs() < 1e-9);
        let end = r.sample(500.0).0;
        assert!(
            end.x.abs() < 1e-9 && (end.y - 100.0).abs() < 1e-9,
            "{end:?}"
        );
    }

    #[test]
    fn arcs_have_the_right_length_and_end() {
        let r = Route::parse_spec("straight:10,left:20:90,straight:5").unwrap();
        let arc = 20.0 * FRAC_PI_2;
        // The polyline chord length is slightly below the arc length.
        assert!(
            (r.length_m() - (15.0 + arc)).abs() < 0.01,
            "{}",
            r.length_m()
        );
        let (end, h) = r.sample(r.length_m());
        // North 10, then a left quarter circle of radius 20 ends 20 west and 20
        // further north heading west, then 5 west.
        assert!(
            (end.x + 25.0).abs() < 1e-6 && (end.y - 30.0).abs() < 1e-6,
            "{end:?}"
        );
        assert!((h.abs() - PI).abs() < 1e-9);
        let r = Route::parse_spec("right:10:180").unwrap();
        let (end, _) = r.sample(r.length_m());
        assert!((end.x - 20.0).abs() < 1e-6 && end.y.abs() < 1e-6, "{end:?}");
    }

    #[test]
    fn bad_routes_are_named() {
        let e = Route::from_points(vec![Point2::new(0.0, 0.0)]).unwrap_err();
        assert!(e.to_string().contains("at least 2"), "{e}");
        let e = Route::from_points(vec![Point2::new(0.0, 0.0), Point2::new(0.0, 0.0)]).unwrap_err();
        assert!(e.to_string().contains("coincide"), "{e}");
        let e = Route::from_points(vec![Point2::new(0.0, f64::NAN), Point2::new(1.0, 0.0)])
            .unwrap_err();
        assert!(e.to_string().contains("point 0"), "{e}");
        let e = Route::parse_spec("straight:10,lft:5:90").unwrap_err();
        assert!(e.to_string().contains("`lft:5:90`"), "{e}");
        let e = Route::parse_spec("straight:-3").unwrap_err();
        assert!(e.to_string().contains("-3"), "{e}");
        // Finite but absurd: refused before the arc is sampled into points.
        for spec in [
            "straight:1e300",
            "left:1e300:90",
            "left:10:1e12",
            "straight:60000,straight:60000",
        ] {
            let e = Route::parse_spec(spec).unwrap_err().to_string();
            assert!(e.contains("MAX_ROUTE_LENGTH_M"), "{spec}: {e}");
        }
        let e = Route::from_points(vec![Point2::new(0.0, 0.0), Point2::new(2e6, 0.0)]).unwrap_err();
        assert!(e.to_string().contains("MAX_COORD_M"), "{e}");
    }

    #[test]
    fn files_json_and_text() {
        let dir = tempfile::tempdir().unwrap();
        let j = dir.path().join("r.json");
        std::fs::write(&j, "[[0,0],[0,10],[5,10]]").unwrap();
        let r = Route::load(&j).unwrap();
        assert!((r.length_m() - 15.0).abs() < 1e-12);
        let t = dir.path().join("r.txt");
        std::fs::write(&t, "# route\n0 0\n0,10\n\n5 10 # corner\n").unwrap();
        assert_eq!(Route::from_arg(t.to_str().unwrap()).unwrap(), r);
        std::fs::write(&t, "0 0\n1 2 3\n").unwrap();
        let e = Route::load(&t).unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        // Sizes are checked before anything is read or built.
        let big = dir.path().join("big.txt");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(MAX_FILE_BYTES + 1)
            .unwrap();
        let e = Route::load(&big).unwrap_err();
        assert!(e.to_string().contains("MAX_FILE_BYTES"), "{e}");
        let many = (0..=MAX_POINTS).map(|i| Point2::new(0.0, i as f64 * 0.01));
        let e = Route::from_points(many.collect()).unwrap_err();
        assert!(e.to_string().contains("MAX_POINTS"), "{e}");
    }
}
