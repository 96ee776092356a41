//! Property tests: the fixed-point controller against the float port of the
//! official law (`common`), over random sequences of 200 steps through one
//! controller state (so the 40-step integral windows matter).
//!
//! Tolerances: `|steer diff| <= 2e-3`, `|throttle diff| <= 2e-3`, brake equal.
//! Steps whose discrete decisions lie within a margin of a threshold are not
//! fed to either controller (`common::away_from_thresholds`): aim-selection
//! distance comparisons and `dist_thresh` 1e-3 m; angle comparisons and
//! `angle_thresh` 1e-6 (units of 90 degrees; the fixed-point decision uses
//! angles within 5e-9); `brake_speed` and the ratio
//! rule (as `|speed - ratio * desired|`) 1e-3 m/s; angle vectors shorter than
//! 0.1 mm or within 2e-3 rad of the branch cut (negative x axis). The
//! fixed-point errors are >= 10x below these margins (crate docs: desired
//! speed <= 6.6e-5 m/s, angle <= 7.7e-6 for vectors >= 0.1 mm). The test
//! asserts that fewer than 5 % of the steps were left out. Some segments
//! are generated 0..2 mm long (a stopping car) to exercise short vectors.
//!
//! Case count: 1e5 sequences (override with `NEAT_CONTROL_CASES`). For the
//! big run proptest draws a 64-bit seed per sequence and the 200 steps are
//! expanded from it with a fast generator (same distributions as the
//! structured strategy): building 1e5 x 200 structured values dominated the
//! run time. The random-config test uses the structured, shrinkable strategy.

mod common;

use common::{away_from_thresholds, FloatLaw};
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_control::{ControllerConfig, PidGains};
use proptest::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

const STEPS: usize = 200;
const STEER_TOL: f64 = 2e-3;
const THROTTLE_TOL: f64 = 2e-3;

#[derive(Debug, Clone)]
struct Step {
    waypoints: Vec<[f32; 2]>,
    speed: f32,
    target: [f32; 2],
    red: bool,
}

/// Waypoint chains: start near the ego, segments 0..3.5 m mostly forward
/// (official frame, forward negative y), sometimes any direction.
fn step_strategy(count: usize) -> impl Strategy<Value = Step> {
    let heading = prop_oneof![3 => -0.7f64..0.7, 1 => -std::f64::consts::PI..std::f64::consts::PI];
    let length = prop_oneof![9 => 0.0f64..3.5, 1 => 0.0f64..2e-3];
    let segment = (length, heading);
    (
        (-2.0f32..2.0, -3.0f32..1.0),
        prop::collection::vec(segment, count - 1),
        prop_oneof![3 => 0.0f32..8.0, 1 => 0.0f32..0.6],
        (-40.0f32..40.0, -60.0f32..20.0),
        prop::bool::weighted(0.1),
    )
        .prop_map(|(start, segs, speed, target, red)| {
            let mut p = [start.0 as f64, start.1 as f64];
            let mut waypoints = vec![[start.0, start.1]];
            for (len, h) in segs {
                p = [p[0] + len * h.sin(), p[1] - len * h.cos()];
                waypoints.push([p[0] as f32, p[1] as f32]);
            }
            Step {
                waypoints,
                speed,
                target: [target.0, target.1],
                red,
            }
        })
}

/// SplitMix64, to expand a proptest-drawn seed into a sequence quickly.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// The distributions of `step_strategy`, drawn from a seed.
fn sequence_from_seed(seed: u64) -> Vec<Step> {
    let mut r = SplitMix(seed);
    let count = if r.next() % 7 < 6 {
        4
    } else {
        2 + (r.next() % 7) as usize
    };
    (0..STEPS)
        .map(|_| {
            let start = [r.uniform(-2.0, 2.0) as f32, r.uniform(-3.0, 1.0) as f32];
            let mut p = [start[0] as f64, start[1] as f64];
            let mut waypoints = vec![start];
            for _ in 1..count {
                let len = if r.next() % 10 < 9 {
                    r.uniform(0.0, 3.5)
                } else {
                    r.uniform(0.0, 2e-3)
                };
                let pi = std::f64::consts::PI;
                let h = if r.next() % 4 < 3 {
                    r.uniform(-0.7, 0.7)
                } else {
                    r.uniform(-pi, pi)
                };
                p = [p[0] + len * h.sin(), p[1] - len * h.cos()];
                waypoints.push([p[0] as f32, p[1] as f32]);
            }
            let speed = if r.next() % 4 < 3 {
                r.uniform(0.0, 8.0)
            } else {
                r.uniform(0.0, 0.6)
            };
            Step {
                waypoints,
                speed: speed as f32,
                target: [r.uniform(-40.0, 40.0) as f32, r.uniform(-60.0, 20.0) as f32],
                red: r.next().is_multiple_of(10),
            }
        })
        .collect()
}

fn sequence_strategy() -> impl Strategy<Value = Vec<Step>> {
    prop_oneof![6 => Just(4usize), 1 => 2usize..=8]
        .prop_flat_map(|count| prop::collection::vec(step_strategy(count), STEPS))
}

static MAX_STEER: AtomicU64 = AtomicU64::new(0);
static MAX_THROTTLE: AtomicU64 = AtomicU64::new(0);
static MAX_DESIRED: AtomicU64 = AtomicU64::new(0);
static MAX_ANGLE: AtomicU64 = AtomicU64::new(0);
/// Steps fed to both controllers and steps left out, per test.
#[derive(Default)]
struct Counts {
    fed: AtomicU64,
    left_out: AtomicU64,
}

fn record(cell: &AtomicU64, v: f64) {
    cell.fetch_max(v.to_bits(), Ordering::Relaxed);
}

fn read(cell: &AtomicU64) -> f64 {
    f64::from_bits(cell.load(Ordering::Relaxed))
}

/// Runs one sequence through both controllers; returns the first violation.
fn run_sequence(
    cfg: &ControllerConfig,
    seq: &[Step],
    counts: &Counts,
) -> Result<(), TestCaseError> {
    let mut fixed = NeatController::try_new(cfg, ControllerOptions::default()).unwrap();
    let mut float = FloatLaw::new(cfg);
    let (mut fed, mut left_out) = (0u64, 0u64);
    for (k, s) in seq.iter().enumerate() {
        if !away_from_thresholds(cfg, &s.waypoints, s.speed, s.target, s.red) {
            left_out += 1;
            continue;
        }
        fed += 1;
        let o = fixed
            .step(&ControlInput {
                waypoints_m: &s.waypoints,
                speed_mps: s.speed,
                target_m: s.target,
                red_light: s.red,
            })
            .unwrap();
        let f = float.step(&s.waypoints, s.speed, s.target, s.red);
        let ds = (o.steer as f64 - f.steer).abs();
        let dt = (o.throttle as f64 - f.throttle).abs();
        record(&MAX_STEER, ds);
        record(&MAX_THROTTLE, dt);
        record(
            &MAX_DESIRED,
            (o.metadata.desired_speed as f64 - f.desired_speed).abs(),
        );
        record(
            &MAX_ANGLE,
            (o.metadata.angle_final as f64 - f.angle_final).abs(),
        );
        prop_assert!(
            ds <= STEER_TOL,
            "step {k}: steer {} vs {} ({s:?})",
            o.steer,
            f.steer
        );
        prop_assert!(
            dt <= THROTTLE_TOL,
            "step {k}: throttle {} vs {} ({s:?})",
            o.throttle,
            f.throttle
        );
        prop_assert_eq!(o.brake as f64, f.brake, "step {}: brake ({:?})", k, s);
    }
    counts.fed.fetch_add(fed, Ordering::Relaxed);
    counts.left_out.fetch_add(left_out, Ordering::Relaxed);
    Ok(())
}

fn cases(default: u32) -> u32 {
    std::env::var("NEAT_CONTROL_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn fixed_matches_float_law_1e5_sequences() {
    let cfg = ControllerConfig::default();
    let n = cases(100_000);
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: n,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let counts = Counts::default();
    let started = std::time::Instant::now();
    let result = runner.run(&any::<u64>(), |seed| {
        run_sequence(&cfg, &sequence_from_seed(seed), &counts)
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let fed = counts.fed.load(Ordering::Relaxed);
    let left = counts.left_out.load(Ordering::Relaxed);
    eprintln!(
        "{n} sequences x {STEPS} steps in {:.1} s: max |steer diff| {:.3e}, max |throttle diff| {:.3e}, \
         max |desired speed diff| {:.3e} m/s, max |angle_final diff| {:.3e}; {left} of {} steps left out",
        started.elapsed().as_secs_f64(),
        read(&MAX_STEER),
        read(&MAX_THROTTLE),
        read(&MAX_DESIRED),
        read(&MAX_ANGLE),
        fed + left
    );
    assert!(fed > 0);
    assert!(
        (left as f64) < 0.05 * (fed + left) as f64,
        "too many steps near thresholds: {left}"
    );
}

/// Random (valid) controller constants, fewer cases.
fn config_strategy() -> impl Strategy<Value = ControllerConfig> {
    let gains = (0.0f32..6.0, 0.0f32..2.0, 0.0f32..2.0, 2usize..=80)
        .prop_map(|(kp, ki, kd, n)| PidGains { kp, ki, kd, n });
    (
        (1.0f32..8.0, 0.1f32..0.6, 2.0f32..15.0),
        gains.clone(),
        gains,
        (
            0.0f32..1.0,
            0.3f32..1.0,
            0.0f32..1.0,
            1.0f32..1.5,
            0.05f32..1.0,
        ),
    )
        .prop_map(
            |((aim, at, dt), turn, speed, (rl, mt, bs, br, cd))| ControllerConfig {
                aim_dist_m: aim,
                angle_thresh: at,
                dist_thresh_m: dt,
                turn,
                speed,
                red_light_mult: rl,
                max_throttle: mt,
                brake_speed_mps: bs,
                brake_ratio: br,
                clip_delta_mps: cd,
            },
        )
}

#[test]
fn fixed_matches_float_law_random_configs() {
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: cases(100_000) / 50,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let counts = Counts::default();
    let result = runner.run(&(config_strategy(), sequence_strategy()), |(cfg, seq)| {
        run_sequence(&cfg, &seq, &counts)
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let fed = counts.fed.load(Ordering::Relaxed);
    let left = counts.left_out.load(Ordering::Relaxed);
    assert!(
        (left as f64) < 0.05 * (fed + left) as f64,
        "too many steps near thresholds: {left}"
    );
}
