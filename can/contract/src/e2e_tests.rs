//! Unit tests of `e2e.rs`.

use super::*;
use crate::codec::{encode, DriverHeartbeat, VehicleSpeed};
use crate::spec::VEHICLE_SPEED;

const CYCLE_US: u64 = 20_000;

fn speed(counter: u8) -> CanFrame {
    encode(
        &VehicleSpeed {
            speed_mps: 5.0,
            yaw_rate_radps: 0.0,
        },
        counter,
    )
    .unwrap()
}

fn rx() -> E2eReceiver {
    E2eReceiver::new(&VEHICLE_SPEED, E2eConfig::default(), 0)
}

#[test]
fn sender_wraps_15_to_0() {
    let mut s = E2eSender::starting_at(14);
    let cs: Vec<u8> = (0..4)
        .map(|_| s.protect(&VehicleSpeed::default()).unwrap().data()[1] & 0x0F)
        .collect();
    assert_eq!(cs, [14, 15, 0, 1]);
    // A refused message does not consume a counter value.
    assert!(s
        .protect(&VehicleSpeed {
            speed_mps: -1.0,
            yaw_rate_radps: 0.0
        })
        .is_err());
    assert_eq!(s.next_counter(), 2);
}

#[test]
fn receiver_accepts_wrap_15_to_0() {
    let mut r = rx();
    let mut t = 0;
    let mut statuses = vec![];
    for c in [13u8, 14, 15, 0, 1] {
        t += CYCLE_US;
        statuses.push(r.receive::<VehicleSpeed>(&speed(c), t).unwrap().1);
    }
    assert_eq!(statuses[0], CheckStatus::Initial);
    assert!(
        statuses[1..].iter().all(|s| *s == CheckStatus::Ok),
        "{statuses:?}"
    );
    assert_eq!(r.health(), Health::Valid);
    assert_eq!(r.counters().ok, 5);
}

#[test]
fn lost_frames_within_max_delta_and_across_wrap() {
    let mut r = rx();
    r.receive::<VehicleSpeed>(&speed(15), 1).unwrap();
    // 15 -> 1 is delta 2 across the wrap: one frame lost, accepted.
    let (_, s) = r.receive::<VehicleSpeed>(&speed(1), 2).unwrap();
    assert_eq!(s, CheckStatus::OkSomeLost(1));
    assert_eq!(r.counters().lost, 1);
    // 1 -> 4 is delta 3 > 2: a jump, rejected, counted; then resynced.
    let e = r.receive::<VehicleSpeed>(&speed(4), 3).unwrap_err();
    assert_eq!(
        e,
        CanError::CounterJump {
            message: "NEAT_VehicleSpeed",
            from: 1,
            to: 4,
            delta: 3,
            max_delta: 2
        }
    );
    assert_eq!(r.counters().jumps, 1);
    assert_eq!(
        r.receive::<VehicleSpeed>(&speed(5), 4).unwrap().1,
        CheckStatus::Ok
    );
}

#[test]
fn max_delta_one_rejects_any_loss() {
    let cfg = E2eConfig {
        max_delta_counter: 1,
        ..Default::default()
    };
    let mut r = E2eReceiver::new(&VEHICLE_SPEED, cfg, 0);
    r.receive::<VehicleSpeed>(&speed(3), 1).unwrap();
    assert!(matches!(
        r.receive::<VehicleSpeed>(&speed(5), 2),
        Err(CanError::CounterJump { delta: 2, .. })
    ));
}

#[test]
fn repeats_are_rejected_and_frozen_counter_turns_faulty() {
    let mut r = rx();
    r.receive::<VehicleSpeed>(&speed(7), 1).unwrap();
    for i in 0..3 {
        let e = r.receive::<VehicleSpeed>(&speed(7), 2 + i).unwrap_err();
        assert_eq!(
            e,
            CanError::RepeatedCounter {
                message: "NEAT_VehicleSpeed",
                counter: 7
            }
        );
    }
    assert_eq!(r.counters().repeated, 3);
    assert_eq!(r.health(), Health::Faulty(FaultCause::ConsecutiveErrors));
    // Recovery needs ok_to_recover (3) good frames in a row.
    r.receive::<VehicleSpeed>(&speed(8), 10).unwrap();
    r.receive::<VehicleSpeed>(&speed(9), 11).unwrap();
    assert!(!r.is_valid());
    r.receive::<VehicleSpeed>(&speed(10), 12).unwrap();
    assert!(r.is_valid());
}

#[test]
fn errors_must_be_consecutive() {
    let mut r = rx();
    r.receive::<VehicleSpeed>(&speed(0), 1).unwrap();
    for c in 1..10u8 {
        // bad, good, bad, good ... never 3 in a row.
        if c % 2 == 1 {
            let mut b = speed(c);
            b.payload_mut()[4] ^= 1;
            assert!(matches!(
                r.receive::<VehicleSpeed>(&b, 2),
                Err(CanError::CrcMismatch { .. })
            ));
        } else {
            r.receive::<VehicleSpeed>(&speed(c), 2).unwrap();
        }
    }
    assert_eq!(r.health(), Health::Valid);
    assert_eq!(r.counters().crc_errors, 5);
}

#[test]
fn latched_fault_needs_reset() {
    let cfg = E2eConfig {
        ok_to_recover: 0,
        max_consecutive_errors: 1,
        ..Default::default()
    };
    let mut r = E2eReceiver::new(&VEHICLE_SPEED, cfg, 0);
    let f = speed(0).with_len(6).unwrap();
    assert!(matches!(
        r.receive::<VehicleSpeed>(&f, 1),
        Err(CanError::WrongDlc { .. })
    ));
    assert_eq!(r.health(), Health::Faulty(FaultCause::ConsecutiveErrors));
    for c in 0..10 {
        r.receive::<VehicleSpeed>(&speed(c), 2 + u64::from(c))
            .unwrap();
    }
    assert!(!r.is_valid());
    r.reset(100);
    r.receive::<VehicleSpeed>(&speed(3), 101).unwrap();
    assert!(r.is_valid());
}

#[test]
fn timeout_is_a_multiple_of_the_dbc_cycle() {
    let mut r = rx();
    assert_eq!(r.timeout_us(), 3 * CYCLE_US);
    // Not yet: exactly at the timeout is still fine.
    assert_eq!(r.poll(3 * CYCLE_US).unwrap(), Health::Init);
    let e = r.poll(3 * CYCLE_US + 1).unwrap_err();
    assert!(matches!(
        e,
        CanError::Timeout {
            timeout_us: 60_000,
            ..
        }
    ));
    // Reported once per transition.
    assert_eq!(
        r.poll(10 * CYCLE_US).unwrap(),
        Health::Faulty(FaultCause::Timeout)
    );
    assert_eq!(r.counters().timeouts, 1);
    // After a timeout the counter history is void: any counter is Initial.
    let (_, s) = r.receive::<VehicleSpeed>(&speed(9), 11 * CYCLE_US).unwrap();
    assert_eq!(s, CheckStatus::Initial);
    for (i, c) in [10u8, 11].iter().enumerate() {
        r.receive::<VehicleSpeed>(&speed(*c), (12 + i as u64) * CYCLE_US)
            .unwrap();
    }
    assert!(r.is_valid());
    // Valid frames keep it alive; silence after them times out again.
    assert!(r.poll(13 * CYCLE_US + 3 * CYCLE_US).is_ok());
    assert!(r.poll(13 * CYCLE_US + 3 * CYCLE_US + 1).is_err());
    assert_eq!(r.counters().timeouts, 2);
}

#[test]
fn time_going_backwards_is_not_a_timeout() {
    let mut r = E2eReceiver::new(&VEHICLE_SPEED, E2eConfig::default(), 999_990);
    r.receive::<VehicleSpeed>(&speed(0), 1_000_000).unwrap();
    assert_eq!(r.poll(5).unwrap(), Health::Valid);
}

#[test]
fn inbox_dispatches_and_counts() {
    let mut inbox = Inbox::for_node(Node::Neat, E2eConfig::default(), 0);
    let names: Vec<_> = inbox.specs().map(|s| s.name).collect();
    assert_eq!(
        names,
        [
            "NEAT_DriverHeartbeat",
            "NEAT_VehicleSpeed",
            "NEAT_RouteTarget"
        ]
    );
    let (m, _) = inbox.on_frame(&speed(0), 1).unwrap();
    assert!(matches!(m, AnyMessage::VehicleSpeed(_)));
    let hb = encode(
        &DriverHeartbeat {
            engage_request: true,
            ..Default::default()
        },
        0,
    )
    .unwrap();
    assert!(
        matches!(inbox.on_frame(&hb, 1).unwrap().0, AnyMessage::DriverHeartbeat(h) if h.engage_request)
    );
    // NEAT does not read its own actuation frames.
    let act = encode(&crate::codec::Actuation::default(), 0).unwrap();
    assert!(matches!(
        inbox.on_frame(&act, 1),
        Err(CanError::UnknownId { .. })
    ));
    let ext = speed(1).with_id(crate::frame::CanId::Extended(0x0B0));
    assert!(matches!(
        inbox.on_frame(&ext, 2),
        Err(CanError::IdFormatMismatch { .. })
    ));
    assert_eq!(
        inbox.receiver(&VEHICLE_SPEED).unwrap().counters().id_format,
        1
    );
    assert_eq!(inbox.bus_counters().unknown_id, 1);
    let e = inbox.on_error_frame(crate::frame::BusErrorFrame {
        class: 0x40,
        data: [0; 8],
    });
    assert!(matches!(e, CanError::ErrorFrame(_)));
    assert_eq!(inbox.bus_counters().bus_off, 1);
    // Route target never arrived: its (300 ms) timeout fires first.
    assert!(inbox.poll(200_000).is_err()); // speed and heartbeat (60 ms)
    assert!(matches!(
        inbox.poll(301_000),
        Err(CanError::Timeout {
            message: "NEAT_RouteTarget",
            ..
        })
    ));
    let plant = Inbox::for_node(Node::Vehicle, E2eConfig::default(), 0);
    // Actuation, runtime status, camera status, GNSS status.
    assert_eq!(plant.specs().count(), 4);
}
