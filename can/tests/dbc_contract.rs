//! Proves the constant tables in `neat_can::spec` match `can/neat.dbc`, parsed
//! by the `can-dbc` crate: every message (ID, DLC, sender, cycle time, send
//! type, E2E data ID) and every signal (start bit, length, byte order,
//! signedness, scale, offset, range, unit, receivers, value table).

mod dbc_common;

use can_dbc::{ByteOrder, Dbc, MessageId, ValueType};
use dbc_common::{attr_int, num, send_type_label};
use neat_can::spec::{MessageSpec, SignalRole, DBC_TEXT, MESSAGES};

fn dbc() -> Dbc {
    Dbc::try_from(DBC_TEXT).expect("can/neat.dbc must parse")
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn dbc_lists_exactly_the_contract_messages() {
    let d = dbc();
    let mut ids: Vec<u32> = d.messages.iter().map(|m| m.id.raw()).collect();
    ids.sort();
    let mut ours: Vec<u32> = MESSAGES.iter().map(|m| u32::from(m.id)).collect();
    ours.sort();
    assert_eq!(ids, ours);
    let nodes: Vec<_> = d.nodes.iter().map(|n| n.0.clone()).collect();
    assert_eq!(nodes, ["NEAT", "VEHICLE"]);
}

fn check_message(d: &Dbc, spec: &MessageSpec) {
    let id = MessageId::Standard(spec.id);
    let m = d
        .messages
        .iter()
        .find(|m| m.id == id)
        .unwrap_or_else(|| panic!("{} missing from DBC", spec.name));
    assert_eq!(m.name, spec.name);
    assert_eq!(m.size, u64::from(spec.dlc), "{} DLC", spec.name);
    assert_eq!(
        m.transmitter.as_deref(),
        Some(spec.sender.name()),
        "{} sender",
        spec.name
    );
    assert_eq!(
        attr_int(d, id, "GenMsgCycleTime"),
        i64::from(spec.cycle_ms),
        "{} cycle",
        spec.name
    );
    assert_eq!(
        send_type_label(d, id),
        spec.send_type.label(),
        "{} send type",
        spec.name
    );
    assert_eq!(
        attr_int(d, id, "E2EDataID"),
        i64::from(spec.data_id),
        "{} data id",
        spec.name
    );
    assert_eq!(
        m.signals.len(),
        spec.signals.len(),
        "{} signal count",
        spec.name
    );
    let receiver = match spec.sender {
        neat_can::Node::Neat => "VEHICLE",
        neat_can::Node::Vehicle => "NEAT",
    };
    let mut used = 0u64;
    for (s, ours) in m.signals.iter().zip(spec.signals) {
        let what = format!("{}.{}", spec.name, ours.name);
        assert_eq!(s.name, ours.name, "{what} order/name");
        assert_eq!(s.start_bit, u64::from(ours.start_bit), "{what} start bit");
        assert_eq!(s.size, u64::from(ours.len), "{what} length");
        assert_eq!(s.byte_order, ByteOrder::LittleEndian, "{what} byte order");
        let signed = s.value_type == ValueType::Signed;
        assert_eq!(signed, ours.signed, "{what} signedness");
        assert!(
            close(s.factor, ours.scale),
            "{what} scale {} vs {}",
            s.factor,
            ours.scale
        );
        assert!(close(s.offset, ours.offset), "{what} offset");
        assert!(
            close(num(&s.min), ours.min),
            "{what} min {:?} vs {}",
            s.min,
            ours.min
        );
        assert!(
            close(num(&s.max), ours.max),
            "{what} max {:?} vs {}",
            s.max,
            ours.max
        );
        assert_eq!(s.unit, ours.unit, "{what} unit");
        assert_eq!(s.receivers, [receiver], "{what} receivers");
        // The DBC range must be representable in the bit field.
        let (lo, hi) = ours.raw_limits();
        let raw_min = ((ours.min - ours.offset) / ours.scale).round() as i64;
        let raw_max = ((ours.max - ours.offset) / ours.scale).round() as i64;
        assert!(
            lo <= raw_min && raw_max <= hi,
            "{what} range does not fit {} bits",
            ours.len
        );
        // No overlapping signals, all inside the DLC.
        let bits = ours.mask() << ours.start_bit;
        assert_eq!(used & bits, 0, "{what} overlaps another signal");
        assert!(u32::from(ours.start_bit) + u32::from(ours.len) <= u32::from(spec.dlc) * 8);
        used |= bits;
        // Value tables.
        let vals: Vec<(u64, String)> = d
            .value_descriptions_for_signal(id, &s.name)
            .map(|v| {
                v.iter()
                    .map(|x| (x.id as u64, x.description.clone()))
                    .collect()
            })
            .unwrap_or_default();
        let ours_vals: Vec<(u64, String)> = ours
            .values
            .iter()
            .map(|(r, l)| (*r, l.to_string()))
            .collect();
        assert_eq!(vals, ours_vals, "{what} value table");
    }
    // E2E layout: CRC is byte 0, the alive counter the low nibble of byte 1.
    let crc = spec.crc_signal();
    assert_eq!(
        (crc.role, crc.start_bit, crc.len, crc.signed),
        (SignalRole::Crc, 0, 8, false)
    );
    let ctr = spec.counter_signal();
    assert_eq!(
        (ctr.role, ctr.start_bit, ctr.len, ctr.signed),
        (SignalRole::Counter, 8, 4, false)
    );
    assert!(spec.signals[2..].iter().all(|s| s.role == SignalRole::Data));
}

#[test]
fn every_message_and_signal_matches_the_dbc() {
    let d = dbc();
    for spec in MESSAGES {
        check_message(&d, spec);
    }
}

#[test]
fn cycle_times_meet_the_issue() {
    use neat_can::spec::*;
    assert_eq!(ACTUATION.cycle_ms, 50, "actuation every 50 ms control tick");
    assert_eq!(RUNTIME_STATUS.cycle_ms, 100, "status at 10 Hz");
    assert!(
        (10..=20).contains(&VEHICLE_SPEED.cycle_ms),
        "speed at 50..100 Hz"
    );
    assert_eq!(GNSS_STATUS.cycle_ms, 100, "GNSS status at 10 Hz");
    // Cyclic; a message sent only while its feature is in use (GNSS status)
    // is cyclic while it is.
    for m in MESSAGES {
        let cyclic = match m.send_type {
            SendType::Cyclic => true,
            SendType::IfActive => m.sender == Node::Neat,
            SendType::OnEvent => false,
        };
        assert!(cyclic && m.cycle_ms > 0, "{}: {:?}", m.name, m.send_type);
    }
    let mut ids: Vec<u16> = MESSAGES.iter().map(|m| m.data_id).collect();
    ids.dedup();
    assert_eq!(ids.len(), MESSAGES.len(), "data IDs must be distinct");
}

#[test]
fn a_tampered_dbc_is_caught() {
    // The check must be able to fail: move one signal by a bit.
    let bad = DBC_TEXT.replace("ACT_Steer : 16|16@1-", "ACT_Steer : 17|16@1-");
    let d = Dbc::try_from(bad.as_str()).unwrap();
    let r = std::panic::catch_unwind(|| check_message(&d, &neat_can::spec::ACTUATION));
    assert!(r.is_err());
    let bad = DBC_TEXT.replace("(0.01,0) [0|100] \"m/s\"", "(0.02,0) [0|100] \"m/s\"");
    let d = Dbc::try_from(bad.as_str()).unwrap();
    let r = std::panic::catch_unwind(|| check_message(&d, &neat_can::spec::VEHICLE_SPEED));
    assert!(r.is_err());
}
