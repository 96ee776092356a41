//! Fixed-point PID controller with the semantics of the official NEAT
//! `PIDController`, plus an optional output clamp with anti-windup and an
//! integrator freeze (both off by default).
//!
//! Official semantics: a window of the last `n` errors, pre-filled with
//! zeros; `integral` = window mean; `derivative` = last error minus the one
//! before; `output = kp * e + ki * integral + kd * derivative`.
//!
//! Arithmetic: errors and the output are raw [`Q16`]; the window sum is an
//! exact `i64` running sum (O(1) per step, no drift), the mean is rounded to
//! nearest, the three products are summed exactly in `i128` and rounded once.
//! Error bound of one step against exact arithmetic on the quantised gains
//! and errors: `<= 0.5 LSB * (1 + |ki|) ≈ 7.6e-6 * (1 + |ki|)`; the gains
//! themselves are quantised to Q16 (e.g. `0.3 -> 0.300003`).

use crate::config::PidGains;
use crate::fx::{self, Conv, Q16};

/// Largest error window supported (fixed capacity, no allocation).
pub const MAX_WINDOW: usize = 256;

/// Optional behaviour beyond the official controller; `Default` is official.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PidOptions {
    /// Clamp `[lo, hi]` of the PID output; `None` (default) = no clamp.
    pub output_limits: Option<[f32; 2]>,
    /// Anti-windup by conditional integration: while the unclamped output is
    /// beyond a limit and the new error would move the window mean further
    /// that way, the window is held for this step. Needs `output_limits`.
    pub anti_windup: bool,
}

/// A configuration value `PidController::new` had to replace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PidConfigIssue {
    /// A gain or limit is NaN or infinite (replaced by 0 / no clamp).
    NonFinite(&'static str),
    /// A gain or limit lies outside `±Q16::MAX` (saturated).
    OutOfRange(&'static str),
    /// Window length outside `2..=MAX_WINDOW` (clamped into it).
    Window(usize),
    /// `output_limits` with `lo > hi` (clamp disabled).
    Limits,
}

impl PidConfigIssue {
    /// Short description naming the offending setting.
    pub fn describe(&self) -> (&'static str, &'static str) {
        match self {
            Self::NonFinite(f) => (f, "must be finite"),
            Self::OutOfRange(f) => (f, "outside the Q16 range +-32767.99"),
            Self::Window(_) => ("n", "window must be in 2..=256"),
            Self::Limits => ("output_limits", "lower limit above upper limit"),
        }
    }
}

/// Result of one PID step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PidStep {
    /// Controller output after the optional clamp.
    pub output: Q16,
    /// The integrator (window) was held this step (freeze or anti-windup).
    pub integrator_held: bool,
    /// The output sum exceeded the Q16 range and saturated.
    pub saturated: bool,
}

/// Fixed-point PID controller, allocation-free (window in a `heapless::Deque`).
#[derive(Debug, Clone)]
pub struct PidController {
    kp: i64,
    ki: i64,
    kd: i64,
    n: usize,
    window: heapless::Deque<i32, MAX_WINDOW>,
    sum: i64,
    prev_error: i32,
    limits: Option<(i64, i64)>,
    anti_windup: bool,
    frozen: bool,
    issue: Option<PidConfigIssue>,
}

fn gain(name: &'static str, v: f32, issue: &mut Option<PidConfigIssue>) -> i64 {
    match fx::conv_f32(v) {
        Conv::Exact(r) => r as i64,
        Conv::Saturated(r) => {
            issue.get_or_insert(PidConfigIssue::OutOfRange(name));
            r as i64
        }
        Conv::NonFinite => {
            issue.get_or_insert(PidConfigIssue::NonFinite(name));
            0
        }
    }
}

impl PidController {
    /// Builds a controller; never fails. Settings it cannot use are replaced
    /// (non-finite gain -> 0, window clamped into `2..=256`, bad limits -> no
    /// clamp) and reported by [`PidController::config_issue`].
    pub fn new(gains: &PidGains, opts: PidOptions) -> Self {
        let mut issue = None;
        let kp = gain("kp", gains.kp, &mut issue);
        let ki = gain("ki", gains.ki, &mut issue);
        let kd = gain("kd", gains.kd, &mut issue);
        let n = if (2..=MAX_WINDOW).contains(&gains.n) {
            gains.n
        } else {
            issue.get_or_insert(PidConfigIssue::Window(gains.n));
            gains.n.clamp(2, MAX_WINDOW)
        };
        let limits = opts.output_limits.and_then(|[lo, hi]| {
            let lo = gain("output_limits", lo, &mut issue);
            let hi = gain("output_limits", hi, &mut issue);
            if lo > hi {
                issue.get_or_insert(PidConfigIssue::Limits);
                None
            } else {
                Some((lo, hi))
            }
        });
        let mut pid = Self {
            kp,
            ki,
            kd,
            n,
            window: heapless::Deque::new(),
            sum: 0,
            prev_error: 0,
            limits,
            anti_windup: opts.anti_windup && limits.is_some(),
            frozen: false,
            issue,
        };
        pid.reset();
        pid
    }

    /// Like [`PidController::new`] but refuses any setting it would replace.
    pub fn try_new(gains: &PidGains, opts: PidOptions) -> Result<Self, PidConfigIssue> {
        let pid = Self::new(gains, opts);
        match pid.issue {
            Some(issue) => Err(issue),
            None => Ok(pid),
        }
    }

    /// The first setting `new` had to replace, if any.
    pub fn config_issue(&self) -> Option<PidConfigIssue> {
        self.issue
    }

    /// Window length in steps.
    pub fn window_len(&self) -> usize {
        self.n
    }

    /// Empties the history: window of `n` zeros, previous error 0 (as a new
    /// official controller). The freeze setting is kept.
    pub fn reset(&mut self) {
        self.window.clear();
        for _ in 0..self.n {
            // Capacity MAX_WINDOW >= n, so this cannot fail.
            let _ = self.window.push_back(0);
        }
        self.sum = 0;
        self.prev_error = 0;
    }

    /// Freezes (holds) the integrator while `true`, e.g. while the supervisor
    /// holds a safe stop; the derivative keeps tracking the error.
    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// Whether the integrator is frozen.
    pub fn is_frozen(&self) -> bool {
        self.frozen
    }

    /// Current integral term input: the window mean, rounded to nearest.
    pub fn integral(&self) -> Q16 {
        Q16::from_bits(fx::div_round(self.sum, self.n as i64) as i32)
    }

    fn sum_terms(&self, e: i64, integral: i64) -> i128 {
        let derivative = e - self.prev_error as i64;
        self.kp as i128 * e as i128
            + self.ki as i128 * integral as i128
            + self.kd as i128 * derivative as i128
    }

    /// One control step with error `error`; O(1), no allocation.
    pub fn step(&mut self, error: Q16) -> PidStep {
        let e = error.to_bits();
        let oldest = self.window.front().copied().unwrap_or(0);
        let new_sum = self.sum - oldest as i64 + e as i64;
        let n = self.n as i64;
        let held_integral = fx::div_round(self.sum, n);
        let mut held = self.frozen;
        let mut acc = if held {
            self.sum_terms(e as i64, held_integral)
        } else {
            self.sum_terms(e as i64, fx::div_round(new_sum, n))
        };
        if let (false, true, Some((lo, hi))) = (held, self.anti_windup, self.limits) {
            let out = fx::shr_round_i128(acc, 16);
            // Direction in which this step's window update moves the output.
            let push = (self.ki as i128) * (e as i128 - oldest as i128);
            if (out > hi as i128 && push > 0) || (out < lo as i128 && push < 0) {
                held = true;
                acc = self.sum_terms(e as i64, held_integral);
            }
        }
        if !held {
            let _ = self.window.pop_front();
            // One slot was just freed, so this cannot fail.
            let _ = self.window.push_back(e);
            self.sum = new_sum;
        }
        self.prev_error = e;
        let out = fx::shr_round_i128(acc, 16);
        let out = out.clamp(-(fx::MAX_RAW as i128) * 4, fx::MAX_RAW as i128 * 4) as i64;
        let (mut out, saturated) = fx::sat_i32(out);
        if let Some((lo, hi)) = self.limits {
            out = (out as i64).clamp(lo, hi) as i32;
        }
        PidStep {
            output: Q16::from_bits(out),
            integrator_held: held,
            saturated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gains(kp: f32, ki: f32, kd: f32, n: usize) -> PidGains {
        PidGains { kp, ki, kd, n }
    }

    fn q(v: f64) -> Q16 {
        Q16::from_num(v)
    }

    /// Direct float transcription of the official semantics.
    struct FloatPid {
        k: (f64, f64, f64),
        w: std::collections::VecDeque<f64>,
    }
    impl FloatPid {
        fn new(kp: f64, ki: f64, kd: f64, n: usize) -> Self {
            Self {
                k: (kp, ki, kd),
                w: std::iter::repeat_n(0.0, n).collect(),
            }
        }
        fn step(&mut self, e: f64) -> f64 {
            self.w.pop_front();
            self.w.push_back(e);
            let mean = self.w.iter().sum::<f64>() / self.w.len() as f64;
            let d = self.w[self.w.len() - 1] - self.w[self.w.len() - 2];
            self.k.0 * e + self.k.1 * mean + self.k.2 * d
        }
    }

    #[test]
    fn matches_official_semantics() {
        let mut p = PidController::new(&gains(0.75, 0.75, 0.3, 40), PidOptions::default());
        let mut f = FloatPid::new(0.75, 0.75, 0.3, 40);
        for k in 0..500 {
            let e = ((k as f64) * 0.37).sin() * 1.3;
            let e = q(e).to_num::<f64>();
            let got = p.step(q(e)).output.to_num::<f64>();
            let want = f.step(e);
            // Gains 0.75 are exact in Q16, 0.3 is off by 3.05e-6.
            assert!((got - want).abs() < 2e-5, "step {k}: {got} vs {want}");
        }
    }

    #[test]
    fn first_step_uses_zero_prefilled_window() {
        let mut p = PidController::new(&gains(1.0, 2.0, 3.0, 4), PidOptions::default());
        // 1*1 + 2*(1/4) + 3*(1-0) = 4.5
        assert_eq!(p.step(q(1.0)).output, q(4.5));
        // 1*1 + 2*(2/4) + 3*0 = 2
        assert_eq!(p.step(q(1.0)).output, q(2.0));
        p.reset();
        assert_eq!(p.step(q(1.0)).output, q(4.5));
    }

    #[test]
    fn running_sum_has_no_drift() {
        let mut p = PidController::new(&gains(0.0, 1.0, 0.0, 40), PidOptions::default());
        for k in 0..100_000i32 {
            let e = Q16::from_bits((k.wrapping_mul(7919) % 200_000) - 100_000);
            p.step(e);
        }
        for _ in 0..40 {
            p.step(Q16::ZERO);
        }
        assert_eq!(p.integral(), Q16::ZERO);
        assert_eq!(p.step(Q16::ZERO).output, Q16::ZERO);
    }

    #[test]
    fn freeze_holds_the_integral() {
        let mut p = PidController::new(&gains(0.0, 1.0, 0.0, 4), PidOptions::default());
        p.step(q(1.0));
        p.set_frozen(true);
        for _ in 0..10 {
            let s = p.step(q(5.0));
            assert!(s.integrator_held);
            assert_eq!(s.output, q(0.25));
        }
        p.set_frozen(false);
        assert_eq!(p.step(q(1.0)).output, q(0.5));
    }

    #[test]
    fn clamp_and_anti_windup() {
        let opts = PidOptions {
            output_limits: Some([-1.0, 1.0]),
            anti_windup: true,
        };
        let mut p = PidController::new(&gains(0.5, 1.0, 0.0, 4), opts);
        let mut plain = PidController::new(
            &gains(0.5, 1.0, 0.0, 4),
            PidOptions {
                output_limits: Some([-1.0, 1.0]),
                anti_windup: false,
            },
        );
        for _ in 0..20 {
            let s = p.step(q(3.0));
            assert!(s.output <= q(1.0));
            plain.step(q(3.0));
        }
        // The anti-windup integral stopped growing once saturated.
        assert!(
            p.integral() < plain.integral(),
            "{} {}",
            p.integral(),
            plain.integral()
        );
        // Recovery: a negative error brings the output down sooner.
        let a = p.step(q(-1.0)).output;
        let b = plain.step(q(-1.0)).output;
        assert!(a < b, "{a} {b}");
    }

    #[test]
    fn bad_settings_are_reported() {
        let p = PidController::new(&gains(f32::NAN, 0.0, 0.0, 4), PidOptions::default());
        assert_eq!(p.config_issue(), Some(PidConfigIssue::NonFinite("kp")));
        let p = PidController::new(&gains(1.0, 0.0, 0.0, 1000), PidOptions::default());
        assert_eq!(p.window_len(), MAX_WINDOW);
        assert!(PidController::try_new(&gains(1.0, 0.0, 0.0, 1), PidOptions::default()).is_err());
        assert!(PidController::try_new(&gains(1e6, 0.0, 0.0, 4), PidOptions::default()).is_err());
        let opts = PidOptions {
            output_limits: Some([1.0, -1.0]),
            anti_windup: true,
        };
        assert_eq!(
            PidController::try_new(&gains(1.0, 0.0, 0.0, 4), opts).unwrap_err(),
            PidConfigIssue::Limits
        );
    }

    #[test]
    fn output_saturates_and_reports() {
        let mut p = PidController::new(&gains(30000.0, 0.0, 0.0, 4), PidOptions::default());
        let s = p.step(q(30000.0));
        assert!(s.saturated);
        assert_eq!(s.output, Q16::from_bits(i32::MAX));
        let s = p.step(q(-30000.0));
        assert_eq!(s.output, Q16::from_bits(-i32::MAX));
    }
}
