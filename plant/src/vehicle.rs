//! Kinematic bicycle with first-order actuator lag, speed dynamics and limits.
//!
//! World frame: metres, `x` east, `y` north, yaw counter-clockwise from `+x`
//! (right-handed). The reference point is the rear axle, where the kinematic
//! bicycle has no side slip; the NEAT ego frame of [`crate::frames`] is centred
//! on it too.

use crate::error::{check_params, param, PlantError};
use nalgebra::{Point2, Vector2};
use neat_models::check::Rule;

/// Physical constants of the simulated vehicle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleParams {
    /// Distance between the axles, metres.
    pub wheelbase_m: f64,
    /// Road-wheel angle at steer command +-1, radians.
    pub max_steer_rad: f64,
    /// Largest rate of the road-wheel angle, rad/s.
    pub max_steer_rate_rad_s: f64,
    /// Time constant of the steering actuator, seconds.
    pub steer_tau_s: f64,
    /// Time constant of the drive torque, seconds.
    pub throttle_tau_s: f64,
    /// Time constant of the brake pressure, seconds.
    pub brake_tau_s: f64,
    /// Acceleration at full throttle from standstill, m/s^2.
    pub max_accel_mps2: f64,
    /// Deceleration at full brake, m/s^2.
    pub max_brake_decel_mps2: f64,
    /// Aerodynamic drag: deceleration = `drag_per_m * v^2`, 1/m.
    pub drag_per_m: f64,
    /// Rolling resistance while moving, m/s^2.
    pub rolling_decel_mps2: f64,
    /// Top speed, m/s (the speed is clamped to it).
    pub max_speed_mps: f64,
}

impl Default for VehicleParams {
    /// A mid-size passenger car (CARLA's default Lincoln MKZ is close to this).
    fn default() -> Self {
        Self {
            wheelbase_m: 2.9,
            max_steer_rad: 70f64.to_radians() * 0.5, // ~35 deg road-wheel angle
            max_steer_rate_rad_s: 1.0,
            steer_tau_s: 0.1,
            throttle_tau_s: 0.2,
            brake_tau_s: 0.15,
            max_accel_mps2: 3.0,
            max_brake_decel_mps2: 8.0,
            drag_per_m: 0.0004,
            rolling_decel_mps2: 0.1,
            max_speed_mps: 30.0,
        }
    }
}

impl VehicleParams {
    /// Checks that every constant is finite and in a physical range.
    pub fn validate(&self) -> Result<(), PlantError> {
        check_params(&[
            ("wheelbase_m", self.wheelbase_m, Rule::Positive),
            ("max_steer_rad", self.max_steer_rad, Rule::Positive),
        ])?;
        if self.max_steer_rad >= std::f64::consts::FRAC_PI_2 {
            return Err(param(
                "max_steer_rad",
                self.max_steer_rad,
                "must be below pi/2",
            ));
        }
        check_params(&[
            (
                "max_steer_rate_rad_s",
                self.max_steer_rate_rad_s,
                Rule::Positive,
            ),
            ("steer_tau_s", self.steer_tau_s, Rule::NonNegative),
            ("throttle_tau_s", self.throttle_tau_s, Rule::NonNegative),
            ("brake_tau_s", self.brake_tau_s, Rule::NonNegative),
            ("max_accel_mps2", self.max_accel_mps2, Rule::Positive),
            (
                "max_brake_decel_mps2",
                self.max_brake_decel_mps2,
                Rule::Positive,
            ),
            ("drag_per_m", self.drag_per_m, Rule::NonNegative),
            (
                "rolling_decel_mps2",
                self.rolling_decel_mps2,
                Rule::NonNegative,
            ),
            ("max_speed_mps", self.max_speed_mps, Rule::Positive),
        ])
    }
}

/// The command the vehicle executes: the bus contract's [`Actuation`]
/// (steer, throttle and brake in the NEAT / CARLA convention; its runtime
/// state is what the CAN node judges, the dynamics ignore it).
pub use neat_can::Actuation;

/// Full brake, no throttle, wheels straight: what a safe stop commands.
pub const FULL_BRAKE: Actuation = Actuation {
    steer: 0.0,
    throttle: 0.0,
    brake: 1.0,
    state: neat_can::RuntimeState::SafeStop,
};

/// Checks the ranges of a command; NaN and infinities are refused, naming
/// the field.
pub fn validate_command(cmd: &Actuation) -> Result<(), PlantError> {
    let check = |field, v: f32, lo: f32, range| {
        if v.is_finite() && (lo..=1.0).contains(&v) {
            Ok(())
        } else {
            Err(PlantError::Actuation {
                field,
                value: v,
                range,
            })
        }
    };
    check("steer", cmd.steer, -1.0, "[-1, 1]")?;
    check("throttle", cmd.throttle, 0.0, "[0, 1]")?;
    check("brake", cmd.brake, 0.0, "[0, 1]")
}

/// The continuous state of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// Rear-axle position in the world frame, metres.
    pub position_m: Point2<f64>,
    /// Heading, radians counter-clockwise from world `+x`, wrapped to (-pi, pi].
    pub yaw_rad: f64,
    /// Longitudinal speed, m/s (never negative: the plant has no reverse gear).
    pub speed_mps: f64,
    /// Actual road-wheel angle, radians, positive = right turn (NEAT steer sign).
    pub steer_rad: f64,
    /// Actual (lagged) throttle, 0 ..= 1.
    pub throttle: f64,
    /// Actual (lagged) brake, 0 ..= 1.
    pub brake: f64,
    /// Yaw rate over the last step, rad/s, counter-clockwise positive.
    pub yaw_rate_rad_s: f64,
    /// Longitudinal acceleration over the last step, m/s^2.
    pub accel_mps2: f64,
}

impl VehicleState {
    /// At rest at `position_m`, heading `yaw_rad`, actuators released.
    pub fn at_rest(position_m: Point2<f64>, yaw_rad: f64) -> Self {
        Self {
            position_m,
            yaw_rad: wrap_angle(yaw_rad),
            speed_mps: 0.0,
            steer_rad: 0.0,
            throttle: 0.0,
            brake: 0.0,
            yaw_rate_rad_s: 0.0,
            accel_mps2: 0.0,
        }
    }

    /// Unit vector of the heading in the world frame.
    pub fn forward(&self) -> Vector2<f64> {
        Vector2::new(self.yaw_rad.cos(), self.yaw_rad.sin())
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut w = a.rem_euclid(TAU);
    if w > PI {
        w -= TAU;
    }
    w
}

/// Exact discretisation of a first-order lag `x' = (u - x) / tau` over `dt`:
/// stable for any step and tau (tau 0 means no lag).
fn lag(x: f64, u: f64, tau_s: f64, dt_s: f64) -> f64 {
    if tau_s <= 0.0 {
        u
    } else {
        u + (x - u) * (-dt_s / tau_s).exp()
    }
}

/// Advances `s` by one step of `dt_s` seconds under command `cmd`.
///
/// Order: actuators lag toward the command (steer also rate-limited), then the
/// speed integrates the net acceleration (clamped to `[0, max_speed]`: brake and
/// resistances stop the car, they never push it backwards), then the pose moves
/// along the exact arc of the kinematic bicycle at the mean speed of the step.
pub fn step(p: &VehicleParams, s: &mut VehicleState, cmd: &Actuation, dt_s: f64) {
    // Actuators.
    let steer_target = (cmd.steer as f64).clamp(-1.0, 1.0) * p.max_steer_rad;
    let lagged = lag(s.steer_rad, steer_target, p.steer_tau_s, dt_s);
    let max_delta = p.max_steer_rate_rad_s * dt_s;
    s.steer_rad = s.steer_rad + (lagged - s.steer_rad).clamp(-max_delta, max_delta);
    s.throttle = lag(
        s.throttle,
        (cmd.throttle as f64).clamp(0.0, 1.0),
        p.throttle_tau_s,
        dt_s,
    );
    s.brake = lag(
        s.brake,
        (cmd.brake as f64).clamp(0.0, 1.0),
        p.brake_tau_s,
        dt_s,
    );

    // Speed.
    let v0 = s.speed_mps;
    let drive = s.throttle * p.max_accel_mps2;
    let resist = s.brake * p.max_brake_decel_mps2
        + p.drag_per_m * v0 * v0
        + if v0 > 0.0 { p.rolling_decel_mps2 } else { 0.0 };
    let v1 = if v0 <= 0.0 && drive <= resist {
        0.0 // static: resistances only hold the car
    } else {
        (v0 + (drive - resist) * dt_s).clamp(0.0, p.max_speed_mps)
    };
    s.accel_mps2 = (v1 - v0) / dt_s;
    s.speed_mps = v1;

    // Pose: the bicycle turns with curvature tan(delta)/L; NEAT steer positive
    // is a right turn, i.e. clockwise, i.e. negative yaw rate.
    let v = 0.5 * (v0 + v1);
    let curvature = -s.steer_rad.tan() / p.wheelbase_m;
    let ds = v * dt_s;
    let dyaw = curvature * ds;
    let (sin0, cos0) = s.yaw_rad.sin_cos();
    let delta = if dyaw.abs() < 1e-9 {
        Vector2::new(cos0 * ds, sin0 * ds)
    } else {
        let (sin1, cos1) = (s.yaw_rad + dyaw).sin_cos();
        Vector2::new(sin1 - sin0, cos0 - cos1) / curvature
    };
    s.position_m += delta;
    s.yaw_rad = wrap_angle(s.yaw_rad + dyaw);
    s.yaw_rate_rad_s = dyaw / dt_s;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> VehicleParams {
        VehicleParams::default()
    }

    #[test]
    fn lag_reaches_63_percent_at_tau() {
        let mut params = p();
        params.throttle_tau_s = 0.5;
        let mut s = VehicleState::at_rest(Point2::origin(), 0.0);
        let cmd = Actuation {
            throttle: 1.0,
            ..Default::default()
        };
        let dt = 0.001;
        for _ in 0..500 {
            step(&params, &mut s, &cmd, dt);
        }
        let expect = 1.0 - (-1.0f64).exp();
        assert!((s.throttle - expect).abs() < 1e-9, "{}", s.throttle);
        // Independent of the step size (exact discretisation).
        let mut s2 = VehicleState::at_rest(Point2::origin(), 0.0);
        for _ in 0..50 {
            step(&params, &mut s2, &cmd, 0.01);
        }
        assert!((s2.throttle - expect).abs() < 1e-9);
        // Release: decays back with the same constant.
        for _ in 0..500 {
            step(&params, &mut s, &Actuation::default(), dt);
        }
        assert!((s.throttle - expect * (-1.0f64).exp()).abs() < 1e-9);
    }

    #[test]
    fn steer_is_rate_limited_and_bounded() {
        let params = p();
        let mut s = VehicleState::at_rest(Point2::origin(), 0.0);
        let cmd = Actuation {
            steer: 1.0,
            ..Default::default()
        };
        let dt = 0.01;
        step(&params, &mut s, &cmd, dt);
        assert!((s.steer_rad - params.max_steer_rate_rad_s * dt).abs() < 1e-12);
        for _ in 0..500 {
            step(&params, &mut s, &cmd, dt);
        }
        assert!((s.steer_rad - params.max_steer_rad).abs() < 1e-6);
    }

    #[test]
    fn circle_radius_matches_bicycle_geometry() {
        let params = p();
        let mut s = VehicleState::at_rest(Point2::origin(), 0.0);
        s.speed_mps = 5.0;
        s.steer_rad = -0.2; // left turn, held
        let cmd = Actuation {
            steer: (-0.2 / params.max_steer_rad) as f32,
            ..Default::default()
        };
        let mut params_no_resist = params;
        params_no_resist.drag_per_m = 0.0;
        params_no_resist.rolling_decel_mps2 = 0.0;
        let r = params.wheelbase_m / 0.2f64.tan();
        let centre = Point2::new(0.0, r);
        for _ in 0..2000 {
            step(&params_no_resist, &mut s, &cmd, 0.005);
            let d = (s.position_m - centre).norm();
            assert!((d - r).abs() < 1e-3, "radius {d} vs {r}");
        }
        assert!(s.yaw_rate_rad_s > 0.0, "left turn is counter-clockwise");
    }

    #[test]
    fn no_reverse_and_top_speed() {
        let params = p();
        let mut s = VehicleState::at_rest(Point2::origin(), 0.0);
        for _ in 0..100 {
            step(&params, &mut s, &FULL_BRAKE, 0.01);
        }
        assert_eq!(s.speed_mps, 0.0);
        assert_eq!(s.position_m, Point2::origin());
        let full = Actuation {
            throttle: 1.0,
            ..Default::default()
        };
        for _ in 0..20_000 {
            step(&params, &mut s, &full, 0.01);
        }
        assert!(s.speed_mps <= params.max_speed_mps);
        assert!(s.speed_mps > 20.0);
    }

    #[test]
    fn bad_commands_and_params_are_named() {
        let e = validate_command(&Actuation {
            steer: f32::NAN,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("`steer`"), "{e}");
        let e = validate_command(&Actuation {
            brake: 1.5,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("`brake`"), "{e}");
        let mut params = p();
        params.wheelbase_m = -1.0;
        assert!(params
            .validate()
            .unwrap_err()
            .to_string()
            .contains("wheelbase_m"));
        assert!(
            (wrap_angle(2.5 * std::f64::consts::PI) - std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
        assert!(
            (wrap_angle(-1.5 * std::f64::consts::PI) - std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
    }
}
