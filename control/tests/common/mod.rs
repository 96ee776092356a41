//! A float (f64) port of the official NEAT `PIDController` and `control_pid`
//! plus the agent's post-processing, kept in the tests as the reference the
//! fixed-point controller is compared against. Written from the official
//! semantics; inputs are the same f32 values the fixed-point code receives.

#![allow(dead_code)]

use neat_control::ControllerConfig;
use std::collections::VecDeque;

/// Official `PIDController`: window of `n` zeros, mean integral, last difference.
pub struct FloatPid {
    kp: f64,
    ki: f64,
    kd: f64,
    window: VecDeque<f64>,
}

impl FloatPid {
    pub fn new(kp: f32, ki: f32, kd: f32, n: usize) -> Self {
        Self {
            kp: kp as f64,
            ki: ki as f64,
            kd: kd as f64,
            window: std::iter::repeat_n(0.0, n).collect(),
        }
    }

    pub fn step(&mut self, e: f64) -> f64 {
        self.window.pop_front();
        self.window.push_back(e);
        let n = self.window.len();
        let integral = self.window.iter().sum::<f64>() / n as f64;
        let derivative = self.window[n - 1] - self.window[n - 2];
        self.kp * e + self.ki * integral + self.kd * derivative
    }
}

/// One step's result of the float law.
#[derive(Debug, Clone, Copy)]
pub struct FloatOut {
    pub steer: f64,
    pub throttle: f64,
    pub brake: f64,
    pub desired_speed: f64,
    pub angle: f64,
    pub angle_last: f64,
    pub angle_target: f64,
    pub angle_final: f64,
    pub delta: f64,
    pub aim: [f64; 2],
}

/// Official `angle = degrees(pi/2 - atan2(y, x)) / 90`.
pub fn angle(v: [f64; 2]) -> f64 {
    (std::f64::consts::FRAC_PI_2 - v[1].atan2(v[0])).to_degrees() / 90.0
}

fn norm(v: [f64; 2]) -> f64 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

/// The geometric part of the law (no PID state): desired speed, aim, angles.
pub struct Geometry {
    pub wp: Vec<[f64; 2]>,
    pub target: [f64; 2],
    pub desired_speed: f64,
    pub aim: [f64; 2],
    pub aim_last: [f64; 2],
    /// (|aim_dist - best_norm|, |aim_dist - norm|) of every aim comparison.
    pub aim_comparisons: Vec<(f64, f64)>,
}

pub fn geometry(cfg: &ControllerConfig, wps: &[[f32; 2]], target: [f32; 2], red: bool) -> Geometry {
    let wp: Vec<[f64; 2]> = wps.iter().map(|w| [w[0] as f64, -(w[1] as f64)]).collect();
    let target = [target[0] as f64, -(target[1] as f64)];
    let pairs = wp.len() - 1;
    let aim_dist = cfg.aim_dist_m as f64;
    let mut best = 1e5;
    let mut desired = 0.0;
    let mut aim = wp[0];
    let mut cmp = Vec::new();
    for i in 0..pairs {
        let d = [wp[i + 1][0] - wp[i][0], wp[i + 1][1] - wp[i][1]];
        desired += norm(d) * 2.0 / pairs as f64;
        let mid = [
            (wp[i + 1][0] + wp[i][0]) / 2.0,
            (wp[i + 1][1] + wp[i][1]) / 2.0,
        ];
        let n = norm(mid);
        cmp.push(((aim_dist - best).abs(), (aim_dist - n).abs()));
        if (aim_dist - best).abs() > (aim_dist - n).abs() {
            aim = wp[i];
            best = n;
        }
    }
    let last = [
        wp[pairs][0] - wp[pairs - 1][0],
        wp[pairs][1] - wp[pairs - 1][1],
    ];
    if red {
        desired *= cfg.red_light_mult as f64;
    }
    Geometry {
        wp,
        target,
        desired_speed: desired,
        aim,
        aim_last: last,
        aim_comparisons: cmp,
    }
}

/// Float controller state: the two official PIDs.
pub struct FloatLaw {
    cfg: ControllerConfig,
    turn: FloatPid,
    speed: FloatPid,
}

impl FloatLaw {
    pub fn new(cfg: &ControllerConfig) -> Self {
        Self {
            cfg: *cfg,
            turn: FloatPid::new(cfg.turn.kp, cfg.turn.ki, cfg.turn.kd, cfg.turn.n),
            speed: FloatPid::new(cfg.speed.kp, cfg.speed.ki, cfg.speed.kd, cfg.speed.n),
        }
    }

    pub fn step(&mut self, wps: &[[f32; 2]], speed: f32, target: [f32; 2], red: bool) -> FloatOut {
        let c = self.cfg;
        let g = geometry(&c, wps, target, red);
        let a = angle(g.aim);
        let al = angle(g.aim_last);
        let at = angle(g.target);
        let use_target = at.abs() < a.abs()
            || ((at - al).abs() > c.angle_thresh as f64 && g.target[1] < c.dist_thresh_m as f64);
        let af = if use_target { at } else { a };
        let steer = self.turn.step(af).clamp(-1.0, 1.0);
        let speed = speed as f64;
        let ds = g.desired_speed;
        // IEEE division, as numpy: x/0 = +-inf or NaN (NaN > r is false).
        let brake = ds < c.brake_speed_mps as f64 || (speed / ds) > c.brake_ratio as f64;
        let delta = (ds - speed).clamp(0.0, c.clip_delta_mps as f64);
        let mut throttle = self.speed.step(delta).clamp(0.0, c.max_throttle as f64);
        if brake {
            throttle = 0.0;
        }
        let mut brake_f = if brake { 1.0 } else { 0.0 };
        if brake_f < 0.05 {
            brake_f = 0.0;
        }
        if throttle > brake_f {
            brake_f = 0.0;
        }
        FloatOut {
            steer,
            throttle,
            brake: brake_f,
            desired_speed: ds,
            angle: a,
            angle_last: al,
            angle_target: at,
            angle_final: af,
            delta,
            aim: g.aim,
        }
    }
}

/// Margins (documented in the property test) below which a step's discrete
/// decisions are too close to a threshold for two correct implementations
/// with different rounding to be required to agree.
pub const ANGLE_MARGIN: f64 = 1e-6; // units of 90 degrees (decisions use angles within 5e-9)
pub const DIST_MARGIN_M: f64 = 1e-3;
pub const SPEED_MARGIN_MPS: f64 = 1e-3;
/// Vectors whose angle is used must be at least this long (ill-conditioned below).
pub const MIN_VECTOR_M: f64 = 1e-4;

/// Whether every decision of this step is at least a margin away from its threshold.
pub fn away_from_thresholds(
    cfg: &ControllerConfig,
    wps: &[[f32; 2]],
    speed: f32,
    target: [f32; 2],
    red: bool,
) -> bool {
    let g = geometry(cfg, wps, target, red);
    // Aim selection.
    if g.aim_comparisons
        .iter()
        .any(|(b, n)| (b - n).abs() < DIST_MARGIN_M)
    {
        return false;
    }
    // Angles: well-conditioned vectors, more than ~1e-3 (units of 90 degrees)
    // away from the branch cut (x < 0, y = 0), where the angle jumps from -1 to 3.
    for v in [g.aim, g.aim_last, g.target] {
        if norm(v) < MIN_VECTOR_M || (v[0] < 0.0 && v[1].abs() < 2e-3 * norm(v)) {
            return false;
        }
    }
    let (a, al, at) = (angle(g.aim), angle(g.aim_last), angle(g.target));
    if (at.abs() - a.abs()).abs() < ANGLE_MARGIN
        || ((at - al).abs() - cfg.angle_thresh as f64).abs() < ANGLE_MARGIN
        || (g.target[1] - cfg.dist_thresh_m as f64).abs() < DIST_MARGIN_M
    {
        return false;
    }
    // Brake rules (ratio rule as speed vs ratio * desired).
    let ds = g.desired_speed;
    let speed = speed as f64;
    if (ds - cfg.brake_speed_mps as f64).abs() < SPEED_MARGIN_MPS
        || (speed - cfg.brake_ratio as f64 * ds).abs() < SPEED_MARGIN_MPS
    {
        return false;
    }
    true
}
