//! Unit tests of `law.rs`.

use super::*;

fn ctl() -> NeatController {
    NeatController::new(&ControllerConfig::default(), ControllerOptions::default())
}

fn inp(wps: &[[f32; 2]], speed: f32, target: [f32; 2]) -> ControlInput<'_> {
    ControlInput {
        waypoints_m: wps,
        speed_mps: speed,
        target_m: target,
        red_light: false,
    }
}

const STRAIGHT: [[f32; 2]; 4] = [[0.0, -1.0], [0.0, -2.0], [0.0, -3.0], [0.0, -4.0]];

#[test]
fn straight_ahead_drives_without_steering() {
    let mut c = ctl();
    let o = c.step(&inp(&STRAIGHT, 1.0, [0.0, -20.0])).unwrap();
    assert_eq!(o.raw.steer, Q16::ZERO);
    // 3 pairs of 1 m: desired = 3 * 1 * 2 / 3 = 2 m/s.
    assert_eq!(o.raw.desired_speed, Q16::from_num(2));
    assert_eq!(o.raw.delta, Q16::from_num(0.25));
    // 5 * 0.25 + 0.5 * 0.25/40 + 1 * 0.25 = 1.503.. -> clipped to 0.75.
    assert_eq!(o.throttle, 0.75);
    assert_eq!(o.brake, 0.0);
    // Aim: midpoint norms 1.5, 2.5, 3.5; nearest to 4 is 3.5 -> waypoint 2.
    assert_eq!(o.metadata.aim, [0.0, 3.0]);
}

#[test]
fn brake_rules_and_zero_desired_speed() {
    let mut c = ctl();
    let still = [[0.0f32, 0.0]; 4];
    let o = c.step(&inp(&still, 0.0, [0.0, -20.0])).unwrap();
    assert_eq!((o.brake, o.throttle), (1.0, 0.0));
    assert_eq!(o.raw.desired_speed, Q16::ZERO);
    // Going faster than 1.1 * desired brakes.
    let o = c.step(&inp(&STRAIGHT, 2.3, [0.0, -20.0])).unwrap();
    assert_eq!(o.brake, 1.0);
    let o = c.step(&inp(&STRAIGHT, 2.1, [0.0, -20.0])).unwrap();
    assert_eq!(o.brake, 0.0);
    // Zero desired speed with brake_speed <= 0: the ratio rule brakes iff speed > 0.
    let cfg = ControllerConfig {
        brake_speed_mps: -1.0,
        ..ControllerConfig::default()
    };
    let mut c = NeatController::new(&cfg, ControllerOptions::default());
    assert_eq!(c.step(&inp(&still, 0.5, [0.0, -20.0])).unwrap().brake, 1.0);
    assert_eq!(c.step(&inp(&still, 0.0, [0.0, -20.0])).unwrap().brake, 0.0);
    assert_eq!(c.step(&inp(&still, -0.5, [0.0, -20.0])).unwrap().brake, 0.0);
}

#[test]
fn red_light_stops() {
    let mut c = ctl();
    let mut i = inp(&STRAIGHT, 1.0, [0.0, -20.0]);
    i.red_light = true;
    let o = c.step(&i).unwrap();
    assert_eq!(o.raw.desired_speed, Q16::ZERO);
    assert_eq!((o.brake, o.throttle), (1.0, 0.0));
}

#[test]
fn target_fallback_rule() {
    let mut c = ctl();
    // Waypoints curve right, target straight ahead: |angle_target| < |angle|.
    let wps = [[1.0f32, -1.0], [2.0, -2.0], [3.0, -3.0], [4.0, -4.0]];
    let o = c.step(&inp(&wps, 1.0, [0.0, -20.0])).unwrap();
    assert!(o.metadata.used_target);
    assert_eq!(o.raw.angle_final, o.raw.angle_target);
    // Target far to the right beyond dist_thresh ahead: no fallback.
    let mut c = ctl();
    let o = c.step(&inp(&STRAIGHT, 1.0, [30.0, -15.0])).unwrap();
    assert!(!o.metadata.used_target);
    // Same target, closer than dist_thresh ahead and angle disagrees: fallback.
    let o = c.step(&inp(&STRAIGHT, 1.0, [30.0, -5.0])).unwrap();
    assert!(o.metadata.used_target);
    assert!(o.steer > 0.0);
}

#[test]
fn non_finite_is_refused_and_state_kept() {
    let mut c = ctl();
    let mut reference = ctl();
    let mut bad = STRAIGHT;
    bad[2][1] = f32::NAN;
    let e = c.step(&inp(&bad, 1.0, [0.0, -20.0])).unwrap_err();
    assert!(e.to_string().contains("waypoints[2][1]"), "{e}");
    let e = c
        .step(&inp(&STRAIGHT, f32::INFINITY, [0.0, -20.0]))
        .unwrap_err();
    assert!(e.to_string().contains("`speed`"), "{e}");
    let e = c
        .step(&inp(&STRAIGHT, 1.0, [0.0, f32::NEG_INFINITY]))
        .unwrap_err();
    assert!(e.to_string().contains("target[1]"), "{e}");
    let e = c.step(&inp(&STRAIGHT[..1], 1.0, [0.0, -20.0])).unwrap_err();
    assert!(e.to_string().contains("waypoints"), "{e}");
    for _ in 0..3 {
        let a = c.step(&inp(&STRAIGHT, 1.0, [3.0, -20.0])).unwrap();
        let b = reference.step(&inp(&STRAIGHT, 1.0, [3.0, -20.0])).unwrap();
        assert_eq!(a, b);
    }
}

#[test]
fn out_of_range_saturates_and_is_flagged() {
    let mut c = ctl();
    let mut far = STRAIGHT;
    far[3] = [0.0, -1e6];
    let o = c.step(&inp(&far, 1e9, [1e7, -20.0])).unwrap();
    assert!(o.flags.contains(ControlFlags::WAYPOINT_SATURATED));
    assert!(o.flags.contains(ControlFlags::SPEED_SATURATED));
    assert!(o.flags.contains(ControlFlags::TARGET_SATURATED));
    assert_eq!(o.brake, 1.0);
    let o = c.step(&inp(&STRAIGHT, 1.0, [0.0, -20.0])).unwrap();
    assert!(o.flags.is_empty(), "{:?}", o.flags);
}

#[test]
fn bad_config_is_reported_or_refused() {
    let cfg = ControllerConfig {
        brake_ratio: f32::NAN,
        ..ControllerConfig::default()
    };
    let e = NeatController::try_new(&cfg, ControllerOptions::default()).unwrap_err();
    assert!(e.to_string().contains("controller.brake_ratio"), "{e}");
    let mut c = NeatController::new(&cfg, ControllerOptions::default());
    let o = c.step(&inp(&STRAIGHT, 1.0, [0.0, -20.0])).unwrap();
    assert!(o.flags.contains(ControlFlags::CONFIG_ADJUSTED));
    let mut cfg = ControllerConfig::default();
    cfg.speed.n = 0;
    let e = NeatController::try_new(&cfg, ControllerOptions::default()).unwrap_err();
    assert!(e.to_string().contains("controller.speed.n"), "{e}");
    assert!(
        NeatController::try_new(&ControllerConfig::default(), ControllerOptions::default()).is_ok()
    );
}

#[test]
fn freeze_and_reset() {
    let mut c = ctl();
    let wps = [[1.0f32, -1.0], [2.0, -2.0], [3.0, -3.0], [4.0, -4.0]];
    let first = c.step(&inp(&wps, 1.0, [5.0, -5.0])).unwrap();
    c.set_integrators_frozen(true);
    let o = c.step(&inp(&wps, 1.0, [5.0, -5.0])).unwrap();
    assert!(o.flags.contains(ControlFlags::TURN_INTEGRATOR_HELD));
    assert!(o.flags.contains(ControlFlags::SPEED_INTEGRATOR_HELD));
    c.set_integrators_frozen(false);
    c.reset();
    let again = c.step(&inp(&wps, 1.0, [5.0, -5.0])).unwrap();
    assert_eq!(first, again);
}

#[test]
fn brake_threshold_constant() {
    assert_eq!(BRAKE_MIN_RAW, Q16::from_num(0.05f64).to_bits() as i64);
}
