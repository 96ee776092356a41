//! Control-path costs: encode + E2E protect of an actuation frame, and E2E
//! check + decode of a vehicle speed frame (`cargo bench -p neat-can`).

use criterion::{criterion_group, criterion_main, Criterion};
use neat_can::e2e::{E2eConfig, Inbox};
use neat_can::*;
use std::hint::black_box;

fn encode_protect(c: &mut Criterion) {
    let mut s = E2eSender::default();
    let a = Actuation {
        steer: -0.31,
        throttle: 0.42,
        brake: 0.0,
        state: RuntimeState::Engaged,
    };
    c.bench_function("actuation encode+e2e", |b| {
        b.iter(|| s.protect(black_box(&a)).unwrap())
    });
    let mut s = E2eSender::default();
    let st = RuntimeStatus {
        fault_bits: 5,
        deadline_misses: 2,
        perception_age_ms: 80,
        perception_latency_ms: 70,
        ..Default::default()
    };
    c.bench_function("status encode+e2e", |b| {
        b.iter(|| s.protect(black_box(&st)).unwrap())
    });
}

fn check_decode(c: &mut Criterion) {
    let mut s = E2eSender::default();
    let frames: Vec<CanFrame> = (0..16)
        .map(|i| {
            s.protect(&VehicleSpeed {
                speed_mps: i as f32,
                yaw_rate_radps: 0.02,
            })
            .unwrap()
        })
        .collect();
    let mut inbox = Inbox::for_node(Node::Neat, E2eConfig::default(), 0);
    let mut i = 0usize;
    let mut t = 0u64;
    c.bench_function("speed e2e check+decode (inbox)", |b| {
        b.iter(|| {
            t += 20_000;
            let r = inbox.on_frame(black_box(&frames[i & 15]), t);
            i += 1;
            r.unwrap()
        })
    });
    let f = frames[3];
    c.bench_function("decode_any (no counter)", |b| {
        b.iter(|| decode_any(black_box(&f)).unwrap())
    });
}

criterion_group!(benches, encode_protect, check_decode);
criterion_main!(benches);
