//! candump interop with can-utils: a log we write is converted by `log2asc`
//! without error and every frame shows up in its ASC output; the ASC
//! converted back by `asc2log` (which writes the `candump -l` format) is read
//! by us and equals what we wrote. Skips with a message only when the
//! can-utils binaries are not on PATH (tests/run-all.sh installs them).

use neat_can::candump::{read_log, read_log_file, write_log_file, LogRecord};
use neat_can::*;
use std::process::Command;

fn on_path(bin: &str) -> bool {
    std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).any(|d| d.join(bin).is_file()))
        .unwrap_or(false)
}

fn contract_log() -> Vec<LogRecord> {
    let mut s = E2eSender::default();
    let mut v = E2eSender::default();
    let mut recs = vec![];
    let mut t = 1_700_000_000_000_000u64;
    for i in 0..20u16 {
        t += 20_000;
        let a = Actuation {
            steer: f32::from(i) / 40.0 - 0.25,
            throttle: 0.3,
            brake: 0.0,
            state: RuntimeState::Engaged,
        };
        recs.push(LogRecord {
            t_us: t,
            iface: "vcan0".into(),
            event: RxEvent::Frame(s.protect(&a).unwrap()),
        });
        let sp = VehicleSpeed {
            speed_mps: f32::from(i) * 0.5,
            yaw_rate_radps: -0.01,
        };
        recs.push(LogRecord {
            t_us: t + 1,
            iface: "vcan0".into(),
            event: RxEvent::Frame(v.protect(&sp).unwrap()),
        });
    }
    // An extended frame and an error frame, both legal in a candump log.
    recs.push(LogRecord {
        t_us: t + 5,
        iface: "vcan0".into(),
        event: RxEvent::Frame(CanFrame::new(CanId::Extended(0x18FF_0001), &[1, 2]).unwrap()),
    });
    recs.push(LogRecord {
        t_us: t + 6,
        iface: "vcan0".into(),
        event: RxEvent::Error(BusErrorFrame {
            class: 0x4,
            data: [0, 4, 0, 0, 0, 0, 0, 0],
        }),
    });
    recs
}

#[test]
fn log2asc_reads_our_log_and_asc2log_output_reads_back() {
    if !on_path("log2asc") || !on_path("asc2log") {
        eprintln!("SKIPPED: can-utils log2asc/asc2log not on PATH (apt-get install can-utils)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("ours.log");
    let asc = dir.path().join("ours.asc");
    let back = dir.path().join("back.log");
    let recs = contract_log();
    write_log_file(&log, &recs).unwrap();

    let out = Command::new("log2asc")
        .arg("-I")
        .arg(&log)
        .arg("-O")
        .arg(&asc)
        .arg("vcan0")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "log2asc failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let asc_text = std::fs::read_to_string(&asc).unwrap();
    let data_lines: Vec<&str> = asc_text.lines().filter(|l| l.contains(" Rx ")).collect();
    let frames: Vec<&CanFrame> = recs
        .iter()
        .filter_map(|r| match &r.event {
            RxEvent::Frame(f) => Some(f),
            _ => None,
        })
        .collect();
    assert_eq!(
        data_lines.len(),
        frames.len(),
        "log2asc dropped frames:\n{asc_text}"
    );
    for (line, f) in data_lines.iter().zip(&frames) {
        let bytes: Vec<String> = f.payload().iter().map(|b| format!("{b:02X}")).collect();
        assert!(
            line.contains(&format!(" d {} {}", f.len(), bytes.join(" "))),
            "{line} vs {f}"
        );
    }
    assert!(
        asc_text.contains("ErrorFrame"),
        "error frame missing:\n{asc_text}"
    );

    let out = Command::new("asc2log")
        .arg("-I")
        .arg(&asc)
        .arg("-O")
        .arg(&back)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "asc2log failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read = read_log_file(&back).unwrap();
    let read_frames: Vec<CanFrame> = read
        .iter()
        .filter_map(|r| match r.event {
            RxEvent::Frame(f) => Some(f),
            _ => None,
        })
        .collect();
    let ours: Vec<CanFrame> = frames.into_iter().copied().collect();
    assert_eq!(read_frames, ours);
    // Relative timing survives to the microsecond.
    let dt_ours = recs[1].t_us - recs[0].t_us;
    assert_eq!(read[1].t_us - read[0].t_us, dt_ours);
}

/// A log in the format `candump -l` writes (as produced by can-utils'
/// asc2log, committed), read by us with E2E checks on its contract frames.
#[test]
fn committed_candump_log_reads_and_checks() {
    let text = include_str!("data/candump_sample.log");
    let recs = read_log(text.as_bytes()).unwrap();
    assert!(recs.len() >= 10);
    let mut plant = Inbox::for_node(Node::Vehicle, E2eConfig::default(), recs[0].t_us);
    let mut ok = 0;
    for r in &recs {
        if let RxEvent::Frame(f) = r.event {
            if plant.on_frame(&f, r.t_us).is_ok() {
                ok += 1;
            }
        }
    }
    assert_eq!(ok, 20, "all 20 actuation frames pass E2E");
}
