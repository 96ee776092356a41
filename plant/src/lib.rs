//! Vehicle plant model for hardware-in-the-loop (HIL) tests of the NEAT runtime.
//!
//! - [`vehicle`]: kinematic bicycle (rear-axle reference) with first-order
//!   actuator lag on steer, throttle and brake, a steering rate limit, speed
//!   dynamics with drag, rolling resistance and brake deceleration, no reverse.
//! - [`route`]: the route as a polyline with arc length; projection gives
//!   lateral error, heading error and progress.
//! - [`light`]: a scripted traffic light (stop line on the route, timed phases).
//! - [`plant`]: [`Plant`] ties them together, advanced by explicit time in
//!   whole fixed steps (lockstep-friendly, bit-reproducible), and produces the
//!   route target point and "scripted perception" (waypoints from the route
//!   geometry plus a red-light flag) in the NEAT ego frame ([`frames`]).
//!
//! - [`render`]: pictures of the world for the three NEAT cameras (sky,
//!   ground, road with its markings, the traffic light in its phase).
//! - [`nmea`]: the pose as NMEA sentences for gpsd and the route as GeoJSON.
//!
//! The model itself is pure Rust without I/O; [`can`] puts it on a CAN bus
//! like a real vehicle (E2E-protected frames at their DBC rates).
//!
//! ```
//! use neat_plant::{Plant, PlantConfig, Route, VehicleParams};
//! let route = Route::parse_spec("straight:80").expect("route spec");
//! let mut plant = Plant::new(VehicleParams::default(), PlantConfig::default(), route, None)
//!     .expect("plant");
//! plant.advance(1_000_000_000).expect("advance 1 s");
//! let t = plant.tracking();
//! assert!((t.time_s - 1.0).abs() < 1e-9);
//! // Without commands the vehicle stays on the route's centre line.
//! assert!(t.lateral_error_m.abs() < 1e-6);
//! ```

#![warn(missing_docs)]

pub mod can;
pub mod error;
pub mod frames;
pub mod light;
pub mod nmea;
pub mod nmea_out;
pub mod plant;
pub mod render;
pub mod route;
pub mod vehicle;

pub use error::PlantError;
pub use light::{LightPhase, LightSchedule, TrafficLight};
pub use plant::{Plant, PlantConfig, ScriptedFrame, Tracking};
pub use render::{CameraViews, RenderPose, Renderer, View};
pub use route::{Projection, Route, RouteBuilder};
pub use vehicle::{Actuation, VehicleParams, VehicleState};
