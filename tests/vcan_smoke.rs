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

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_plant_cli_publishes_and_reports() {
    let name = iface();
    let rx = open(&name);
    rx.set_read_timeout(Duration::from_millis(100)).unwrap();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_neat-rt"))
        .args(["plant", "--iface", &name, "--duration-s", "4", "--engage"])
        .args(["--route", "straight:50,left:20:90", "--report-s", "0"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start neat-rt plant");
    // Start-up under emulation takes a while: count for 1 s from the first
    // frame seen.
    let first = std::time::Instant::now();
    let mut t0 = None;
    let (mut speed, mut heartbeat, mut target) = (0, 0, 0);
    while first.elapsed() < Duration::from_secs(3) {
        if t0.is_some_and(|t: std::time::Instant| t.elapsed() >= Duration::from_secs(1)) {
            break;
        }
        if let Ok(f) = rx.read_frame() {
            t0.get_or_insert_with(std::time::Instant::now);
            match f.raw_id() {
                0x0B0 => speed += 1,
                0x0A0 => heartbeat += 1,
                0x200 => target += 1,
                _ => {}
            }
        }
    }
    let out = child.wait_with_output().expect("neat-rt plant");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "neat-rt plant failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // 1 s of traffic: 20 ms messages 50, 100 ms ones 10. Slack: reads can
    // lag behind the bus in an emulated guest, so a little backlog counts too.
    assert!(
        (40..=60).contains(&speed) && (40..=60).contains(&heartbeat) && (8..=13).contains(&target),
        "frames in 1 s: speed {speed}, heartbeat {heartbeat}, route target {target}"
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON summary");
    assert!(summary["tx_frames"].as_u64().unwrap() >= 150, "{summary}");
    // No runtime on the bus: the plant holds itself with the fallback brake.
    assert_eq!(summary["speed_mps"].as_f64(), Some(0.0), "{summary}");
}
