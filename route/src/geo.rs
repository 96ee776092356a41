//! Geodetic fixes to the planner's metric frame, and the target point in
//! the NEAT ego frame.
//!
//! The official agent (CARLA 0.9.10) maps a fix to metres by scaling
//! latitude and longitude by constant factors around a zero mean: x is
//! northing, y is easting. That is an equirectangular approximation that
//! is exact only near the equator; it is kept as it is because the network
//! was trained with target points made this way.

/// Metres per degree of latitude (the official planner's scale).
pub const LAT_SCALE_M_PER_DEG: f64 = 111_324.606_627_86;
/// Metres per degree of longitude (the official planner's scale).
pub const LON_SCALE_M_PER_DEG: f64 = 111_319.490_945;

/// A WGS-84 position, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GeoPoint {
    /// Latitude, degrees, north positive.
    pub lat_deg: f64,
    /// Longitude, degrees, east positive.
    pub lon_deg: f64,
}

/// A point in the planner's metric frame: `[north_m, east_m]`.
pub type LocalPoint = [f64; 2];

impl GeoPoint {
    /// The point in the planner's metric frame.
    pub fn to_local(self) -> LocalPoint {
        [
            self.lat_deg * LAT_SCALE_M_PER_DEG,
            self.lon_deg * LON_SCALE_M_PER_DEG,
        ]
    }

    /// The inverse of [`GeoPoint::to_local`].
    pub fn from_local(p: LocalPoint) -> Self {
        Self {
            lat_deg: p[0] / LAT_SCALE_M_PER_DEG,
            lon_deg: p[1] / LON_SCALE_M_PER_DEG,
        }
    }

    /// True if the latitude is in [-90, 90] and the longitude in [-180, 180].
    pub fn is_valid(self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && (-90.0..=90.0).contains(&self.lat_deg)
            && (-180.0..=180.0).contains(&self.lon_deg)
    }
}

/// The target point of waypoint `next` seen from `pos` with compass heading
/// `compass_rad` (clockwise from north, as a GNSS track or true heading):
/// `R(theta)^T (next - pos)` with `theta = compass + pi/2`. The result is in
/// the NEAT ego frame the network and controller take: `[x_m, y_m]`, x to
/// the right, y forward negative.
pub fn target_point(pos: LocalPoint, compass_rad: f64, next: LocalPoint) -> [f64; 2] {
    let theta = compass_rad + std::f64::consts::FRAC_PI_2;
    let (s, c) = theta.sin_cos();
    let dx = next[0] - pos[0];
    let dy = next[1] - pos[1];
    [c * dx + s * dy, -s * dx + c * dy]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ahead_is_negative_y_and_right_is_positive_x() {
        // Heading north: a point 10 m north is straight ahead, 3 m east is right.
        let t = target_point([0.0, 0.0], 0.0, [10.0, 3.0]);
        assert!(
            (t[0] - 3.0).abs() < 1e-12 && (t[1] + 10.0).abs() < 1e-12,
            "{t:?}"
        );
        // Heading east: a point north of the ego is on its left.
        let t = target_point([0.0, 0.0], std::f64::consts::FRAC_PI_2, [5.0, 0.0]);
        assert!((t[0] + 5.0).abs() < 1e-12 && t[1].abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn local_round_trip() {
        let g = GeoPoint {
            lat_deg: 48.137,
            lon_deg: 11.575,
        };
        let back = GeoPoint::from_local(g.to_local());
        assert!((back.lat_deg - g.lat_deg).abs() < 1e-12);
        assert!((back.lon_deg - g.lon_deg).abs() < 1e-12);
        assert!(!GeoPoint {
            lat_deg: 91.0,
            lon_deg: 0.0
        }
        .is_valid());
    }
}
