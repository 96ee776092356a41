//! Plausibility limits of the physical inputs (ego speed, route target,
//! waypoints), shared by the CLI, the runtime, the bus contract and the plant
//! (`neat_models::limits` re-exports this module).
//!
//! The speed and target limits are the DBC signal ranges of `can/neat.dbc`
//! (`VSP_Speed`, `VSP_YawRate`, `RTG_TargetX`/`RTG_TargetY`), read from the
//! [`crate::spec`] tables generated from the DBC, so a value the CLI accepts
//! is one the bus can carry. The checks format nothing and allocate nothing;
//! the error carries the limit's name so that a refusal says which bound was
//! broken.

use crate::spec::{route_target, vehicle_speed};

/// Lowest plausible ego speed, m/s (the DBC's `VSP_Speed` minimum: NEAT
/// drives forward only, and the bus carries no reverse speed).
pub const MIN_SPEED_MPS: f64 = vehicle_speed::SPEED.min;

/// Highest plausible ego speed, m/s (the DBC's `VSP_Speed` maximum).
pub const MAX_SPEED_MPS: f64 = vehicle_speed::SPEED.max;

/// Largest yaw rate magnitude, rad/s (the DBC's `VSP_YawRate` range).
pub const MAX_YAW_RATE_RADPS: f64 = vehicle_speed::YAW_RATE.max;

/// Largest route target coordinate magnitude, per axis, m (the DBC's
/// `RTG_TargetX` / `RTG_TargetY` range).
pub const MAX_TARGET_M: f64 = route_target::TARGET_X.max;

/// Farthest plausible waypoint from the ego, m: the default of the runtime's
/// `control.max_waypoint_range_m` and the bound of `neat-rt control` input.
/// The BEV field NEAT sees is 256 px / 5.5 px/m = 46.5 m across.
pub const MAX_WAYPOINT_RANGE_M: f64 = 100.0;

/// A physical input outside its plausibility limit.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("{quantity} = {value} {unit} is outside [{min}, {max}] {unit} ({limit})")]
pub struct LimitError {
    /// What was checked, e.g. `speed` or `target[1]`.
    pub quantity: &'static str,
    /// The value found.
    pub value: f64,
    /// Lowest accepted value.
    pub min: f64,
    /// Highest accepted value.
    pub max: f64,
    /// Unit of the value and the bounds.
    pub unit: &'static str,
    /// Name of the limit, e.g. `MAX_SPEED_MPS, the DBC range of VSP_Speed`.
    pub limit: &'static str,
}

fn within(
    quantity: &'static str,
    value: f64,
    (min, max): (f64, f64),
    unit: &'static str,
    limit: &'static str,
) -> Result<(), LimitError> {
    // NaN fails both comparisons and is refused too.
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(LimitError {
            quantity,
            value,
            min,
            max,
            unit,
            limit,
        })
    }
}

/// Checks an ego speed against `MIN_SPEED_MPS..=MAX_SPEED_MPS`.
pub fn check_speed_mps(speed_mps: f64) -> Result<(), LimitError> {
    within(
        "speed",
        speed_mps,
        (MIN_SPEED_MPS, MAX_SPEED_MPS),
        "m/s",
        "MIN_SPEED_MPS..=MAX_SPEED_MPS, the DBC range of VSP_Speed",
    )
}

/// Checks both coordinates of a route target point against `±MAX_TARGET_M`.
pub fn check_target_m(target_m: [f64; 2]) -> Result<(), LimitError> {
    const LIMIT: &str = "MAX_TARGET_M, the DBC range of RTG_TargetX/RTG_TargetY";
    let range = (-MAX_TARGET_M, MAX_TARGET_M);
    within("target[0]", target_m[0], range, "m", LIMIT)?;
    within("target[1]", target_m[1], range, "m", LIMIT)
}

/// Checks that no waypoint lies farther than [`MAX_WAYPOINT_RANGE_M`] from
/// the ego; a NaN coordinate is refused. (The runtime checks its configured
/// `control.max_waypoint_range_m` instead, whose default this is.)
pub fn check_waypoints_m(waypoints_m: &[[f32; 2]]) -> Result<(), LimitError> {
    for w in waypoints_m {
        let d = libm::hypot(f64::from(w[0]), f64::from(w[1]));
        within(
            "waypoint distance",
            d,
            (0.0, MAX_WAYPOINT_RANGE_M),
            "m",
            "MAX_WAYPOINT_RANGE_M, the runtime's default control.max_waypoint_range_m",
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limits_are_the_dbc_ranges_on_both_sides() {
        assert_eq!(vehicle_speed::YAW_RATE.min, -MAX_YAW_RATE_RADPS);
        for s in [route_target::TARGET_X, route_target::TARGET_Y] {
            assert_eq!((s.min, s.max), (-MAX_TARGET_M, MAX_TARGET_M), "{}", s.name);
        }
    }

    #[test]
    fn limits_name_the_bound() {
        assert!(check_speed_mps(0.0).is_ok() && check_speed_mps(MAX_SPEED_MPS).is_ok());
        let e = check_speed_mps(-1e30).unwrap_err().to_string();
        assert!(e.contains("speed") && e.contains("MAX_SPEED_MPS"), "{e}");
        assert!(check_speed_mps(f64::NAN).is_err());
        assert!(check_speed_mps(100.01).is_err());
        assert!(check_target_m([300.0, -300.0]).is_ok());
        let e = check_target_m([1.0, 1e30]).unwrap_err();
        assert_eq!(e.quantity, "target[1]");
        assert!(e.to_string().contains("MAX_TARGET_M"), "{e}");
        assert!(check_waypoints_m(&[[3.0, -4.0], [60.0, -80.0]]).is_ok());
        let e = check_waypoints_m(&[[0.0, -1.0], [60.0, -81.0]]).unwrap_err();
        assert!(e.value > MAX_WAYPOINT_RANGE_M, "{e}");
        assert!(e.to_string().contains("MAX_WAYPOINT_RANGE_M"), "{e}");
        assert!(check_waypoints_m(&[[f32::NAN, 0.0]]).is_err());
    }
}
