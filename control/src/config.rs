//! The constants of the control law (the official NEAT `control_pid`
//! defaults) and the waypoint bound. With the `serde` feature the types
//! (de)serialise with unknown fields refused, as the runtime and model
//! configuration files expect.

/// Most future waypoints the control law (and the network's decoder) take.
pub const MAX_PRED_LEN: usize = 8;

/// Decoded future waypoints, metres (ego frame, `x` right, `y` forward
/// negative), at most [`MAX_PRED_LEN`]; derefs to the slice that
/// [`crate::ControlInput::waypoints_m`] takes.
pub type Waypoints = heapless::Vec<[f32; 2], MAX_PRED_LEN>;

/// Gains and window length of one official-style PID controller.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields)
)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f32,
    /// Integral gain (applied to the window mean of the errors).
    pub ki: f32,
    /// Derivative gain (applied to the last error difference).
    pub kd: f32,
    /// Length of the error window, in control steps.
    pub n: usize,
}

/// Constants of the official NEAT `control_pid` law.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct ControllerConfig {
    /// Distance around which the aim point is searched, metres.
    pub aim_dist_m: f32,
    /// Angle disagreement (units of 90 degrees) above which the target point is used.
    pub angle_thresh: f32,
    /// Target-point forward distance below which the outlier rule applies, metres.
    pub dist_thresh_m: f32,
    /// Lateral (steering) PID.
    pub turn: PidGains,
    /// Longitudinal (speed) PID.
    pub speed: PidGains,
    /// Factor on the desired speed while a red light is detected.
    pub red_light_mult: f32,
    /// Upper limit of the throttle command.
    pub max_throttle: f32,
    /// Desired speed below which the brake is applied, m/s.
    pub brake_speed_mps: f32,
    /// Ratio speed / desired speed above which the brake is applied.
    pub brake_ratio: f32,
    /// Upper clip of the speed error fed to the speed PID, m/s.
    pub clip_delta_mps: f32,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            aim_dist_m: 4.0,
            angle_thresh: 0.3,
            dist_thresh_m: 10.0,
            turn: PidGains {
                kp: 0.75,
                ki: 0.75,
                kd: 0.3,
                n: 40,
            },
            speed: PidGains {
                kp: 5.0,
                ki: 0.5,
                kd: 1.0,
                n: 40,
            },
            red_light_mult: 0.0,
            max_throttle: 0.75,
            brake_speed_mps: 0.4,
            brake_ratio: 1.1,
            clip_delta_mps: 0.25,
        }
    }
}
