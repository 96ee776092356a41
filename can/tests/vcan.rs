//! Real SocketCAN tests on a vcan interface (run by tests/vm/run.sh in a
//! guest that has vcan; ignored elsewhere). Interface from NEAT_VCAN_IFACE
//! (default vcan0); the tests may take it down and up (root in the guest).

use neat_can::socketcan_bus::{self, SocketCanConfig};
use neat_can::*;
use std::process::Command;
use std::time::Duration;

fn iface() -> String {
    std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".to_string())
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

fn link(iface: &str, state: &str) {
    let st = Command::new("ip")
        .args(["link", "set", iface, state])
        .status()
        .expect("run ip");
    assert!(st.success(), "ip link set {iface} {state} failed");
}

async fn recv_within<R: CanRx>(rx: &mut R, ms: u64) -> Option<Result<RxEvent, CanError>> {
    tokio::time::timeout(Duration::from_millis(ms), rx.recv())
        .await
        .ok()
}

/// Frames of every message the vehicle sends, E2E-protected.
fn vehicle_frames(n: usize) -> Vec<CanFrame> {
    let (mut a, mut b, mut c) = (
        E2eSender::default(),
        E2eSender::default(),
        E2eSender::default(),
    );
    let mut out = vec![];
    for i in 0..n {
        out.push(
            a.protect(&VehicleSpeed {
                speed_mps: i as f32 * 0.1,
                yaw_rate_radps: 0.0,
            })
            .unwrap(),
        );
        out.push(
            b.protect(&RouteTarget {
                x_m: 0.5,
                y_m: -(i as f32),
            })
            .unwrap(),
        );
        out.push(
            c.protect(&DriverHeartbeat {
                engage_request: true,
                ..Default::default()
            })
            .unwrap(),
        );
    }
    out
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_round_trip_all_messages_through_socketcan() {
    rt().block_on(async {
        let ifc = iface();
        let inbox0 = Inbox::for_node(Node::Neat, E2eConfig::default(), 0);
        let cfg = SocketCanConfig::new(&ifc).with_filters_for(inbox0.specs());
        let (_, mut neat_rx) = socketcan_bus::open(&cfg).unwrap();
        let (mut veh_tx, _) = socketcan_bus::open(&SocketCanConfig::new(&ifc)).unwrap();
        let (_, mut veh_rx) = socketcan_bus::open(
            &SocketCanConfig::new(&ifc)
                .with_filters_for([&neat_can::spec::ACTUATION, &neat_can::spec::RUNTIME_STATUS]),
        )
        .unwrap();
        let (mut neat_tx, _) = socketcan_bus::open(&SocketCanConfig::new(&ifc)).unwrap();

        let sent = vehicle_frames(20);
        let start = tokio::time::Instant::now();
        let mut inbox = inbox0;
        for f in &sent {
            veh_tx.send(f).await.unwrap();
            let ev = recv_within(&mut neat_rx, 1000)
                .await
                .expect("frame within 1 s")
                .unwrap();
            assert_eq!(ev, RxEvent::Frame(*f));
            let now = start.elapsed().as_micros() as u64;
            inbox.on_frame(f, now).unwrap();
        }
        assert_eq!(
            inbox
                .receiver(&neat_can::spec::VEHICLE_SPEED)
                .unwrap()
                .counters()
                .ok,
            20
        );

        let mut s = E2eSender::default();
        let mut plant = Inbox::for_node(Node::Vehicle, E2eConfig::default(), 0);
        for i in 0..20 {
            let f = s
                .protect(&Actuation {
                    steer: 0.01 * i as f32,
                    throttle: 0.2,
                    brake: 0.0,
                    state: RuntimeState::Engaged,
                })
                .unwrap();
            neat_tx.try_send(&f).unwrap();
            let Some(Ok(RxEvent::Frame(g))) = recv_within(&mut veh_rx, 1000).await else {
                panic!("no actuation frame")
            };
            assert_eq!(g, f);
            let (m, _) = plant.on_frame(&g, i * 50_000).unwrap();
            assert!(
                matches!(m, AnyMessage::Actuation(a) if (a.steer - 0.01 * i as f32).abs() < 1e-4)
            );
        }
    });
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_kernel_filters_drop_foreign_ids() {
    rt().block_on(async {
        let ifc = iface();
        let inbox = Inbox::for_node(Node::Neat, E2eConfig::default(), 0);
        let (_, mut rx) =
            socketcan_bus::open(&SocketCanConfig::new(&ifc).with_filters_for(inbox.specs()))
                .unwrap();
        let (mut tx, _) = socketcan_bus::open(&SocketCanConfig::new(&ifc)).unwrap();
        let foreign = [
            CanFrame::new(CanId::Standard(0x123), &[1]).unwrap(),
            CanFrame::new(CanId::Standard(0x120), &[0; 8]).unwrap(), // actuation: NEAT's own
            CanFrame::new(CanId::Standard(0x4B0), &[2]).unwrap(),    // 0x0B0 | 0x400
            CanFrame::new(CanId::Extended(0x1000_00B0), &[3]).unwrap(),
        ];
        for f in &foreign {
            tx.send(f).await.unwrap();
        }
        let wanted = vehicle_frames(1)[0];
        tx.send(&wanted).await.unwrap();
        let ev = recv_within(&mut rx, 1000)
            .await
            .expect("wanted frame")
            .unwrap();
        assert_eq!(
            ev,
            RxEvent::Frame(wanted),
            "a foreign frame passed the kernel filter"
        );
        assert!(
            recv_within(&mut rx, 200).await.is_none(),
            "nothing else may arrive"
        );
        // The standard/extended mix-up of a contract ID passes on purpose and
        // is reported by the decoder.
        let mix = wanted.with_id(CanId::Extended(0x0B0));
        tx.send(&mix).await.unwrap();
        let Some(Ok(RxEvent::Frame(g))) = recv_within(&mut rx, 1000).await else {
            panic!("mix-up frame")
        };
        let mut inbox = inbox;
        assert!(matches!(
            inbox.on_frame(&g, 0),
            Err(CanError::IdFormatMismatch { .. })
        ));
    });
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_interface_down_up_recovery() {
    rt().block_on(async {
        let ifc = iface();
        let (mut tx, mut rx) = socketcan_bus::open(&SocketCanConfig::new(&ifc)).unwrap();
        let f = vehicle_frames(1)[0];
        tx.try_send(&f).unwrap();
        assert_eq!(
            recv_within(&mut rx, 1000).await.unwrap().unwrap(),
            RxEvent::Frame(f)
        );

        link(&ifc, "down");
        let r = recv_within(&mut rx, 2000).await;
        let sent_down = tx.try_send(&f);
        link(&ifc, "up");
        assert_eq!(
            r,
            Some(Err(CanError::InterfaceDown)),
            "down must be surfaced promptly"
        );
        assert_eq!(sent_down, Err(CanError::InterfaceDown));

        // Both halves reconnect with back-off; the control tick keeps trying.
        let g = vehicle_frames(2)[3];
        let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
        let got = loop {
            let _ = tx.try_send(&g);
            if let Some(Ok(RxEvent::Frame(x))) = recv_within(&mut rx, 100).await {
                if x == g {
                    break true;
                }
            }
            if tokio::time::Instant::now() > deadline {
                break false;
            }
        };
        assert!(got, "no traffic after the interface came back up");
        assert!(rx.reconnects() >= 1 && tx.reconnects() >= 1);
        assert!(rx.down_events() == 1 && tx.down_events() == 1);
    });
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_candump_reads_us_and_we_read_candump() {
    rt().block_on(async {
        let ifc = iface();
        // candump -L prints the candump -l log format to stdout.
        let mut dump = tokio::process::Command::new("candump")
            .args(["-L", &ifc])
            .stdout(std::process::Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .expect("candump from can-utils");
        tokio::time::sleep(Duration::from_millis(300)).await;
        let (mut tx, _) = socketcan_bus::open(&SocketCanConfig::new(&ifc)).unwrap();
        let sent = vehicle_frames(5);
        for f in &sent {
            tx.send(f).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        dump.start_kill().unwrap();
        let out = dump.wait_with_output().await.unwrap();
        let recs = neat_can::candump::read_log(&out.stdout[..]).unwrap();
        let got: Vec<CanFrame> = recs
            .iter()
            .filter_map(|r| match r.event {
                RxEvent::Frame(f) => Some(f),
                _ => None,
            })
            .collect();
        assert_eq!(got, sent);
    });
}
