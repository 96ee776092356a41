//! Bad-input fuzzing of the decoder and the E2E checker with proptest over
//! four properties. Every `cargo test` runs a smoke share (1/100) of the
//! cases; the long run, 1,000,000 cases in total, is opt-in:
//! `NEAT_FUZZ_FULL=1 cargo test --workspace --test fuzz`. Failing cases are
//! kept in `proptest-regressions/` next to this file and replayed first.
//!
//! Never a panic, every fault typed, and the properties that must hold:
//! valid frames round-trip, and any corruption of a protected frame is
//! rejected (CRC-8 detects every single-bit and every burst up to 8 bits).

use neat_can::codec::{decode_any, SignalValues};
use neat_can::e2e::{E2eConfig, E2eReceiver, Inbox};
use neat_can::spec::{MESSAGES, VEHICLE_SPEED};
use neat_can::*;
use proptest::prelude::*;

/// Cases for one property: `full` in the opt-in long run, 1/100 otherwise.
fn cases(full: u32) -> u32 {
    if std::env::var_os("NEAT_FUZZ_FULL").is_some_and(|v| v != "0") {
        full
    } else {
        full / 100
    }
}

fn arb_id() -> impl Strategy<Value = CanId> {
    prop_oneof![
        // Mostly contract IDs so the deeper checks are reached.
        4 => prop::sample::select(vec![0x0A0u16, 0x0B0, 0x120, 0x200, 0x310]).prop_map(CanId::Standard),
        1 => (0u16..=0x7FF).prop_map(CanId::Standard),
        1 => prop::sample::select(vec![0x0A0u32, 0x0B0, 0x120, 0x200, 0x310]).prop_map(CanId::Extended),
        1 => (0u32..=0x1FFF_FFFF).prop_map(CanId::Extended),
    ]
}

fn arb_frame() -> impl Strategy<Value = CanFrame> {
    // Every length a frame can hold (0..=8; `CanFrame` refuses more).
    (arb_id(), 0u8..=8, any::<[u8; 8]>())
        .prop_map(|(id, len, data)| CanFrame::from_parts(id, len, data).expect("len <= 8"))
}

/// A valid frame of a random contract message with random in-range values.
fn arb_valid() -> impl Strategy<Value = CanFrame> {
    (0usize..MESSAGES.len(), any::<[u32; 32]>(), 0u8..16).prop_map(|(m, r, c)| {
        let spec = MESSAGES[m];
        let mut v = SignalValues::zeroed(spec);
        for (i, s) in spec.signals.iter().enumerate().skip(2) {
            v.values[i] = if s.values.is_empty() {
                let raw_lo = (s.min / s.scale).round();
                let raw_hi = (s.max / s.scale).round();
                let span = (raw_hi - raw_lo) as u64 + 1;
                (raw_lo + (u64::from(r[i]) % span) as f64) * s.scale
            } else {
                s.values[r[i] as usize % s.values.len()].0 as f64
            };
        }
        v.encode(c).expect("in-range values encode")
    })
}

/// One receive-side event for the E2E checker.
#[derive(Debug, Clone)]
enum Ev {
    Valid { counter: u8, dt_us: u64 },
    Garbage(CanFrame, u64),
    Flip { counter: u8, bit: u8, dt_us: u64 },
    Poll(u64),
}

fn arb_ev() -> impl Strategy<Value = Ev> {
    prop_oneof![
        6 => (0u8..16, 0u64..100_000).prop_map(|(counter, dt_us)| Ev::Valid { counter, dt_us }),
        1 => (arb_frame(), 0u64..100_000).prop_map(|(f, t)| Ev::Garbage(f, t)),
        1 => (0u8..16, 0u8..64, 0u64..100_000).prop_map(|(counter, bit, dt_us)| Ev::Flip { counter, bit, dt_us }),
        1 => (0u64..1_000_000).prop_map(Ev::Poll),
    ]
}

fn speed_frame(counter: u8) -> CanFrame {
    encode(
        &VehicleSpeed {
            speed_mps: 3.0,
            yaw_rate_radps: 0.1,
        },
        counter,
    )
    .unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(400_000), ..ProptestConfig::default() })]

    /// Arbitrary frames: decode_any and the inbox never panic; an accepted
    /// frame re-encodes to the same bits in every signal (reserved bits are
    /// ignored by receivers, as usual for DBC contracts).
    #[test]
    fn decoder_total_on_arbitrary_frames(frame in arb_frame()) {
        match decode_any(&frame) {
            Ok(_) => {
                let v = SignalValues::decode(&frame).unwrap();
                let counter = v.values[1] as u8;
                let again = v.encode(counter).unwrap();
                let used = v.spec.signals[1..].iter().fold(0u64, |m, s| m | (s.mask() << s.start_bit));
                let word = |f: &CanFrame| u64::from_le_bytes(*f.data()) & used;
                prop_assert_eq!((again.id(), again.len()), (frame.id(), frame.len()));
                prop_assert_eq!(word(&again), word(&frame));
            }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        let mut inbox = Inbox::for_node(Node::Neat, E2eConfig::default(), 0);
        let _ = inbox.on_frame(&frame, 1);
        let mut plant = Inbox::for_node(Node::Vehicle, E2eConfig::default(), 0);
        let _ = plant.on_frame(&frame, 1);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(250_000), ..ProptestConfig::default() })]

    /// Valid frames always decode, and flipping any one bit of the payload
    /// (CRC byte included) or changing the DLC is always rejected.
    #[test]
    fn corruption_is_always_detected(frame in arb_valid(), bit in 0usize..64, len in 0u8..=8) {
        prop_assert!(decode_any(&frame).is_ok());
        let mut bad = frame;
        bad.payload_mut()[bit / 8] ^= 1 << (bit % 8);
        prop_assert!(decode_any(&bad).is_err());
        if len != frame.len() {
            let short = frame.with_len(len).expect("len <= 8");
            let is_wrong_dlc = matches!(decode_any(&short), Err(CanError::WrongDlc { .. }));
            prop_assert!(is_wrong_dlc);
        }
        let ext = frame.with_id(CanId::Extended(frame.id().raw()));
        let is_mixup = matches!(decode_any(&ext), Err(CanError::IdFormatMismatch { .. }));
        prop_assert!(is_mixup);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(100_000), ..ProptestConfig::default() })]

    /// Random event sequences through one E2E receiver: never a panic,
    /// counts add up, and acceptance follows the counter rules exactly.
    #[test]
    fn e2e_checker_sequences(events in prop::collection::vec(arb_ev(), 1..40), cfg in (1u8..=14, 1u8..=5, 1u32..=5, 0u8..=3)) {
        let cfg = E2eConfig { max_delta_counter: cfg.0, max_consecutive_errors: cfg.1, timeout_cycles: cfg.2, ok_to_recover: cfg.3 };
        let mut r = E2eReceiver::new(&VEHICLE_SPEED, cfg, 0);
        let mut now = 0u64;
        let mut last: Option<u8> = None;
        let mut last_valid = 0u64;
        let mut accepted = 0u64;
        let mut errors_in_row = 0u32;
        for ev in events {
            match ev {
                Ev::Valid { counter, dt_us } => {
                    now += dt_us;
                    if now - last_valid > r.timeout_us() { last = None; }
                    let res = r.receive::<VehicleSpeed>(&speed_frame(counter), now);
                    let expect_ok = match last {
                        None => true,
                        Some(l) => { let d = counter.wrapping_sub(l) & 15; d >= 1 && d <= cfg.max_delta_counter }
                    };
                    prop_assert_eq!(res.is_ok(), expect_ok, "counter {} after {:?}", counter, last);
                    if res.is_ok() {
                        accepted += 1; last_valid = now; errors_in_row = 0;
                        last = Some(counter);
                    } else {
                        errors_in_row += 1;
                        // a jump resynchronises on the new counter, a repeat does not
                        if last != Some(counter) { last = Some(counter); }
                    }
                }
                Ev::Garbage(f, dt) => {
                    now += dt;
                    if now - last_valid > r.timeout_us() { last = None; }
                    // A random frame that happens to be a correctly sealed
                    // speed frame is a valid frame, covered by Ev::Valid.
                    if neat_can::codec::check_frame(&VEHICLE_SPEED, &f).is_ok() { continue; }
                    let res = r.check(&f, now);
                    prop_assert!(res.is_err());
                    errors_in_row += 1;
                }
                Ev::Flip { counter, bit, dt_us } => {
                    now += dt_us;
                    if now - last_valid > r.timeout_us() { last = None; }
                    let mut f = speed_frame(counter);
                    f.payload_mut()[usize::from(bit / 8)] ^= 1 << (bit % 8);
                    let res = r.receive::<VehicleSpeed>(&f, now);
                    let is_crc = matches!(res, Err(CanError::CrcMismatch { .. }));
                    prop_assert!(is_crc);
                    errors_in_row += 1;
                }
                Ev::Poll(dt) => {
                    now += dt;
                    let _ = r.poll(now);
                    if now - last_valid > r.timeout_us() {
                        last = None;
                        prop_assert_eq!(r.health(), Health::Faulty(FaultCause::Timeout));
                    }
                }
            }
            if errors_in_row >= u32::from(cfg.max_consecutive_errors) {
                prop_assert!(matches!(r.health(), Health::Faulty(_)));
            }
        }
        prop_assert_eq!(r.counters().ok, accepted);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(250_000), ..ProptestConfig::default() })]

    /// Out-of-range and non-finite physical values are refused on encode
    /// with the signal named; in-range values round-trip within half a step.
    #[test]
    fn encode_range_checks(steer in prop::num::f32::ANY, thr in -2.0f32..2.0, speed in -10.0f32..200.0, x in -400.0f32..400.0) {
        let a = Actuation { steer, throttle: thr, brake: 0.0, state: RuntimeState::Engaged };
        match encode(&a, 0) {
            Ok(f) => {
                prop_assert!(steer.is_finite() && (-1.0..=1.0).contains(&steer) && (0.0..=1.0).contains(&thr));
                let (d, _) = neat_can::decode::<Actuation>(&f).unwrap();
                prop_assert!((d.steer - steer).abs() <= 0.5e-4 + 1e-6);
                prop_assert!((d.throttle - thr).abs() <= 0.5e-4 + 1e-6);
            }
            Err(CanError::OutOfRange { signal, .. }) => prop_assert!(signal == "ACT_Steer" || signal == "ACT_Throttle"),
            Err(CanError::NotFinite { signal }) => prop_assert_eq!(signal, "ACT_Steer"),
            Err(e) => prop_assert!(false, "unexpected {}", e),
        }
        let v = VehicleSpeed { speed_mps: speed, yaw_rate_radps: 0.0 };
        prop_assert_eq!(encode(&v, 0).is_ok(), (0.0..=100.0).contains(&speed));
        let t = RouteTarget { x_m: x, y_m: -x };
        prop_assert_eq!(encode(&t, 0).is_ok(), (-300.0..=300.0).contains(&x));
    }
}
