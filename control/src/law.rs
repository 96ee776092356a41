//! The official NEAT `control_pid` law and the agent's post-processing, in
//! fixed point.
//!
//! Steps (official order): flip `y` of waypoints and target (forward
//! positive); desired speed = sum of consecutive waypoint distances
//! `* 2 / num_pairs`; aim = waypoint `i` whose segment midpoint norm is
//! nearest to `aim_dist` (first on ties); `aim_last` = last segment; angles
//! `degrees(pi/2 - atan2(y, x)) / 90` for aim, last segment and target; use
//! the target angle if `|angle_target| < |angle|` or
//! (`|angle_target - angle_last| > angle_thresh` and `target_y <
//! dist_thresh`); steer = turn PID, clipped to `[-1, 1]`; red light scales
//! the desired speed by `red_light_mult`; brake if `desired < brake_speed`
//! or `speed / desired > brake_ratio`; `delta = clip(desired - speed, 0,
//! clip_delta)`; throttle = speed PID, clipped to `[0, max_throttle]`, 0 when
//! braking. Post-processing (agent): `brake < 0.05 -> 0`, `throttle > brake
//! -> brake = 0`.
//!
//! Division by the desired speed is replaced by an exact cross-multiplied
//! comparison (`speed > ratio * desired` for `desired > 0`); for a desired
//! speed of exactly 0 the ratio rule brakes iff `speed > 0`, which is what
//! IEEE division gives (`+inf > ratio`, `0/0 = NaN` is false, `-inf` false).
//!
//! Error bounds against the exact law on the *float* inputs (Q16 LSB
//! `u = 2^-16 ≈ 1.53e-5`; every bound is for in-range inputs):
//! - each input is rounded to nearest: within `u/2`;
//! - a waypoint distance: `sqrt(2) u` from the rounded inputs plus `u/2`
//!   from the correctly rounded square root ([`crate::fx`]);
//! - desired speed: `2 (sqrt(2) + 1/2) u + u/2 ≈ 4.33 u ≈ 6.6e-5` m/s;
//!   `delta` adds the speed rounding: `≈ 7.4e-5` m/s;
//! - angles are computed from the inputs in a finer format, Q31.32 (`i64`),
//!   which holds every f32 with `|v| >= 2^-9` exactly (smaller ones within
//!   `2^-33` m), so the direction of even a very short last segment (a
//!   stopping car) is kept: angle error `<= 2^-33 * 2 sqrt(2) / (pi r)`
//!   (input, vector length `r` m) `+ 5e-9` (CORDIC) `+ u/2` (output
//!   rounding), i.e. `≈ 7.7e-6` (units of 90 degrees) for `r >= 1e-4` m;
//! - PID: `|out error| <= (|kp| + |ki| + 2 |kd|) * input error + u`, so with
//!   the official gains `|steer error| <= 2.1 * angle error` and
//!   `|throttle error| <= 7.5 * delta error ≈ 5.7e-4`.
//!
//! Discrete decisions (aim selection, target fallback, brake) are exact on
//! the Q16 values; they can differ from a float implementation only for
//! inputs within the above bounds of a threshold.

use crate::config::{ControllerConfig, MAX_PRED_LEN};
use crate::fx::{self, Conv, Q16};
use crate::pid::{PidConfigIssue, PidController, PidOptions};

/// Coordinate axis of a 2-D input, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Lateral, metres (index 0).
    X,
    /// Longitudinal, metres, forward negative (index 1).
    Y,
}

/// The input field a problem was found in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputField {
    /// `waypoints[index][axis]`.
    Waypoint {
        /// Waypoint index.
        index: usize,
        /// Coordinate.
        axis: Axis,
    },
    /// `speed_mps`.
    Speed,
    /// `target[axis]`.
    Target {
        /// Coordinate.
        axis: Axis,
    },
}

impl core::fmt::Display for InputField {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let ax = |a: &Axis| if *a == Axis::X { 0 } else { 1 };
        match self {
            Self::Waypoint { index, axis } => write!(f, "waypoints[{index}][{}]", ax(axis)),
            Self::Speed => write!(f, "speed"),
            Self::Target { axis } => write!(f, "target[{}]", ax(axis)),
        }
    }
}

/// Errors of the control law; none of them allocates.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// An input value is NaN or infinite; the controller state is unchanged.
    #[error("control input `{field}` is not finite ({value})")]
    NonFinite {
        /// The offending field.
        field: InputField,
        /// The value found.
        value: f32,
    },
    /// The number of waypoints is outside `2..=MAX_PRED_LEN`.
    #[error("control input `waypoints` has {found} points, expected 2..={max}")]
    WaypointCount {
        /// Number of waypoints given.
        found: usize,
        /// Largest supported count.
        max: usize,
    },
    /// A controller setting cannot be used as given (from `try_new`).
    #[error("controller setting `{field}`: {reason}")]
    Config {
        /// The setting, e.g. `controller.turn.kp`.
        field: &'static str,
        /// Why it is refused.
        reason: &'static str,
    },
}

bitflags::bitflags! {
    /// Conditions reported with a control output (saturations, held integrators).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
    pub struct ControlFlags: u16 {
        /// A waypoint coordinate lay outside the Q16 range and was saturated.
        const WAYPOINT_SATURATED = 1 << 0;
        /// The speed lay outside the Q16 range and was saturated.
        const SPEED_SATURATED = 1 << 1;
        /// A target coordinate lay outside the Q16 range and was saturated.
        const TARGET_SATURATED = 1 << 2;
        /// The desired speed exceeded the Q16 range and was saturated.
        const DESIRED_SPEED_SATURATED = 1 << 3;
        /// A PID output sum exceeded the Q16 range and was saturated.
        const PID_SATURATED = 1 << 4;
        /// The turn PID integrator was held (freeze or anti-windup).
        const TURN_INTEGRATOR_HELD = 1 << 5;
        /// The speed PID integrator was held (freeze or anti-windup).
        const SPEED_INTEGRATOR_HELD = 1 << 6;
        /// `new` replaced a controller setting it could not use (see `config_issue`).
        const CONFIG_ADJUSTED = 1 << 7;
    }
}

/// Optional behaviour beyond the official controller; `Default` is official.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerOptions {
    /// Options of the lateral (turn) PID.
    pub turn: PidOptions,
    /// Options of the longitudinal (speed) PID.
    pub speed: PidOptions,
}

impl ControllerOptions {
    /// Anti-windup on both PIDs, clamped to the law's own clips
    /// (steer `[-1, 1]`, throttle `[0, max_throttle]`).
    pub fn anti_windup_at_law_clips(cfg: &ControllerConfig) -> Self {
        Self {
            turn: PidOptions {
                output_limits: Some([-1.0, 1.0]),
                anti_windup: true,
            },
            speed: PidOptions {
                output_limits: Some([0.0, cfg.max_throttle]),
                anti_windup: true,
            },
        }
    }
}

/// One control step's input, official conventions (metres, ego frame,
/// `x` right, `y` forward negative).
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    /// Future waypoints (`plan` output after `seq_len`), 2..=8 points.
    /// [`crate::Waypoints`] derefs to this slice.
    pub waypoints_m: &'a [[f32; 2]],
    /// Measured vehicle speed, m/s.
    pub speed_mps: f32,
    /// Route target point `[x, y]`, metres.
    pub target_m: [f32; 2],
    /// Red light detected (official: red-light query count > 0).
    pub red_light: bool,
}

/// Raw Q16 values of one step (bit-exact across platforms).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControlRaw {
    /// Steering command in `[-1, 1]`.
    pub steer: Q16,
    /// Throttle command in `[0, max_throttle]`.
    pub throttle: Q16,
    /// Brake command, 0 or 1.
    pub brake: Q16,
    /// Desired speed, m/s.
    pub desired_speed: Q16,
    /// Angle of the aim point, units of 90 degrees.
    pub angle: Q16,
    /// Angle of the last waypoint segment.
    pub angle_last: Q16,
    /// Angle of the target point.
    pub angle_target: Q16,
    /// Angle fed to the turn PID.
    pub angle_final: Q16,
    /// Speed error fed to the speed PID, m/s.
    pub delta: Q16,
    /// Aim point `[x, y]` (flipped frame, forward positive), metres.
    pub aim: [Q16; 2],
}

/// The official metadata of one step, as floats.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlMetadata {
    /// Desired speed, m/s.
    pub desired_speed: f32,
    /// Angle of the aim point, units of 90 degrees.
    pub angle: f32,
    /// Angle of the last waypoint segment.
    pub angle_last: f32,
    /// Angle of the target point.
    pub angle_target: f32,
    /// Angle fed to the turn PID.
    pub angle_final: f32,
    /// Speed error fed to the speed PID, m/s.
    pub delta: f32,
    /// Aim point `[x, y]` (flipped frame, forward positive), metres.
    pub aim: [f32; 2],
    /// Whether the target point was used for steering.
    pub used_target: bool,
}

/// One step's commands, metadata, raw values and flags.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// Steering command in `[-1, 1]`.
    pub steer: f32,
    /// Throttle command in `[0, max_throttle]`.
    pub throttle: f32,
    /// Brake command, 0.0 or 1.0 (after the agent's post-processing).
    pub brake: f32,
    /// Official metadata as floats.
    pub metadata: ControlMetadata,
    /// The same values as raw Q16.
    pub raw: ControlRaw,
    /// Saturations and held integrators of this step.
    pub flags: ControlFlags,
}

/// Controller constants converted to raw Q16 once.
#[derive(Debug, Clone, Copy)]
struct LawConsts {
    aim_dist2: i64,
    /// `angle_thresh` in the fine angle scale (units of 90 degrees * 2^40).
    angle_thresh_fine: i64,
    /// `dist_thresh_m` in the fine position format (Q31.32).
    dist_thresh_fine: i64,
    red_light_mult: i64,
    max_throttle: i64,
    brake_speed: i64,
    brake_ratio: i64,
    clip_delta: i64,
}

/// The NEAT controller: control law plus turn and speed PIDs, in fixed point.
/// No allocation after `new`; `step` is O(pred_len + window-independent).
#[derive(Debug, Clone)]
pub struct NeatController {
    consts: LawConsts,
    turn: PidController,
    speed: PidController,
    config_issue: Option<(&'static str, &'static str)>,
}

fn law_const(field: &'static str, v: f32, issue: &mut Option<(&'static str, &'static str)>) -> i64 {
    match fx::conv_f32(v) {
        Conv::Exact(r) => r as i64,
        Conv::Saturated(r) => {
            issue.get_or_insert((field, "outside the Q16 range +-32767.99"));
            r as i64
        }
        Conv::NonFinite => {
            issue.get_or_insert((field, "must be finite"));
            0
        }
    }
}

/// A constant in a fine scale (`frac_bits` fractional bits, `i64`), range
/// checked as a Q16 value; rounded to nearest.
fn fine_const(
    field: &'static str,
    v: f32,
    frac_bits: u32,
    issue: &mut Option<(&'static str, &'static str)>,
) -> i64 {
    let q16 = law_const(field, v, issue);
    if matches!(fx::conv_f32(v), Conv::Exact(_)) {
        // Construction time only. f32 -> f64 and the power-of-two scaling are
        // exact; |v| < 2^15 and frac_bits <= 40 fit i64. Rounding half away
        // from zero is exact, so `libm::round` equals `f64::round`.
        libm::round(v as f64 * (1u64 << frac_bits) as f64) as i64
    } else {
        q16 << (frac_bits - 16)
    }
}

fn pid_issue(prefix: &'static str, i: PidConfigIssue) -> (&'static str, &'static str) {
    let (f, reason) = i.describe();
    let field = match (prefix, f) {
        ("turn", "kp") => "controller.turn.kp",
        ("turn", "ki") => "controller.turn.ki",
        ("turn", "kd") => "controller.turn.kd",
        ("turn", "n") => "controller.turn.n",
        ("turn", _) => "options.turn.output_limits",
        (_, "kp") => "controller.speed.kp",
        (_, "ki") => "controller.speed.ki",
        (_, "kd") => "controller.speed.kd",
        (_, "n") => "controller.speed.n",
        _ => "options.speed.output_limits",
    };
    (field, reason)
}

/// Brings one input float into raw Q16 and the fine Q31.32 format (used for
/// angles), naming the field on failure.
#[inline]
fn input(
    v: f32,
    field: InputField,
    flag: ControlFlags,
    flags: &mut ControlFlags,
) -> Result<(i64, i64), ControlError> {
    let conv = fx::conv_f32(v);
    match conv {
        Conv::Exact(r) => Ok((r as i64, fx::fine_f32(v, conv))),
        Conv::Saturated(r) => {
            *flags |= flag;
            Ok((r as i64, fx::fine_f32(v, conv)))
        }
        Conv::NonFinite => Err(ControlError::NonFinite { field, value: v }),
    }
}

impl NeatController {
    /// Builds the controller from the official constants; never fails and
    /// never allocates. Settings it cannot use are replaced (see
    /// [`NeatController::config_issue`]) and every output then carries
    /// [`ControlFlags::CONFIG_ADJUSTED`]. Use [`NeatController::try_new`] to refuse them.
    pub fn new(cfg: &ControllerConfig, opts: ControllerOptions) -> Self {
        let mut issue = None;
        let consts = LawConsts {
            aim_dist2: 2 * law_const("controller.aim_dist_m", cfg.aim_dist_m, &mut issue),
            angle_thresh_fine: fine_const(
                "controller.angle_thresh",
                cfg.angle_thresh,
                fx::QT_FRAC_BITS,
                &mut issue,
            ),
            dist_thresh_fine: fine_const(
                "controller.dist_thresh_m",
                cfg.dist_thresh_m,
                fx::FINE_FRAC_BITS,
                &mut issue,
            ),
            red_light_mult: law_const("controller.red_light_mult", cfg.red_light_mult, &mut issue),
            max_throttle: law_const("controller.max_throttle", cfg.max_throttle, &mut issue),
            brake_speed: law_const(
                "controller.brake_speed_mps",
                cfg.brake_speed_mps,
                &mut issue,
            ),
            brake_ratio: law_const("controller.brake_ratio", cfg.brake_ratio, &mut issue),
            clip_delta: law_const("controller.clip_delta_mps", cfg.clip_delta_mps, &mut issue),
        };
        let turn = PidController::new(&cfg.turn, opts.turn);
        let speed = PidController::new(&cfg.speed, opts.speed);
        if issue.is_none() {
            issue = turn.config_issue().map(|i| pid_issue("turn", i));
        }
        if issue.is_none() {
            issue = speed.config_issue().map(|i| pid_issue("speed", i));
        }
        Self {
            consts,
            turn,
            speed,
            config_issue: issue,
        }
    }

    /// Like [`NeatController::new`], but refuses any setting `new` would replace.
    pub fn try_new(cfg: &ControllerConfig, opts: ControllerOptions) -> Result<Self, ControlError> {
        let c = Self::new(cfg, opts);
        match c.config_issue {
            Some((field, reason)) => Err(ControlError::Config { field, reason }),
            None => Ok(c),
        }
    }

    /// The first setting `new` replaced, as `(field, reason)`, if any.
    pub fn config_issue(&self) -> Option<(&'static str, &'static str)> {
        self.config_issue
    }

    /// Clears both PID histories (windows of zeros), as a fresh official
    /// controller. The freeze setting is kept.
    pub fn reset(&mut self) {
        self.turn.reset();
        self.speed.reset();
    }

    /// Holds both PID integrators while `true` (supervisor safe stop).
    pub fn set_integrators_frozen(&mut self, frozen: bool) {
        self.turn.set_frozen(frozen);
        self.speed.set_frozen(frozen);
    }

    /// Whether the integrators are frozen.
    pub fn integrators_frozen(&self) -> bool {
        self.turn.is_frozen()
    }

    /// One control step. Validates every input before touching any state:
    /// an error leaves the controller unchanged. No allocation.
    pub fn step(&mut self, inp: &ControlInput<'_>) -> Result<ControlOutput, ControlError> {
        let c = self.consts;
        let mut flags = if self.config_issue.is_some() {
            ControlFlags::CONFIG_ADJUSTED
        } else {
            ControlFlags::empty()
        };
        let count = inp.waypoints_m.len();
        if !(2..=MAX_PRED_LEN).contains(&count) {
            return Err(ControlError::WaypointCount {
                found: count,
                max: MAX_PRED_LEN,
            });
        }
        // Convert and flip y (forward positive). Symmetric saturation makes
        // the negation overflow-free. `wp` is Q16; `fine` the same points in
        // Q31.32, used only for the angles.
        let mut wp = [[0i64; 2]; MAX_PRED_LEN];
        let mut fine = [[0i64; 2]; MAX_PRED_LEN];
        for (index, src) in inp.waypoints_m.iter().enumerate() {
            let f = ControlFlags::WAYPOINT_SATURATED;
            let field = |axis| InputField::Waypoint { index, axis };
            let (x, x_fine) = input(src[0], field(Axis::X), f, &mut flags)?;
            let (y, y_fine) = input(src[1], field(Axis::Y), f, &mut flags)?;
            wp[index] = [x, -y];
            fine[index] = [x_fine, -y_fine];
        }
        let sf = ControlFlags::SPEED_SATURATED;
        let (speed, _) = input(inp.speed_mps, InputField::Speed, sf, &mut flags)?;
        let tf = ControlFlags::TARGET_SATURATED;
        let target = |axis| InputField::Target { axis };
        let (_, tx_fine) = input(inp.target_m[0], target(Axis::X), tf, &mut flags)?;
        let (_, ty_fine) = input(inp.target_m[1], target(Axis::Y), tf, &mut flags)?;
        let ty_fine = -ty_fine;
        let wp = &wp[..count];
        let pairs = (count - 1) as i64;

        // Desired speed and aim point. Midpoint norms are kept doubled
        // (norm of the sum) so no precision is lost to the halving.
        let mut dist_sum = 0i64;
        let mut best2 = 100_000 * 2 * fx::ONE_RAW;
        let mut aim_i = 0;
        for i in 0..count - 1 {
            let (a, b) = (wp[i], wp[i + 1]);
            dist_sum += fx::hypot_round(b[0] - a[0], b[1] - a[1]);
            let norm2 = fx::hypot_round(b[0] + a[0], b[1] + a[1]);
            if (c.aim_dist2 - best2).abs() > (c.aim_dist2 - norm2).abs() {
                aim_i = i;
                best2 = norm2;
            }
        }
        let aim = wp[aim_i];
        let mut desired = fx::div_round(2 * dist_sum, pairs);
        if inp.red_light {
            desired = fx::mul_q16(desired, c.red_light_mult);
        }
        let (desired32, ds_sat) = fx::sat_i32(desired);
        if ds_sat {
            flags |= ControlFlags::DESIRED_SPEED_SATURATED;
        }
        let desired = desired32 as i64;

        // Angles from the fine points: the f32 inputs exactly (for |v| >=
        // 2^-9 m), so even a very short last segment keeps its direction.
        let (l, p) = (fine[count - 1], fine[count - 2]);
        let last = [l[0] - p[0], l[1] - p[1]];
        // The fallback decision is taken on the fine angles (error < 5e-9),
        // so it agrees with a float implementation except within ~1e-8 of
        // a threshold; the PID gets the angle rounded to Q16.
        let angle_f = fx::angle_fine(fine[aim_i][1], fine[aim_i][0]);
        let angle_last_f = fx::angle_fine(last[1], last[0]);
        let angle_target_f = fx::angle_fine(ty_fine, tx_fine);
        let used_target = angle_target_f.abs() < angle_f.abs()
            || ((angle_target_f - angle_last_f).abs() > c.angle_thresh_fine
                && ty_fine < c.dist_thresh_fine);
        let angle = fx::fine_angle_to_q16(angle_f) as i64;
        let angle_last = fx::fine_angle_to_q16(angle_last_f) as i64;
        let angle_target = fx::fine_angle_to_q16(angle_target_f) as i64;
        let angle_final = if used_target { angle_target } else { angle };

        let t = self.turn.step(Q16::from_bits(angle_final as i32));
        let steer = (t.output.to_bits() as i64).clamp(-fx::ONE_RAW, fx::ONE_RAW);

        // speed / desired > ratio, without dividing (exact on the Q16 values).
        let lhs = speed as i128 * fx::ONE_RAW as i128;
        let rhs = c.brake_ratio as i128 * desired as i128;
        let ratio_brake = match desired.signum() {
            1 => lhs > rhs,
            -1 => lhs < rhs,
            _ => speed > 0,
        };
        let braking = desired < c.brake_speed || ratio_brake;

        let delta = (desired - speed).clamp(0, c.clip_delta.max(0));
        let s = self.speed.step(Q16::from_bits(delta as i32));
        let mut throttle = (s.output.to_bits() as i64).clamp(0, c.max_throttle.max(0));
        if braking {
            throttle = 0;
        }

        // Agent post-processing.
        let mut brake = if braking { fx::ONE_RAW } else { 0 };
        if brake < BRAKE_MIN_RAW {
            brake = 0;
        }
        if throttle > brake {
            brake = 0;
        }

        flags.set(ControlFlags::PID_SATURATED, t.saturated || s.saturated);
        flags.set(ControlFlags::TURN_INTEGRATOR_HELD, t.integrator_held);
        flags.set(ControlFlags::SPEED_INTEGRATOR_HELD, s.integrator_held);

        let q = |v: i64| Q16::from_bits(v as i32);
        let raw = ControlRaw {
            steer: q(steer),
            throttle: q(throttle),
            brake: q(brake),
            desired_speed: q(desired),
            angle: q(angle),
            angle_last: q(angle_last),
            angle_target: q(angle_target),
            angle_final: q(angle_final),
            delta: q(delta),
            aim: [q(aim[0]), q(aim[1])],
        };
        let f = |v: Q16| fx::to_f32(v.to_bits());
        Ok(ControlOutput {
            steer: f(raw.steer),
            throttle: f(raw.throttle),
            brake: f(raw.brake),
            metadata: ControlMetadata {
                desired_speed: f(raw.desired_speed),
                angle: f(raw.angle),
                angle_last: f(raw.angle_last),
                angle_target: f(raw.angle_target),
                angle_final: f(raw.angle_final),
                delta: f(raw.delta),
                aim: [f(raw.aim[0]), f(raw.aim[1])],
                used_target,
            },
            raw,
            flags,
        })
    }
}

/// The agent's brake threshold 0.05 in raw Q16 (round(0.05 * 2^16)).
const BRAKE_MIN_RAW: i64 = 3277;

#[cfg(test)]
#[path = "law_tests.rs"]
mod tests;
