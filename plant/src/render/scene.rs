//! The world the cameras see: a flat ground, a road along the route with edge
//! lines and dashed lane lines, a stop line and the traffic light.
//!
//! The road is centred on the route: three lanes of [`LANE_WIDTH_M`], the
//! vehicle in the middle one, solid edge lines at both edges and dashed lane
//! lines between the lanes.

use crate::light::TrafficLight;
use crate::route::Route;
use nalgebra::{Point2, Point3, Vector2, Vector3};
use std::collections::HashMap;

/// Width of one lane, metres.
pub const LANE_WIDTH_M: f64 = 3.5;
/// Half the road's width (three lanes), metres.
pub const ROAD_HALF_WIDTH_M: f64 = 1.5 * LANE_WIDTH_M;
/// Width of a painted line, metres.
pub const LINE_WIDTH_M: f64 = 0.15;
/// Distance of an edge line's centre from the road edge, metres.
pub const EDGE_LINE_INSET_M: f64 = 0.3;
/// Length of a lane-line dash, metres.
pub const DASH_M: f64 = 3.0;
/// Dash plus gap of a lane line, metres.
pub const DASH_PERIOD_M: f64 = 9.0;
/// Depth of the stop line along the route, metres.
pub const STOP_LINE_DEPTH_M: f64 = 0.4;
/// The light stands this far past its stop line, metres.
pub const LIGHT_PAST_STOP_LINE_M: f64 = 2.0;
/// ... and this far right of the road edge, metres.
pub const LIGHT_OUTSIDE_ROAD_M: f64 = 0.8;
/// Height of the light housing's centre, metres.
pub const LIGHT_CENTRE_HEIGHT_M: f64 = 3.6;
/// Width of the light housing, metres.
pub const LIGHT_HOUSING_WIDTH_M: f64 = 0.45;
/// Height of the light housing, metres.
pub const LIGHT_HOUSING_HEIGHT_M: f64 = 1.2;
/// Radius of a lamp, metres.
pub const LAMP_RADIUS_M: f64 = 0.16;
/// Distance between lamp centres, metres.
pub const LAMP_SPACING_M: f64 = 0.38;
/// Width of the light's pole, metres.
pub const POLE_WIDTH_M: f64 = 0.14;

/// Side of a cell of the road's spatial index, metres.
const CELL_M: f64 = 8.0;
/// A segment is listed in every cell it passes within this distance of, metres.
const CELL_REACH_M: f64 = ROAD_HALF_WIDTH_M + 0.5;

/// What lies on the ground at a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// Off the road.
    Grass,
    /// Road surface.
    Asphalt,
    /// Painted line (edge, lane or stop line).
    Paint,
}

/// The route's segments in a hashed grid, so that a ground point finds the
/// road near it without a search over the whole route. Built once; queries
/// do not allocate.
#[derive(Debug, Clone)]
pub struct RoadIndex {
    points: Vec<Point2<f64>>,
    cum_s: Vec<f64>,
    /// Cell -> range of `segments`.
    cells: HashMap<(i32, i32), (u32, u32)>,
    segments: Vec<u32>,
    stop_line_s_m: Option<f64>,
}

fn cell_of(p: Point2<f64>) -> (i32, i32) {
    // Route coordinates are bounded by `MAX_COORD_M`; poses off the map
    // saturate into cells that hold nothing.
    let c = |v: f64| (v / CELL_M).floor().clamp(i32::MIN as f64, i32::MAX as f64) as i32;
    (c(p.x), c(p.y))
}

/// Distance from `p` to segment `a`-`b` with the segment parameter.
fn seg_distance(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> (f64, f64) {
    let seg = b - a;
    let u = ((p - a).dot(&seg) / seg.norm_squared()).clamp(0.0, 1.0);
    ((p - (a + seg * u)).norm(), u)
}

impl RoadIndex {
    /// Indexes `route`, with the stop line of `light` when there is one.
    pub fn new(route: &Route, light: Option<&TrafficLight>) -> Self {
        let points = route.points().to_vec();
        let mut cum_s = Vec::with_capacity(points.len());
        let mut s = 0.0;
        cum_s.push(s);
        for w in points.windows(2) {
            s += (w[1] - w[0]).norm();
            cum_s.push(s);
        }
        let mut pairs: Vec<((i32, i32), u32)> = Vec::new();
        let half_diag = CELL_M * std::f64::consts::FRAC_1_SQRT_2;
        for (i, w) in points.windows(2).enumerate() {
            let (lo, hi) = (
                Point2::new(w[0].x.min(w[1].x), w[0].y.min(w[1].y)),
                Point2::new(w[0].x.max(w[1].x), w[0].y.max(w[1].y)),
            );
            let reach = Vector2::new(CELL_REACH_M, CELL_REACH_M);
            let (c0, c1) = (cell_of(lo - reach), cell_of(hi + reach));
            for cx in c0.0..=c1.0 {
                for cy in c0.1..=c1.1 {
                    let centre =
                        Point2::new((cx as f64 + 0.5) * CELL_M, (cy as f64 + 0.5) * CELL_M);
                    if seg_distance(centre, w[0], w[1]).0 <= CELL_REACH_M + half_diag {
                        pairs.push(((cx, cy), i as u32));
                    }
                }
            }
        }
        pairs.sort_unstable();
        let mut cells = HashMap::new();
        let mut segments = Vec::with_capacity(pairs.len());
        let mut start = 0usize;
        while start < pairs.len() {
            let key = pairs[start].0;
            let mut end = start;
            while end < pairs.len() && pairs[end].0 == key {
                segments.push(pairs[end].1);
                end += 1;
            }
            cells.insert(key, (start as u32, end as u32));
            start = end;
        }
        Self {
            points,
            cum_s,
            cells,
            segments,
            stop_line_s_m: light.map(|l| l.stop_line_s_m),
        }
    }

    /// The segments listed for the cell of `p` (empty far from the road).
    fn near(&self, key: (i32, i32)) -> &[u32] {
        match self.cells.get(&key) {
            Some(&(a, b)) => &self.segments[a as usize..b as usize],
            None => &[],
        }
    }

    /// What covers the ground at `p`; `cache` remembers the last cell looked
    /// up (neighbouring pixels mostly share a cell).
    pub fn surface(&self, p: Point2<f64>, cache: &mut CellCache) -> Surface {
        let key = cell_of(p);
        if cache.key != Some(key) {
            let (a, b) = self.cells.get(&key).copied().unwrap_or((0, 0));
            *cache = CellCache {
                key: Some(key),
                range: (a, b),
            };
        }
        let list = &self.segments[cache.range.0 as usize..cache.range.1 as usize];
        let last = self.points.len() - 2;
        let mut best: Option<(f64, usize, f64)> = None;
        for &i in list {
            let i = i as usize;
            let (d, u) = seg_distance(p, self.points[i], self.points[i + 1]);
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, i, u));
            }
        }
        let Some((dist, i, u)) = best else {
            return Surface::Grass;
        };
        // The road ends square at both ends of the route.
        if dist > ROAD_HALF_WIDTH_M || (i == 0 && u <= 0.0) || (i == last && u >= 1.0) {
            return Surface::Grass;
        }
        let s = self.cum_s[i] + u * (self.cum_s[i + 1] - self.cum_s[i]);
        let off_edge = ROAD_HALF_WIDTH_M - dist;
        if (off_edge - EDGE_LINE_INSET_M).abs() <= 0.5 * LINE_WIDTH_M {
            return Surface::Paint;
        }
        if (dist - 0.5 * LANE_WIDTH_M).abs() <= 0.5 * LINE_WIDTH_M
            && s.rem_euclid(DASH_PERIOD_M) < DASH_M
        {
            return Surface::Paint;
        }
        if let Some(stop) = self.stop_line_s_m {
            if s >= stop && s < stop + STOP_LINE_DEPTH_M && off_edge > EDGE_LINE_INSET_M {
                return Surface::Paint;
            }
        }
        Surface::Asphalt
    }

    /// Whether any road lies within a cell of `p` (for tests and tools).
    pub fn has_road_near(&self, p: Point2<f64>) -> bool {
        !self.near(cell_of(p)).is_empty()
    }
}

/// The last cell a [`RoadIndex`] query looked up.
#[derive(Debug, Clone, Copy, Default)]
pub struct CellCache {
    key: Option<(i32, i32)>,
    range: (u32, u32),
}

/// The traffic light's housing and pole as a vertical board facing the
/// traffic that approaches its stop line, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LightBoard {
    /// Foot of the pole on the ground (board centre line), world frame.
    pub foot_m: Point3<f64>,
    /// Horizontal unit vector along the board, to the approaching driver's right.
    pub across: Vector3<f64>,
    /// Unit normal towards the approaching traffic.
    pub normal: Vector3<f64>,
}

/// Where on the board a point lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoardPart {
    /// The housing.
    Housing,
    /// A lamp: 0 red (top), 1 yellow, 2 green (bottom).
    Lamp(u8),
    /// The pole.
    Pole,
}

impl LightBoard {
    /// The board of `light` beside `route`.
    pub fn new(route: &Route, light: &TrafficLight) -> Self {
        let (p, heading) = route.sample(light.stop_line_s_m + LIGHT_PAST_STOP_LINE_M);
        let dir = Vector3::new(heading.cos(), heading.sin(), 0.0);
        let right = Vector3::new(heading.sin(), -heading.cos(), 0.0);
        let foot = p + Vector2::new(right.x, right.y) * (ROAD_HALF_WIDTH_M + LIGHT_OUTSIDE_ROAD_M);
        Self {
            foot_m: Point3::new(foot.x, foot.y, 0.0),
            across: right,
            normal: -dir,
        }
    }

    /// The lamp centre of `lamp` (0 red, 1 yellow, 2 green), world frame.
    pub fn lamp_centre_m(&self, lamp: u8) -> Point3<f64> {
        let up = LIGHT_CENTRE_HEIGHT_M + LAMP_SPACING_M * (1.0 - lamp as f64);
        self.foot_m + Vector3::new(0.0, 0.0, up)
    }

    /// The part at board coordinates `(a, h)`: `a` metres along
    /// [`LightBoard::across`] from the centre line, `h` metres above the ground.
    pub fn part_at(a: f64, h: f64) -> Option<BoardPart> {
        let top = LIGHT_CENTRE_HEIGHT_M + 0.5 * LIGHT_HOUSING_HEIGHT_M;
        let bottom = LIGHT_CENTRE_HEIGHT_M - 0.5 * LIGHT_HOUSING_HEIGHT_M;
        if a.abs() <= 0.5 * LIGHT_HOUSING_WIDTH_M && (bottom..=top).contains(&h) {
            for lamp in 0..3u8 {
                let c = LIGHT_CENTRE_HEIGHT_M + LAMP_SPACING_M * (1.0 - lamp as f64);
                if a * a + (h - c) * (h - c) <= LAMP_RADIUS_M * LAMP_RADIUS_M {
                    return Some(BoardPart::Lamp(lamp));
                }
            }
            return Some(BoardPart::Housing);
        }
        if a.abs() <= 0.5 * POLE_WIDTH_M && (0.0..bottom).contains(&h) {
            return Some(BoardPart::Pole);
        }
        None
    }

    /// The corners of the board's bounding rectangle, world frame.
    pub fn corners_m(&self) -> [Point3<f64>; 4] {
        let half = 0.5 * LIGHT_HOUSING_WIDTH_M;
        let top = LIGHT_CENTRE_HEIGHT_M + 0.5 * LIGHT_HOUSING_HEIGHT_M;
        let up = Vector3::new(0.0, 0.0, top);
        [
            self.foot_m - self.across * half,
            self.foot_m + self.across * half,
            self.foot_m + self.across * half + up,
            self.foot_m - self.across * half + up,
        ]
    }
}
