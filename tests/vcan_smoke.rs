//! Minimal vcan tests that prove the HIL harness (`tests/vm/run.sh`) end to end:
//! real SocketCAN frames through the kernel's vcan driver.
//!
//! Convention for every vcan test in the workspace: `#[ignore = "needs vcan:
//! tests/vm/run.sh"]` on a `fn vcan_<name>()`, interface name from the
//! `NEAT_VCAN_IFACE` environment variable (second interface from
//! `NEAT_VCAN_IFACE2`). The harness runs them with `--ignored vcan_`.

use socketcan::{
    CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Frame, Socket, SocketOptions, StandardId,
};
use std::time::Duration;

/// The interface under test (`NEAT_VCAN_IFACE`, default `vcan0`).
fn iface() -> String {
    std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".to_string())
}

/// The second interface (`NEAT_VCAN_IFACE2`, default `vcan1`).
fn iface2() -> String {
    std::env::var("NEAT_VCAN_IFACE2").unwrap_or_else(|_| "vcan1".to_string())
}

fn open(name: &str) -> CanSocket {
    let s = CanSocket::open(name)
        .unwrap_or_else(|e| panic!("cannot open CAN interface {name} (run tests/vm/run.sh): {e}"));
    s.set_read_timeout(Duration::from_secs(2))
        .expect("set read timeout");
    s
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_roundtrip_standard_and_extended_ids() {
    let name = iface();
    let rx = open(&name);
    let tx = open(&name);
    for i in 0..200u32 {
        let payload = i.to_le_bytes();
        let len = (i % 5) as usize; // DLC 0..=4
        let frame = if i % 2 == 0 {
            CanFrame::new(
                StandardId::new((i % 0x800) as u16).unwrap(),
                &payload[..len],
            )
        } else {
            CanFrame::new(ExtendedId::new(0x1000_0000 | i).unwrap(), &payload[..len])
        }
        .unwrap();
        tx.write_frame(&frame).expect("write_frame");
        let got = rx.read_frame().expect("read_frame (frame lost on vcan?)");
        assert_eq!(got.raw_id(), frame.raw_id(), "frame {i}: id");
        assert_eq!(got.is_extended(), frame.is_extended(), "frame {i}: id kind");
        assert_eq!(got.data(), frame.data(), "frame {i}: payload");
    }
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_interfaces_are_isolated_and_filters_apply() {
    let (a, b) = (iface(), iface2());
    let rx_a = open(&a);
    rx_a.set_read_timeout(Duration::from_millis(300)).unwrap();
    // Kernel filter: only 0x123 passes on this socket.
    rx_a.set_filters(&[socketcan::CanFilter::new(0x123, 0x7ff)])
        .expect("set_filters");
    let tx_a = open(&a);
    let tx_b = open(&b);
    let on_b = CanFrame::new(StandardId::new(0x123).unwrap(), &[1]).unwrap();
    tx_b.write_frame(&on_b).expect("write on second interface");
    let foreign = CanFrame::new(StandardId::new(0x124).unwrap(), &[2]).unwrap();
    tx_a.write_frame(&foreign).expect("write foreign id");
    let wanted = CanFrame::new(StandardId::new(0x123).unwrap(), &[3]).unwrap();
    tx_a.write_frame(&wanted).expect("write wanted id");
    let got = rx_a.read_frame().expect("filtered frame");
    assert_eq!(
        (got.raw_id(), got.data()),
        (0x123, &[3u8][..]),
        "first frame seen on {a} must be the filtered id sent on {a}"
    );
    assert!(
        rx_a.read_frame().is_err(),
        "no further frame may pass the filter on {a}"
    );
}
