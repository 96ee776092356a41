//! Counting global allocator: 1e5 control steps (including refused inputs,
//! saturated inputs, freeze toggles and resets) must not allocate.
//!
//! Only allocations made on the measuring thread while counting is on are
//! counted, so the test harness's own threads cannot disturb the result.

use neat_alloc_counter::counted;
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_control::{ControllerConfig, Waypoints};

#[global_allocator]
static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;

#[test]
fn counter_sees_allocations() {
    // The instrument works: a Vec allocation is counted.
    let (v, n) = counted(|| vec![1u8; 64]);
    assert_eq!(v.len(), 64);
    assert!(n >= 1);
}

#[test]
fn one_hundred_thousand_steps_allocate_nothing() {
    let cfg = ControllerConfig::default();
    let opts = ControllerOptions::anti_windup_at_law_clips(&cfg);
    let mut plain = NeatController::new(&cfg, ControllerOptions::default());
    let mut clamped = NeatController::new(&cfg, opts);
    // Inputs prepared before counting (heapless, as inference produces them).
    let mut sets: Vec<(Waypoints, f32, [f32; 2], bool)> = Vec::new();
    for k in 0..1000u32 {
        let t = k as f32 * 0.013;
        let mut w = Waypoints::new();
        for i in 1..=4 {
            let i = i as f32;
            w.push([t.sin() * i * 0.3, -i * (1.0 + t.cos())]).unwrap();
        }
        if k % 97 == 0 {
            w[1][0] = f32::NAN; // refused input path
        }
        if k % 89 == 0 {
            w[3][1] = -1e9; // saturating input path
        }
        sets.push((
            w,
            (t * 3.0).sin().abs() * 6.0,
            [t.cos() * 8.0, -12.0],
            k % 13 == 0,
        ));
    }
    let ((ok, refused, checksum), allocs) = counted(|| {
        let (mut ok, mut refused, mut checksum) = (0u32, 0u32, 0i64);
        for k in 0..100_000usize {
            let (w, speed, target, red) = &sets[k % sets.len()];
            let inp = ControlInput {
                waypoints_m: w,
                speed_mps: *speed,
                target_m: *target,
                red_light: *red,
            };
            if k % 5000 == 0 {
                plain.set_integrators_frozen(k % 10000 == 0);
            }
            if k % 25_000 == 0 {
                clamped.reset();
            }
            for c in [&mut plain, &mut clamped] {
                match c.step(&inp) {
                    Ok(o) => {
                        ok += 1;
                        checksum += o.raw.steer.to_bits() as i64 + o.raw.throttle.to_bits() as i64;
                    }
                    Err(e) => {
                        refused += 1;
                        // The error value itself is plain data.
                        checksum +=
                            matches!(e, neat_control::ControlError::NonFinite { .. }) as i64;
                    }
                }
            }
        }
        (ok, refused, checksum)
    });
    assert_eq!(allocs, 0, "control steps allocated {allocs} times");
    assert!(refused > 0 && ok > 190_000, "ok {ok}, refused {refused}");
    assert_ne!(checksum, 0);
}
