//! Proves the control-path API never touches the heap: a counting global
//! allocator counts allocations made by this thread while the hot-path calls
//! run (encode + E2E protect, E2E check + decode on good and bad frames,
//! timeouts, the virtual bus send/receive).

use neat_alloc_counter::counted;
use neat_can::e2e::{E2eConfig, Inbox};
use neat_can::*;

#[global_allocator]
static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;

#[test]
fn hot_path_does_not_allocate() {
    // Setup may allocate (the virtual bus, its filter list).
    let bus = VirtualBus::new(64);
    let (mut tx, mut rx) = bus.open(&[], true);
    let mut neat = Inbox::for_node(Node::Neat, E2eConfig::default(), 0);
    let mut plant = Inbox::for_node(Node::Vehicle, E2eConfig::default(), 0);
    let mut s_act = E2eSender::default();
    let mut s_sts = E2eSender::default();
    let mut s_vsp = E2eSender::default();
    let mut s_rtg = E2eSender::default();
    let mut s_dhb = E2eSender::default();

    // Sanity: the counter does see allocations.
    let (_, n) = counted(|| std::hint::black_box(vec![1u8; 16]));
    assert!(n >= 1);

    let (sum, n) = counted(|| {
        let mut ok = 0u32;
        for tick in 0..200u64 {
            let t = tick * 20_000;
            let act = Actuation {
                steer: -0.3,
                throttle: 0.4,
                brake: 0.0,
                state: RuntimeState::Engaged,
            };
            let sts = RuntimeStatus {
                fault_bits: 3,
                deadline_misses: 9,
                ..Default::default()
            };
            let frames = [
                s_act.protect(&act).unwrap(),
                s_sts.protect(&sts).unwrap(),
                s_vsp
                    .protect(&VehicleSpeed {
                        speed_mps: 4.0,
                        yaw_rate_radps: 0.01,
                    })
                    .unwrap(),
                s_rtg
                    .protect(&RouteTarget {
                        x_m: 1.0,
                        y_m: -20.0,
                    })
                    .unwrap(),
                s_dhb
                    .protect(&DriverHeartbeat {
                        engage_request: true,
                        ..Default::default()
                    })
                    .unwrap(),
            ];
            for f in &frames {
                tx.try_send(f).unwrap();
            }
            while let Some(ev) = rx.try_recv() {
                if let Ok(RxEvent::Frame(f)) = ev {
                    ok += u32::from(neat.on_frame(&f, t).is_ok());
                    ok += u32::from(plant.on_frame(&f, t).is_ok());
                    let _ = decode_any(&f);
                    let _ = SignalValues::decode(&f);
                }
            }
            // Every fault path, too.
            let mut bad = frames[2];
            bad.payload_mut()[5] ^= 4;
            let _ = neat.on_frame(&bad, t);
            bad = bad.with_len(3).expect("len <= 8");
            let _ = neat.on_frame(&bad, t);
            bad = bad.with_id(CanId::Extended(0x0B0));
            let _ = neat.on_frame(&bad, t);
            bad = bad.with_id(CanId::Standard(0x7FF));
            let _ = neat.on_frame(&bad, t);
            let _ = neat.on_frame(&frames[2], t); // repeat
            let _ = encode(
                &Actuation {
                    steer: 9.0,
                    ..Default::default()
                },
                0,
            );
            let _ = encode(
                &Actuation {
                    brake: f32::NAN,
                    ..Default::default()
                },
                0,
            );
            let _ = neat.on_error_frame(BusErrorFrame {
                class: 0x80,
                data: [0; 8],
            });
            let _ = neat.poll(t + 10_000_000);
        }
        ok
    });
    assert_eq!(n, 0, "hot path allocated {n} times");
    // 200 ticks x (3 frames NEAT reads + 2 the plant reads), minus the ticks
    // right after a forced timeout where frames count as Initial (still ok).
    assert_eq!(sum, 200 * 5);
}
