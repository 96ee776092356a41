//! `neat-rt can` end to end: encode by name matches the independent vectors,
//! decode reports typed faults, a candump log is decoded with E2E checks, and
//! bad input is refused with a message naming what is wrong.

use std::process::Command;

fn neat_rt(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_neat-rt"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("run neat-rt");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn can_encode_by_name_matches_reference_vectors() {
    // Vectors from can/tests/data/vectors.txt (independent Python reference).
    let (ok, out, err) = neat_rt(&[
        "can",
        "encode",
        "actuation",
        "steer=-0.25",
        "throttle=0.5",
        "RuntimeState=Engaged",
    ]);
    assert!(ok, "{err}");
    assert_eq!(out.trim(), "120#7B203CF688130000");
    let (ok, out, _) = neat_rt(&[
        "can",
        "encode",
        "NEAT_VehicleSpeed",
        "VSP_Speed=12.34",
        "yawrate=-0.1234",
        "--counter",
        "3",
    ]);
    assert!(ok);
    assert_eq!(out.trim(), "0B0#0003D2042EFB0000");
}

#[test]
fn can_decode_frames_and_faults() {
    let (ok, out, err) = neat_rt(&[
        "can",
        "decode",
        "120#7B203CF688130000",
        "120#7B203CF688130001",
        "0B0#0003D2042EFB00",
        "000000B0#0003D2042EFB0000",
        "7FF#00",
    ]);
    assert!(ok, "{err}");
    let l: Vec<&str> = out.lines().collect();
    assert!(
        l[0].contains("ACT_Steer=-0.25") && l[0].contains("ACT_RuntimeState=Engaged"),
        "{out}"
    );
    assert!(l[1].contains("CRC mismatch"), "{out}");
    assert!(l[2].contains("wrong DLC 7"), "{out}");
    assert!(l[3].contains("wrong format"), "{out}");
    assert!(l[4].contains("unknown CAN identifier 7FF"), "{out}");
}

#[test]
fn can_decode_log_runs_e2e() {
    let log = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/can/tests/data/candump_sample.log"
    );
    let (ok, out, err) = neat_rt(&["can", "decode", "--log", log, "--quiet"]);
    assert!(ok, "{err}");
    assert!(out.contains("NEAT_Actuation         Valid: ok 20"), "{out}");
    assert!(out.contains("NEAT_VehicleSpeed      Valid: ok 20"), "{out}");
}

#[test]
fn can_bad_input_is_named() {
    let (ok, _, err) = neat_rt(&["can", "encode", "actuation", "steer=1.5"]);
    assert!(
        !ok && err.contains("ACT_Steer") && err.contains("outside"),
        "{err}"
    );
    let (ok, _, err) = neat_rt(&["can", "encode", "actuation", "stear=0.1"]);
    assert!(!ok && err.contains("stear"), "{err}");
    let (ok, _, err) = neat_rt(&["can", "encode", "nosuchmsg"]);
    assert!(!ok && err.contains("nosuchmsg"), "{err}");
    let (ok, _, err) = neat_rt(&["can", "encode", "actuation", "--counter", "16"]);
    assert!(!ok && err.contains("--counter"), "{err}");
    let (ok, _, err) = neat_rt(&["can", "decode", "12#00"]);
    assert!(!ok && err.contains("12#00"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.log");
    std::fs::write(&p, "(1.000000) vcan0 0B0#00\n(2.000000) vcan0 0B0#0\n").unwrap();
    let (ok, _, err) = neat_rt(&["can", "decode", "--log", p.to_str().unwrap()]);
    assert!(!ok && err.contains("line 2"), "{err}");
}

/// `neat-rt can send` on vcan, seen by `neat-rt can monitor` with E2E checks.
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_can_cli_send_and_monitor() {
    let iface = std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".to_string());
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("mon.log");
    let mon = Command::new(env!("CARGO_BIN_EXE_neat-rt"))
        .args([
            "can",
            "monitor",
            "-i",
            &iface,
            "--duration-s",
            "3",
            "--record",
        ])
        .arg(&rec)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(800));
    let (ok, out, err) = neat_rt(&[
        "can",
        "send",
        "-i",
        &iface,
        "actuation",
        "steer=0.1",
        "throttle=0.2",
        "--count",
        "5",
        "--period-ms",
        "20",
    ]);
    assert!(ok, "{err}");
    assert_eq!(out.lines().count(), 5, "{out}");
    let out = mon.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let seen: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("ACT_Steer=0.1"))
        .collect();
    assert_eq!(seen.len(), 5, "{text}");
    assert!(
        seen[0].contains("E2E Initial") && seen[1..].iter().all(|l| l.contains("E2E Ok")),
        "{text}"
    );
    assert!(
        text.contains("NEAT_Actuation         Valid: ok 5"),
        "{text}"
    );
    let log = std::fs::read_to_string(&rec).unwrap();
    assert_eq!(
        log.lines().filter(|l| l.contains(" 120#")).count(),
        5,
        "{log}"
    );
}
