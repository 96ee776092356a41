//! Bit-exactness: replays the committed vector file (inputs and expected raw
//! Q16 integers, written by `examples/gen_control_vectors.rs`; the command is
//! in that file) and requires every raw value and flag to match exactly.

use neat_control::ControllerConfig;
use neat_control::{ControlInput, ControllerOptions, NeatController};
use serde::Deserialize;

const VECTORS: &str = include_str!("data/control_vectors.jsonl");

#[derive(Deserialize)]
struct Expect {
    steer: i32,
    throttle: i32,
    brake: i32,
    desired_speed: i32,
    angle: i32,
    angle_last: i32,
    angle_target: i32,
    angle_final: i32,
    delta: i32,
    aim: [i32; 2],
    flags: u16,
}

#[derive(Deserialize)]
struct Line {
    variant: String,
    frozen: bool,
    waypoints: Vec<[f32; 2]>,
    speed: f32,
    target: [f32; 2],
    red_light: bool,
    expect: Expect,
}

#[test]
fn committed_vectors_replay_bit_exactly() {
    let cfg = ControllerConfig::default();
    let mut official = NeatController::try_new(&cfg, ControllerOptions::default()).unwrap();
    let mut windup =
        NeatController::try_new(&cfg, ControllerOptions::anti_windup_at_law_clips(&cfg)).unwrap();
    let mut counts = [0usize; 2];
    let (mut braking, mut red, mut flagged, mut held) = (0, 0, 0, 0);
    for (no, text) in VECTORS.lines().enumerate() {
        let l: Line = serde_json::from_str(text).unwrap_or_else(|e| panic!("line {}: {e}", no + 1));
        let c = match l.variant.as_str() {
            "official" => {
                counts[0] += 1;
                &mut official
            }
            "anti_windup" => {
                counts[1] += 1;
                &mut windup
            }
            v => panic!("line {}: unknown variant {v}", no + 1),
        };
        c.set_integrators_frozen(l.frozen);
        let o = c
            .step(&ControlInput {
                waypoints_m: &l.waypoints,
                speed_mps: l.speed,
                target_m: l.target,
                red_light: l.red_light,
            })
            .unwrap();
        let r = &o.raw;
        let got = [
            r.steer.to_bits(),
            r.throttle.to_bits(),
            r.brake.to_bits(),
            r.desired_speed.to_bits(),
            r.angle.to_bits(),
            r.angle_last.to_bits(),
            r.angle_target.to_bits(),
            r.angle_final.to_bits(),
            r.delta.to_bits(),
            r.aim[0].to_bits(),
            r.aim[1].to_bits(),
        ];
        let e = &l.expect;
        let want = [
            e.steer,
            e.throttle,
            e.brake,
            e.desired_speed,
            e.angle,
            e.angle_last,
            e.angle_target,
            e.angle_final,
            e.delta,
            e.aim[0],
            e.aim[1],
        ];
        assert_eq!(got, want, "line {}: raw values", no + 1);
        assert_eq!(o.flags.bits(), e.flags, "line {}: flags", no + 1);
        braking += (e.brake != 0) as usize;
        red += l.red_light as usize;
        flagged += (e.flags & 0b111 != 0) as usize;
        held += l.frozen as usize;
    }
    // The file exercises what it claims to.
    assert!(counts[0] >= 300 && counts[1] >= 300, "{counts:?}");
    assert!(braking > 10 && red > 10 && flagged > 0 && held > 0);
}
