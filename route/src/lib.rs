//! Route planning as the official NEAT agent does it: GNSS fixes (latitude,
//! longitude, compass heading) are scaled to metres, the route's reached
//! waypoints are dropped ([`RoutePlanner`]), and the next waypoint is turned
//! into the network's target point in the ego frame ([`target_point`]).
//!
//! The planner core is plain Rust: no I/O and no allocation per fix. Route
//! files (GPX, GeoJSON LineString) are read by [`read_route_file`]; the
//! `[route]` configuration section is [`RouteConfig`].
//!
//! ```
//! use neat_route::{target_point, GeoPoint, RoutePlanner};
//!
//! // Waypoints 50 m apart, due north of the start.
//! let route = [[0.0, 0.0], [50.0, 0.0], [100.0, 0.0]].map(GeoPoint::from_local);
//! let mut planner = RoutePlanner::official(&route)?;
//! let here = route[0].to_local();
//! let next = planner.run_step(here);
//! assert!((next[0] - 50.0).abs() < 1e-6);
//! // Heading north (compass 0 rad): the waypoint in the network's target-point frame.
//! let [x, y] = target_point(here, 0.0, next);
//! assert!(x.abs() < 1e-6 && (y + 50.0).abs() < 1e-6);
//! # Ok::<(), neat_route::RouteError>(())
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

mod config;
mod error;
mod file;
mod geo;
pub mod gpsd;
mod planner;

pub use config::{RouteConfig, RouteConfigError, RouteSource};
pub use error::RouteError;
pub use file::{read_route_file, RouteFormat, MAX_ROUTE_FILE_BYTES, MAX_ROUTE_POINTS};
pub use geo::{target_point, GeoPoint, LocalPoint, LAT_SCALE_M_PER_DEG, LON_SCALE_M_PER_DEG};
pub use planner::{RoutePlanner, MAX_DISTANCE_M, MIN_DISTANCE_M};
