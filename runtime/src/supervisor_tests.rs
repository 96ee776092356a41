//! Unit tests of `supervisor.rs`.

use super::*;

fn sup() -> Supervisor {
    Supervisor::new(SupervisorConfig::default())
}

fn inp(faults: Faults, engage: bool, cmd: Option<Actuation>) -> SupervisorInput {
    SupervisorInput {
        faults,
        engage_request: engage,
        command: cmd,
        ..Default::default()
    }
}

/// A controller command (the supervisor does not read its state).
const DRIVE: Actuation = Actuation {
    steer: 0.05,
    throttle: 0.5,
    brake: 0.0,
    state: State::Init,
};

/// The zero command of `Standby`.
fn standby() -> Actuation {
    Actuation {
        state: State::Standby,
        ..Actuation::default()
    }
}

/// Brings a supervisor to Engaged.
fn engaged() -> Supervisor {
    let mut s = sup();
    assert_eq!(
        s.update(&inp(Faults::NONE, false, None)).state(),
        State::Standby
    );
    let o = s.update(&inp(Faults::NONE, true, Some(DRIVE)));
    assert_eq!(o.state(), State::Engaged);
    assert!(o.engaged_now && !o.freeze_integrators);
    s
}

#[test]
fn config_validation_names_field() {
    let mut c = SupervisorConfig::default();
    c.validate().unwrap();
    c.max_steer = f32::NAN;
    assert!(c
        .validate()
        .unwrap_err()
        .to_string()
        .contains("supervisor.max_steer"));
    let c = SupervisorConfig {
        safe_stop_brake: 0.9,
        max_brake: 0.5,
        ..Default::default()
    };
    assert_eq!(c.validate().unwrap_err().field, "safe_stop_brake");
    let c = SupervisorConfig {
        max_steer_delta_per_tick: 0.0,
        ..Default::default()
    };
    assert_eq!(c.validate().unwrap_err().field, "max_steer_delta_per_tick");
}

#[test]
fn init_stays_until_healthy_and_sends_zero() {
    let mut s = sup();
    let o = s.update(&inp(Faults::SPEED_TIMEOUT, true, Some(DRIVE)));
    assert_eq!(o.state(), State::Init);
    assert_eq!(o.actuation, Actuation::default());
    assert!(o.freeze_integrators);
    assert_eq!(
        s.update(&inp(Faults::NONE, false, None)).state(),
        State::Standby
    );
}

#[test]
fn standby_needs_rising_edge_and_health() {
    let mut s = sup();
    // Engage held from the start: no rising edge after arming -> no engage.
    s.update(&inp(Faults::NONE, true, None));
    assert_eq!(s.state(), State::Standby);
    assert_eq!(
        s.update(&inp(Faults::NONE, true, Some(DRIVE))).state(),
        State::Standby
    );
    // Faulty: press refused.
    s.update(&inp(Faults::NONE, false, None));
    assert_eq!(
        s.update(&inp(Faults::ROUTE_TIMEOUT, true, Some(DRIVE)))
            .state(),
        State::Standby
    );
    // Release and press again while healthy: engages.
    s.update(&inp(Faults::NONE, false, None));
    assert_eq!(
        s.update(&inp(Faults::NONE, true, Some(DRIVE))).state(),
        State::Engaged
    );
}

#[test]
fn standby_refuses_engage_during_override() {
    let mut s = sup();
    s.update(&inp(Faults::NONE, false, None));
    let mut i = inp(Faults::NONE, true, Some(DRIVE));
    i.brake_override = true;
    assert_eq!(s.update(&i).state(), State::Standby);
}

#[test]
fn engaged_passes_command_within_limits() {
    let mut s = engaged();
    let o = s.update(&inp(Faults::NONE, true, Some(DRIVE)));
    assert_eq!(o.state(), State::Engaged);
    assert_eq!(
        o.actuation,
        Actuation {
            state: State::Engaged,
            ..DRIVE
        }
    );
    assert!(!o.limited);
}

#[test]
fn absolute_limits() {
    let c = SupervisorConfig {
        max_steer: 0.5,
        max_throttle: 0.4,
        max_brake: 0.8,
        safe_stop_brake: 0.5,
        max_steer_delta_per_tick: 1.0,
        ..Default::default()
    };
    let mut s = Supervisor::new(c);
    s.update(&inp(Faults::NONE, false, None));
    let wild = Actuation {
        steer: 3.0,
        throttle: 2.0,
        brake: 0.0,
        ..DRIVE
    };
    let o = s.update(&inp(Faults::NONE, true, Some(wild)));
    assert_eq!(o.actuation.steer, 0.5);
    assert_eq!(o.actuation.throttle, 0.4);
    assert!(o.limited);
    let o = s.update(&inp(
        Faults::NONE,
        true,
        Some(Actuation {
            steer: -3.0,
            throttle: -1.0,
            brake: 5.0,
            ..DRIVE
        }),
    ));
    assert_eq!(o.actuation.steer, -0.5);
    assert_eq!(o.actuation.throttle, 0.0);
    assert_eq!(o.actuation.brake, 0.8);
    let o = s.update(&inp(
        Faults::NONE,
        true,
        Some(Actuation {
            steer: 0.0,
            throttle: 0.0,
            brake: -2.0,
            ..DRIVE
        }),
    ));
    assert_eq!(o.actuation.brake, 0.0);
}

#[test]
fn steer_rate_limit_per_tick() {
    let mut s = engaged();
    let d = SupervisorConfig::default().max_steer_delta_per_tick;
    let mut last = s.last_actuation().steer;
    for _ in 0..20 {
        let o = s.update(&inp(
            Faults::NONE,
            true,
            Some(Actuation {
                steer: 1.0,
                ..DRIVE
            }),
        ));
        assert!(o.actuation.steer - last <= d + 1e-6);
        last = o.actuation.steer;
    }
    assert_eq!(last, 1.0);
    let o = s.update(&inp(
        Faults::NONE,
        true,
        Some(Actuation {
            steer: -1.0,
            ..DRIVE
        }),
    ));
    assert!((o.actuation.steer - (1.0 - d)).abs() < 1e-6);
    assert!(o.limited);
}

#[test]
fn throttle_and_brake_never_both_nonzero() {
    let mut s = engaged();
    let o = s.update(&inp(
        Faults::NONE,
        true,
        Some(Actuation {
            steer: 0.0,
            throttle: 0.6,
            brake: 0.3,
            ..DRIVE
        }),
    ));
    assert_eq!(o.actuation.throttle, 0.0);
    assert_eq!(o.actuation.brake, 0.3);
}

#[test]
fn non_finite_command_fails_closed() {
    let mut s = engaged();
    let o = s.update(&inp(
        Faults::NONE,
        true,
        Some(Actuation {
            steer: f32::NAN,
            throttle: f32::INFINITY,
            brake: f32::NAN,
            ..DRIVE
        }),
    ));
    assert!(o.actuation.steer.is_finite());
    assert_eq!(o.actuation.throttle, 0.0);
    assert!(o.actuation.brake > 0.0);
}

#[test]
fn fault_while_engaged_safe_stops_with_ramp() {
    let mut s = engaged();
    for _ in 0..5 {
        s.update(&inp(
            Faults::NONE,
            true,
            Some(Actuation {
                steer: 0.3,
                ..DRIVE
            }),
        ));
    }
    let c = SupervisorConfig::default();
    let mut steer = s.last_actuation().steer;
    let mut brake = 0.0f32;
    for tick in 0..40 {
        let o = s.update(&inp(Faults::PERCEPTION_STALE, true, Some(DRIVE)));
        assert_eq!(o.state(), State::SafeStop);
        assert!(o.freeze_integrators);
        assert_eq!(o.actuation.throttle, 0.0);
        assert!(o.actuation.brake > 0.0, "brake applied from the first tick");
        assert!(o.actuation.brake >= brake);
        assert!(o.actuation.brake - brake <= c.safe_stop_brake_ramp_per_tick + 1e-6);
        assert!(o.actuation.steer.abs() <= steer.abs());
        assert!(steer - o.actuation.steer <= c.safe_stop_steer_delta_per_tick + 1e-6);
        if tick == 0 {
            assert!((o.actuation.brake - c.safe_stop_brake_ramp_per_tick).abs() < 1e-6);
        }
        brake = o.actuation.brake;
        steer = o.actuation.steer;
    }
    assert_eq!(brake, c.safe_stop_brake);
    assert_eq!(steer, 0.0);
}

#[test]
fn missing_command_while_engaged_safe_stops() {
    let mut s = engaged();
    assert_eq!(
        s.update(&inp(Faults::NONE, true, None)).state(),
        State::SafeStop
    );
}

#[test]
fn safe_stop_is_latched_until_faults_clear_and_new_request() {
    let mut s = engaged();
    s.update(&inp(Faults::OVERRUN, true, Some(DRIVE)));
    // Faults clear but the request is still the old one: stays latched.
    for _ in 0..5 {
        assert_eq!(
            s.update(&inp(Faults::NONE, true, Some(DRIVE))).state(),
            State::SafeStop
        );
    }
    // Fault present during a fresh press: stays.
    s.update(&inp(Faults::OVERRUN, false, None));
    assert_eq!(
        s.update(&inp(Faults::OVERRUN, true, None)).state(),
        State::SafeStop
    );
    // Release while faulty, press while healthy: re-engages.
    s.update(&inp(Faults::OVERRUN, false, None));
    let o = s.update(&inp(Faults::NONE, true, Some(DRIVE)));
    assert_eq!(o.state(), State::Engaged);
    assert!(o.engaged_now);
}

#[test]
fn safe_stop_to_standby_when_clear_and_released() {
    let mut s = engaged();
    s.update(&inp(Faults::BUS_ERROR, true, Some(DRIVE)));
    assert_eq!(
        s.update(&inp(Faults::BUS_ERROR, false, None)).state(),
        State::SafeStop
    );
    let o = s.update(&inp(Faults::NONE, false, None));
    assert_eq!(o.state(), State::Standby);
    assert_eq!(o.actuation, standby());
    assert_eq!(
        s.update(&inp(Faults::NONE, true, Some(DRIVE))).state(),
        State::Engaged
    );
}

#[test]
fn driver_override_disengages_at_once() {
    for brake in [true, false] {
        let mut s = engaged();
        let mut i = inp(Faults::NONE, true, Some(DRIVE));
        i.brake_override = brake;
        i.steer_override = !brake;
        let o = s.update(&i);
        assert_eq!(o.state(), State::Standby);
        assert_eq!(o.actuation, standby());
        // Also out of a safe stop.
        let mut s = engaged();
        s.update(&inp(Faults::SPEED_TIMEOUT, true, None));
        let mut i = inp(Faults::SPEED_TIMEOUT, true, None);
        i.brake_override = brake;
        i.steer_override = !brake;
        assert_eq!(s.update(&i).state(), State::Standby);
    }
}

#[test]
fn engage_release_goes_to_standby() {
    let mut s = engaged();
    assert_eq!(
        s.update(&inp(Faults::NONE, false, Some(DRIVE))).state(),
        State::Standby
    );
}

#[test]
fn shutdown_fault_safe_stops() {
    let mut s = engaged();
    let o = s.update(&inp(Faults::SHUTDOWN, true, Some(DRIVE)));
    assert_eq!(o.state(), State::SafeStop);
    assert_eq!(o.actuation.throttle, 0.0);
    assert!(o.actuation.brake > 0.0);
}

#[test]
fn state_wire_roundtrip() {
    for s in [
        State::Init,
        State::Standby,
        State::Engaged,
        State::SafeStop,
        State::Fault,
    ] {
        assert_eq!(State::from_raw(s as u8), Some(s));
    }
    assert_eq!(State::from_raw(5), None);
    assert_eq!(State::SafeStop.name(), "safe_stop");
}

#[test]
fn the_sent_command_carries_the_state_after_the_tick() {
    let mut s = engaged();
    let o = s.update(&inp(Faults::NONE, true, Some(DRIVE)));
    assert_eq!(o.state(), State::Engaged);
    assert_eq!(s.last_actuation(), o.actuation);
    let o = s.update(&inp(Faults::SPEED_TIMEOUT, true, Some(DRIVE)));
    assert_eq!((o.state(), o.actuation.throttle), (State::SafeStop, 0.0));
    // A command's own state is not read, and does not count as a limit.
    let mut s = engaged();
    let asked = Actuation {
        steer: 0.0,
        state: State::Fault,
        ..DRIVE
    };
    let o = s.update(&inp(Faults::NONE, true, Some(asked)));
    assert_eq!(o.state(), State::Engaged);
    assert!(!o.limited, "{o:?}");
}

#[test]
fn fault_is_latched_and_brakes() {
    let mut s = engaged();
    s.state = State::Fault;
    for engage in [true, false, true] {
        let o = s.update(&inp(Faults::NONE, engage, Some(DRIVE)));
        assert_eq!(o.state(), State::Fault);
        assert_eq!(o.actuation.throttle, 0.0);
        assert!(o.actuation.brake > 0.0, "{o:?}");
        assert!(o.freeze_integrators);
    }
}

#[test]
fn unvalidated_limits_fail_closed_instead_of_panicking() {
    assert_eq!(
        SupervisorConfig::default().fail_closed(),
        SupervisorConfig::default()
    );
    let bad = SupervisorConfig {
        max_steer: f32::NAN,
        max_throttle: -1.0,
        max_steer_delta_per_tick: f32::INFINITY,
        max_brake: f32::NAN,
        ..SupervisorConfig::default()
    };
    let closed = bad.fail_closed();
    closed.validate().unwrap_err(); // zero authority is not a usable config...
    let mut s = Supervisor::new(bad);
    // ...but engaging with a drive command neither panics nor moves the car.
    s.update(&inp(Faults::NONE, false, None));
    for _ in 0..5 {
        let o = s.update(&inp(Faults::NONE, true, Some(DRIVE)));
        assert_eq!(o.actuation.throttle, 0.0, "{o:?}");
        assert_eq!(o.actuation.steer, 0.0, "{o:?}");
    }
    let o = s.update(&inp(Faults::SPEED_TIMEOUT, true, Some(DRIVE)));
    assert!(o.actuation.brake > 0.0, "{o:?}");
}
