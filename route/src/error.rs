//! Errors of route files and the planner.

use std::path::PathBuf;

/// What can be wrong with a route or its file.
#[derive(Debug, thiserror::Error)]
pub enum RouteError {
    /// The file could not be opened or read.
    #[error("cannot read route file {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The file is larger than the bound.
    #[error("route file {path}: {bytes} bytes or more, over MAX_ROUTE_FILE_BYTES ({limit})")]
    TooLarge {
        /// File.
        path: PathBuf,
        /// Bytes seen.
        bytes: u64,
        /// The bound.
        limit: u64,
    },
    /// The extension names no known format.
    #[error("route file {path}: unknown format (expected .gpx, .geojson or .json)")]
    UnknownFormat {
        /// File.
        path: PathBuf,
    },
    /// The file does not parse as its format.
    #[error("route file {path}: not valid {format}: {message}")]
    Parse {
        /// File.
        path: PathBuf,
        /// `GPX` or `GeoJSON`.
        format: &'static str,
        /// Parser message.
        message: String,
    },
    /// The file holds no usable line (or more than one).
    #[error("route file {path}: {what}")]
    NoLine {
        /// File.
        path: PathBuf,
        /// What was found instead.
        what: String,
    },
    /// A point of the file is not a valid position.
    #[error("route file {path}: {element}: {reason}")]
    BadPoint {
        /// File.
        path: PathBuf,
        /// The element, e.g. `trkpt 12` or `coordinates[3]`.
        element: String,
        /// Why.
        reason: String,
    },
    /// Too few or too many points.
    #[error("route file {path}: {count} points, must be in 2..={limit} (MAX_ROUTE_POINTS)")]
    PointCount {
        /// File.
        path: PathBuf,
        /// Points found.
        count: usize,
        /// The bound.
        limit: usize,
    },
    /// A planner needs at least one waypoint.
    #[error("route has no waypoints")]
    EmptyRoute,
    /// A waypoint is outside latitude [-90, 90] / longitude [-180, 180] or not finite.
    #[error("route waypoint {index}: lat {lat_deg}, lon {lon_deg} is not a valid position")]
    BadWaypoint {
        /// Index in the route.
        index: usize,
        /// Latitude, degrees.
        lat_deg: f64,
        /// Longitude, degrees.
        lon_deg: f64,
    },
}
