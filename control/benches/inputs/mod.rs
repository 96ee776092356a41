//! The control-step benches' inputs: one set for the timed bench and the
//! instruction count, so both figures describe the same work.

use neat_control::Waypoints;

/// Realistic inputs: curving 4-waypoint plans, varied speed and targets.
pub fn inputs(count: usize) -> Vec<(Waypoints, f32, [f32; 2], bool)> {
    (0..count)
        .map(|k| {
            let t = k as f32 * 0.37;
            let mut w = Waypoints::new();
            for i in 1..=4 {
                let i = i as f32;
                let _ = w.push([t.sin() * 0.4 * i * i, -(1.5 + t.cos()) * i]);
            }
            let speed = (t * 0.7).sin().abs() * 7.0;
            (
                w,
                speed,
                [t.cos() * 10.0, -8.0 - 20.0 * (t * 0.3).sin().abs()],
                k % 17 == 0,
            )
        })
        .collect()
}
