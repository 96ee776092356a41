//! Unit tests of `codec.rs`.

use super::*;
use crate::spec::MESSAGES;

fn close(a: f32, b: f32, step: f32) -> bool {
    (a - b).abs() <= step / 2.0 + 1e-6
}

#[test]
fn actuation_round_trip() {
    for (steer, thr, brk, st) in [
        (-1.0, 0.0, 1.0, RuntimeState::SafeStop),
        (1.0, 1.0, 0.0, RuntimeState::Engaged),
        (0.12345, 0.333, 0.0001, RuntimeState::Standby),
        (0.0, 0.0, 0.0, RuntimeState::Init),
    ] {
        let m = Actuation {
            steer,
            throttle: thr,
            brake: brk,
            state: st,
        };
        let f = encode(&m, 5).unwrap();
        assert_eq!(f.id(), CanId::Standard(0x120));
        let (d, c) = decode::<Actuation>(&f).unwrap();
        assert_eq!(c, 5);
        assert_eq!(d.state, st);
        assert!(
            close(d.steer, steer, 1e-4)
                && close(d.throttle, thr, 1e-4)
                && close(d.brake, brk, 1e-4),
            "{d:?}"
        );
    }
}

#[test]
fn status_round_trip_and_saturation() {
    let m = RuntimeStatus {
        state: RuntimeState::Fault,
        fault_bits: 0xBEEF,
        deadline_misses: 2047,
        perception_age_ms: 1023,
        perception_latency_ms: 0,
        log_degraded: true,
    };
    let (d, _) = decode::<RuntimeStatus>(&encode(&m, 0).unwrap()).unwrap();
    assert_eq!(d, m);
    let big = RuntimeStatus {
        deadline_misses: 1_000_000,
        perception_age_ms: 5000,
        perception_latency_ms: 99_999,
        ..m
    };
    let (d, _) = decode::<RuntimeStatus>(&encode(&big, 0).unwrap()).unwrap();
    assert_eq!(
        (
            d.deadline_misses,
            d.perception_age_ms,
            d.perception_latency_ms
        ),
        (2047, 1023, 1023)
    );
}

#[test]
fn speed_route_heartbeat_round_trip() {
    let v = VehicleSpeed {
        speed_mps: 27.78,
        yaw_rate_radps: -2.9999,
    };
    let (d, _) = decode::<VehicleSpeed>(&encode(&v, 1).unwrap()).unwrap();
    assert!(
        close(d.speed_mps, v.speed_mps, 0.01) && close(d.yaw_rate_radps, v.yaw_rate_radps, 1e-4)
    );
    let r = RouteTarget {
        x_m: -300.0,
        y_m: 299.99,
    };
    let (d, _) = decode::<RouteTarget>(&encode(&r, 2).unwrap()).unwrap();
    assert!(close(d.x_m, r.x_m, 0.01) && close(d.y_m, r.y_m, 0.01));
    for bits in 0..16u8 {
        let h = DriverHeartbeat {
            engage_request: bits & 1 != 0,
            brake_pedal_override: bits & 2 != 0,
            steering_override: bits & 4 != 0,
            accelerator_override: bits & 8 != 0,
        };
        let (d, _) = decode::<DriverHeartbeat>(&encode(&h, bits).unwrap()).unwrap();
        assert_eq!(d, h);
        assert_eq!(d.any_override(), bits & 0b1110 != 0);
    }
}

#[test]
fn range_checks_on_encode() {
    let e = encode(
        &Actuation {
            steer: 1.01,
            ..Default::default()
        },
        0,
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            CanError::OutOfRange {
                signal: "ACT_Steer",
                ..
            }
        ),
        "{e}"
    );
    let e = encode(
        &Actuation {
            throttle: -0.1,
            ..Default::default()
        },
        0,
    )
    .unwrap_err();
    assert!(matches!(
        e,
        CanError::OutOfRange {
            signal: "ACT_Throttle",
            ..
        }
    ));
    let e = encode(
        &Actuation {
            brake: f32::NAN,
            ..Default::default()
        },
        0,
    )
    .unwrap_err();
    assert_eq!(
        e,
        CanError::NotFinite {
            signal: "ACT_Brake"
        }
    );
    let e = encode(
        &VehicleSpeed {
            speed_mps: 100.5,
            yaw_rate_radps: 0.0,
        },
        0,
    )
    .unwrap_err();
    assert!(matches!(
        e,
        CanError::OutOfRange {
            signal: "VSP_Speed",
            ..
        }
    ));
    let e = encode(
        &RouteTarget {
            x_m: 0.0,
            y_m: f32::INFINITY,
        },
        0,
    )
    .unwrap_err();
    assert_eq!(
        e,
        CanError::NotFinite {
            signal: "RTG_TargetY"
        }
    );
}

#[test]
fn range_checks_on_decode() {
    // A correctly sealed frame whose steer raw value is 12000 (1.2).
    let word = actuation::STEER.insert_raw(0, 12000);
    let f = seal(&ACTUATION, word, 0);
    let e = decode::<Actuation>(&f).unwrap_err();
    assert!(
        matches!(
            e,
            CanError::OutOfRange {
                signal: "ACT_Steer",
                ..
            }
        ),
        "{e}"
    );
    // Runtime state 9 is not in the value table.
    let word = actuation::RUNTIME_STATE.insert_raw(0, 9);
    let e = decode::<Actuation>(&seal(&ACTUATION, word, 0)).unwrap_err();
    assert_eq!(
        e,
        CanError::InvalidEnum {
            signal: "ACT_RuntimeState",
            raw: 9
        }
    );
}

#[test]
fn frame_level_faults() {
    let good = encode(&VehicleSpeed::default(), 0).unwrap();
    let f = good.with_len(7).unwrap();
    assert_eq!(
        decode::<VehicleSpeed>(&f).unwrap_err(),
        CanError::WrongDlc {
            message: "NEAT_VehicleSpeed",
            expected: 8,
            got: 7
        }
    );
    let f = good.with_id(CanId::Extended(0x0B0));
    assert!(matches!(
        decode_any(&f).unwrap_err(),
        CanError::IdFormatMismatch { .. }
    ));
    assert!(matches!(
        decode::<VehicleSpeed>(&f).unwrap_err(),
        CanError::IdFormatMismatch { .. }
    ));
    let f = good.with_id(CanId::Standard(0x123));
    assert_eq!(
        decode_any(&f).unwrap_err(),
        CanError::UnknownId {
            id: CanId::Standard(0x123)
        }
    );
    let mut f = good;
    f.payload_mut()[3] ^= 0x10;
    assert!(matches!(
        decode::<VehicleSpeed>(&f).unwrap_err(),
        CanError::CrcMismatch { .. }
    ));
    // A frame of another message, even with a valid CRC, is not this one.
    let other = encode(&RouteTarget::default(), 0).unwrap();
    assert!(matches!(
        decode::<VehicleSpeed>(&other).unwrap_err(),
        CanError::UnknownId { .. }
    ));
}

#[test]
fn generic_values_match_typed_encoding() {
    let m = Actuation {
        steer: -0.5,
        throttle: 0.25,
        brake: 0.0,
        state: RuntimeState::Engaged,
    };
    let typed = encode(&m, 9).unwrap();
    let mut v = SignalValues::zeroed(&ACTUATION);
    v.values[2] = 2.0;
    v.values[3] = -0.5;
    v.values[4] = 0.25;
    assert_eq!(v.encode(9).unwrap(), typed);
    let back = SignalValues::decode(&typed).unwrap();
    assert_eq!(back.values[1], 9.0);
    assert_eq!(back.values[0], f64::from(typed.data()[0]));
    for spec in MESSAGES {
        let f = SignalValues::zeroed(spec).encode(3).unwrap();
        assert_eq!(SignalValues::decode(&f).unwrap().spec.name, spec.name);
        assert!(decode_any(&f).is_ok());
    }
}

#[test]
fn counter_lives_in_low_nibble_of_byte1() {
    for c in 0..16u8 {
        let f = encode(&DriverHeartbeat::default(), c).unwrap();
        assert_eq!(f.data()[1] & 0x0F, c);
    }
    // Bits above 4 are ignored, not carried into the next field.
    let f = encode(&Actuation::default(), 0x1F).unwrap();
    assert_eq!(f.data()[1], 0x0F);
}

fn kind_of(m: &AnyMessage) -> MessageKind {
    match m {
        AnyMessage::DriverHeartbeat(_) => MessageKind::DriverHeartbeat,
        AnyMessage::VehicleSpeed(_) => MessageKind::VehicleSpeed,
        AnyMessage::Actuation(_) => MessageKind::Actuation,
        AnyMessage::RouteTarget(_) => MessageKind::RouteTarget,
        AnyMessage::RuntimeStatus(_) => MessageKind::RuntimeStatus,
        AnyMessage::CameraStatus(_) => MessageKind::CameraStatus,
        AnyMessage::GnssStatus(_) => MessageKind::GnssStatus,
    }
}

#[test]
fn every_message_decodes_as_its_own_kind() {
    for m in MESSAGES {
        assert_eq!(m.kind.spec(), m, "{}", m.name);
        let f = SignalValues::zeroed(m).encode(7).unwrap();
        let (any, counter) = decode_any(&f).unwrap();
        assert_eq!((kind_of(&any), counter), (m.kind, 7), "{}", m.name);
    }
}

#[test]
fn runtime_state_is_the_dbc_value_table() {
    for signal in [actuation::RUNTIME_STATE, runtime_status::RUNTIME_STATE] {
        for &(raw, label) in signal.values {
            let s = RuntimeState::from_raw(raw as u8).unwrap();
            assert_eq!((s as u64, s.label()), (raw, label), "{}", signal.name);
        }
        let last = signal.values.len() as u8;
        assert_eq!(RuntimeState::from_raw(last), None, "{}", signal.name);
    }
    assert_eq!(RuntimeState::SafeStop.name(), "safe_stop");
}
