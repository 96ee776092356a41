//! Writes the bit-exactness vector file checked by `tests/bit_exact.rs`:
//!
//! ```text
//! cargo run -p neat-control --example gen_control_vectors -- control/tests/data/control_vectors.jsonl
//! ```
//!
//! One JSON object per line: the step's inputs (official conventions), the
//! controller variant (`official` or `anti_windup` at the law clips), whether
//! the integrators are frozen, and the expected raw Q16 integers and flags.
//! Each variant runs its lines in order through one controller state.
//! Regenerate only when the arithmetic is changed on purpose, and say so in
//! the commit.

use neat_control::ControllerConfig;
use neat_control::{ControlInput, ControlOutput, ControllerOptions, NeatController};
use serde_json::json;

/// Deterministic generator (SplitMix64), so the file is reproducible.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        let u = (self.next() >> 40) as f32 / (1u64 << 24) as f32;
        lo + (hi - lo) * u
    }
}

struct Step {
    waypoints: Vec<[f32; 2]>,
    speed: f32,
    target: [f32; 2],
    red: bool,
    frozen: bool,
}

fn steps(rng: &mut Rng, n: usize) -> Vec<Step> {
    let mut out = Vec::new();
    // Hand-picked edge cases first: axes, standstill, lateral-left branch
    // cut, out-of-range values, red light, few and many waypoints.
    type Edge = (Vec<[f32; 2]>, f32, [f32; 2], bool);
    let edge: Vec<Edge> = vec![
        (
            vec![[0.0, -1.0], [0.0, -2.0], [0.0, -3.0], [0.0, -4.0]],
            1.0,
            [0.0, -20.0],
            false,
        ),
        (vec![[0.0, 0.0]; 4], 0.0, [0.0, -20.0], false),
        (
            vec![[-1.0, 0.0], [-2.0, 0.0], [-3.0, 0.0], [-4.0, 0.0]],
            0.5,
            [-5.0, 0.0],
            false,
        ),
        (
            vec![[0.0, -1.0], [0.0, -2.0], [0.0, -3.0], [0.0, -1e6]],
            1e9,
            [1e7, -5.0],
            false,
        ),
        (
            vec![[0.1, -1.0], [0.2, -2.1], [0.4, -3.2], [0.7, -4.4]],
            2.0,
            [1.0, -15.0],
            true,
        ),
        (vec![[0.3, -0.9], [0.5, -2.2]], 1.2, [2.0, -9.0], false),
        (
            (1..=8)
                .map(|i| [0.05 * i as f32, -0.9 * i as f32])
                .collect(),
            3.0,
            [-4.0, -30.0],
            false,
        ),
    ];
    for (waypoints, speed, target, red) in edge {
        out.push(Step {
            waypoints,
            speed,
            target,
            red,
            frozen: false,
        });
    }
    for k in 0..n {
        let count = if k % 10 == 9 {
            2 + (rng.next() % 7) as usize
        } else {
            4
        };
        let mut p = [rng.uniform(-2.0, 2.0), rng.uniform(-3.0, 1.0)];
        let mut waypoints = vec![p];
        for _ in 1..count {
            let len = rng.uniform(0.0, 3.5);
            let h = rng.uniform(-1.2, 1.2);
            p = [p[0] + len * h.sin(), p[1] - len * h.cos()];
            waypoints.push(p);
        }
        out.push(Step {
            waypoints,
            speed: rng.uniform(0.0, 8.0),
            target: [rng.uniform(-40.0, 40.0), rng.uniform(-60.0, 20.0)],
            red: rng.next().is_multiple_of(10),
            frozen: (120..160).contains(&k),
        });
    }
    out
}

fn expected(o: &ControlOutput) -> serde_json::Value {
    let r = &o.raw;
    json!({
        "steer": r.steer.to_bits(),
        "throttle": r.throttle.to_bits(),
        "brake": r.brake.to_bits(),
        "desired_speed": r.desired_speed.to_bits(),
        "angle": r.angle.to_bits(),
        "angle_last": r.angle_last.to_bits(),
        "angle_target": r.angle_target.to_bits(),
        "angle_final": r.angle_final.to_bits(),
        "delta": r.delta.to_bits(),
        "aim": [r.aim[0].to_bits(), r.aim[1].to_bits()],
        "flags": o.flags.bits(),
    })
}

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "control/tests/data/control_vectors.jsonl".into());
    let cfg = ControllerConfig::default();
    let mut text = String::new();
    let mut rng = Rng(0x4E45_4154);
    for variant in ["official", "anti_windup"] {
        let opts = match variant {
            "official" => ControllerOptions::default(),
            _ => ControllerOptions::anti_windup_at_law_clips(&cfg),
        };
        let mut c = NeatController::try_new(&cfg, opts).expect("default config is valid");
        for s in steps(&mut rng, 300) {
            c.set_integrators_frozen(s.frozen);
            let o = c
                .step(&ControlInput {
                    waypoints_m: &s.waypoints,
                    speed_mps: s.speed,
                    target_m: s.target,
                    red_light: s.red,
                })
                .expect("generated inputs are finite");
            let line = json!({
                "variant": variant,
                "frozen": s.frozen,
                "waypoints": s.waypoints,
                "speed": s.speed,
                "target": s.target,
                "red_light": s.red,
                "expect": expected(&o),
            });
            text.push_str(&line.to_string());
            text.push('\n');
        }
    }
    if let Some(dir) = std::path::Path::new(&path).parent() {
        std::fs::create_dir_all(dir).expect("create output folder");
    }
    std::fs::write(&path, text.as_bytes()).expect("write vector file");
    eprintln!("wrote {} lines to {path}", text.lines().count());
}
