//! CRC and frame test vectors computed by an independent method
//! (`tests/data/gen_vectors.py`, a bitwise CRC and hand bit-packing in
//! Python) and committed as `tests/data/vectors.txt`.

use neat_can::crc::crc8_sae_j1850;
use neat_can::*;

fn hex(s: &str) -> Vec<u8> {
    if s == "-" {
        return vec![];
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn f(s: &str) -> f32 {
    s.parse().unwrap()
}

#[test]
fn committed_vectors_match() {
    let text = include_str!("data/vectors.txt");
    let (mut crcs, mut frames) = (0, 0);
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w[0] {
            "crc8" => {
                assert_eq!(
                    crc8_sae_j1850(&hex(w[1])),
                    u8::from_str_radix(w[2], 16).unwrap(),
                    "{line}"
                );
                crcs += 1;
            }
            "frame" => {
                let c: u8 = w[2].parse().unwrap();
                let v = &w[3..w.len() - 1];
                let got = match w[1] {
                    "Actuation" => encode(
                        &Actuation {
                            state: RuntimeState::from_raw(v[0].parse().unwrap()).unwrap(),
                            steer: f(v[1]),
                            throttle: f(v[2]),
                            brake: f(v[3]),
                        },
                        c,
                    ),
                    "RuntimeStatus" => encode(
                        &RuntimeStatus {
                            state: RuntimeState::from_raw(v[0].parse().unwrap()).unwrap(),
                            fault_bits: v[1].parse().unwrap(),
                            deadline_misses: v[2].parse().unwrap(),
                            perception_age_ms: v[3].parse().unwrap(),
                            perception_latency_ms: v[4].parse().unwrap(),
                            log_degraded: v[5] == "1",
                        },
                        c,
                    ),
                    "VehicleSpeed" => encode(
                        &VehicleSpeed {
                            speed_mps: f(v[0]),
                            yaw_rate_radps: f(v[1]),
                        },
                        c,
                    ),
                    "RouteTarget" => encode(
                        &RouteTarget {
                            x_m: f(v[0]),
                            y_m: f(v[1]),
                        },
                        c,
                    ),
                    "DriverHeartbeat" => encode(
                        &DriverHeartbeat {
                            engage_request: v[0] == "1",
                            brake_pedal_override: v[1] == "1",
                            steering_override: v[2] == "1",
                            accelerator_override: v[3] == "1",
                        },
                        c,
                    ),
                    other => panic!("unknown message {other}"),
                }
                .unwrap();
                assert_eq!(got.to_string(), w[w.len() - 1], "{line}");
                // And the vector decodes back, CRC and all.
                let (id, data) = w[w.len() - 1].split_once('#').unwrap();
                let frame = CanFrame::new(
                    CanId::Standard(u16::from_str_radix(id, 16).unwrap()),
                    &hex(data),
                )
                .unwrap();
                assert_eq!(decode_any(&frame).unwrap().1, c);
                frames += 1;
            }
            _ => panic!("bad vector line {line}"),
        }
    }
    assert_eq!((crcs, frames), (11, 7));
}
