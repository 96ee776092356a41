//! The plant node on real SocketCAN (vcan), observed and commanded by a plain
//! socketcan peer. Run by `tests/vm/run.sh` (needs vcan).

use neat_can::spec::{ACTUATION, DRIVER_HEARTBEAT, ROUTE_TARGET, VEHICLE_SPEED};
use neat_can::{
    decode, CanFrame, CanId, DriverHeartbeat, E2eSender, RouteTarget, RuntimeState, VehicleSpeed,
};
use neat_plant::can::{run, NodeConfig, NodeControls, VehicleNode};
use neat_plant::{Plant, PlantConfig, Route, VehicleParams};
use socketcan::{EmbeddedFrame, Socket};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

fn iface() -> String {
    std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".to_string())
}

fn to_neat(f: &socketcan::CanFrame) -> Option<CanFrame> {
    let id = match f.id() {
        socketcan::Id::Standard(s) => CanId::standard(s.as_raw() as u32).ok()?,
        socketcan::Id::Extended(e) => CanId::extended(e.as_raw()).ok()?,
    };
    CanFrame::new(id, f.data()).ok()
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_plant_publishes_at_dbc_rates_and_follows_actuation() {
    let name = iface();
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        Route::straight(300.0).unwrap(),
        None,
    )
    .unwrap();
    let start = Instant::now();
    let now_us = move || start.elapsed().as_micros() as u64;
    let mut node = VehicleNode::new(plant, NodeConfig::default(), now_us());
    let controls = NodeControls::default();
    controls.engage_request.store(true, Ordering::Relaxed);

    // The peer: a raw socket that commands full throttle every 50 ms and
    // records what the plant publishes.
    let peer_name = name.clone();
    let peer = std::thread::spawn(move || {
        let sock = socketcan::CanSocket::open(&peer_name).expect("open peer socket");
        sock.set_read_timeout(Duration::from_millis(5)).unwrap();
        let mut tx = E2eSender::starting_at(0);
        let cmd = neat_can::Actuation {
            steer: 0.0,
            throttle: 1.0,
            brake: 0.0,
            state: RuntimeState::Engaged,
        };
        let t0 = Instant::now();
        let mut next_cmd = t0;
        let mut got = Vec::new();
        while t0.elapsed() < Duration::from_millis(2000) {
            if Instant::now() >= next_cmd {
                let f = tx.protect(&cmd).unwrap();
                let sf = socketcan::CanFrame::new(
                    socketcan::StandardId::new(f.id().raw() as u16).unwrap(),
                    f.payload(),
                )
                .unwrap();
                sock.write_frame(&sf).expect("write actuation");
                next_cmd += Duration::from_millis(50);
            }
            if let Ok(f) = sock.read_frame() {
                if let Some(f) = to_neat(&f) {
                    got.push((t0.elapsed(), f));
                }
            }
        }
        got
    });

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let cfg =
            neat_can::socketcan_bus::SocketCanConfig::new(&name).with_filters_for([&ACTUATION]);
        let (mut tx, mut rx) = neat_can::socketcan_bus::open(&cfg).expect("open plant socket");
        let stop = tokio::time::sleep(Duration::from_millis(2100));
        run(
            &mut node,
            &controls,
            &mut tx,
            &mut rx,
            Duration::from_millis(2),
            now_us,
            stop,
            |_| {},
        )
        .await;
    });
    let got = peer.join().unwrap();

    // Skip the first 200 ms (start-up), count over the next 1.6 s.
    let window = |id: u16| {
        got.iter()
            .filter(|(t, f)| {
                f.id().raw() == id as u32
                    && *t >= Duration::from_millis(200)
                    && *t < Duration::from_millis(1800)
            })
            .count()
    };
    let (sp, hb, rtg) = (
        window(VEHICLE_SPEED.id),
        window(DRIVER_HEARTBEAT.id),
        window(ROUTE_TARGET.id),
    );
    // 1.6 s at 20 ms = 80 frames, at 100 ms = 16; allow scheduling jitter.
    assert!((72..=88).contains(&sp), "speed frames {sp}");
    assert!((72..=88).contains(&hb), "heartbeat frames {hb}");
    assert!((14..=18).contains(&rtg), "route target frames {rtg}");
    for (_, f) in &got {
        match f.id().raw() {
            x if x == VEHICLE_SPEED.id as u32 => {
                decode::<VehicleSpeed>(f).expect("valid speed frame");
            }
            x if x == DRIVER_HEARTBEAT.id as u32 => {
                assert!(
                    decode::<DriverHeartbeat>(f)
                        .expect("valid heartbeat")
                        .0
                        .engage_request
                );
            }
            x if x == ROUTE_TARGET.id as u32 => {
                let (t, _) = decode::<RouteTarget>(f).expect("valid route target");
                assert!(t.x_m.abs() < 0.05 && (t.y_m + 8.0).abs() < 0.05, "{t:?}");
            }
            _ => {}
        }
    }
    // The plant followed the commands: it accelerated (reported on the bus too).
    let last_speed = got
        .iter()
        .rev()
        .find(|(_, f)| f.id().raw() == VEHICLE_SPEED.id as u32)
        .map(|(_, f)| decode::<VehicleSpeed>(f).unwrap().0.speed_mps)
        .unwrap();
    assert!(node.stats().actuation_ok >= 30, "{:?}", node.stats());
    assert!(last_speed > 2.0, "speed on the bus {last_speed}");
    assert!(node.plant().tracking().progress_m > 1.5);
}
