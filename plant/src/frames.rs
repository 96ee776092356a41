//! World frame to the NEAT ego frame.
//!
//! The NEAT ego frame (see `neat_models::bev`) is centred on the vehicle with
//! `x` lateral, positive to the right, and `y` longitudinal with forward
//! *negative*, in metres. The plant's world frame is right-handed (`x` east,
//! `y` north, yaw counter-clockwise), so for heading `yaw` the vehicle's
//! forward unit vector is `(cos yaw, sin yaw)` and its right unit vector is
//! `(sin yaw, -cos yaw)`.

use crate::vehicle::VehicleState;
use nalgebra::{Point2, Vector2};
use neat_models::bev::EgoPointM;

/// Expresses world point `p` in the NEAT ego frame of a vehicle at `origin_m`
/// with heading `yaw_rad`.
pub fn world_to_ego(p: Point2<f64>, origin_m: Point2<f64>, yaw_rad: f64) -> EgoPointM {
    let d: Vector2<f64> = p - origin_m;
    let (s, c) = yaw_rad.sin_cos();
    let forward = d.x * c + d.y * s;
    let right = d.x * s - d.y * c;
    EgoPointM::new(right as f32, (-forward) as f32)
}

/// Inverse of [`world_to_ego`].
pub fn ego_to_world(e: EgoPointM, origin_m: Point2<f64>, yaw_rad: f64) -> Point2<f64> {
    let (s, c) = yaw_rad.sin_cos();
    let right = e.x as f64;
    let forward = -(e.y as f64);
    origin_m + Vector2::new(forward * c + right * s, forward * s - right * c)
}

/// [`world_to_ego`] for the vehicle's current pose.
pub fn to_vehicle_ego(p: Point2<f64>, v: &VehicleState) -> EgoPointM {
    world_to_ego(p, v.position_m, v.yaw_rad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn ahead_is_negative_y_right_is_positive_x() {
        // Heading north (yaw pi/2): a point 10 m north is 10 m ahead.
        let o = Point2::new(3.0, 4.0);
        let e = world_to_ego(Point2::new(3.0, 14.0), o, FRAC_PI_2);
        assert!(e.x.abs() < 1e-6 && (e.y + 10.0).abs() < 1e-6, "{e:?}");
        // East of a north-facing car is to its right.
        let e = world_to_ego(Point2::new(5.0, 4.0), o, FRAC_PI_2);
        assert!((e.x - 2.0).abs() < 1e-6 && e.y.abs() < 1e-6, "{e:?}");
        let back = ego_to_world(EgoPointM::new(1.5, -7.0), o, 0.7);
        let again = world_to_ego(back, o, 0.7);
        assert!((again.x - 1.5).abs() < 1e-5 && (again.y + 7.0).abs() < 1e-5);
    }
}
