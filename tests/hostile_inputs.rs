//! Hostile and careless input against `neat-rt`, table-driven: each row is an
//! input class, a subcommand with its arguments and crafted files, and what it
//! must end in. Every row must be refused: a nonzero exit (exactly 2 for a
//! command-line usage error), stderr naming what is wrong, no panic message,
//! no panic exit status (101) and no death by a signal (an abort, a stack
//! overflow, the OOM killer). No row needs a model or a bus: the input is
//! refused before either is touched (an interface named in a row does not
//! exist, so a row that got past its check would fail on the bus and name
//! the wrong thing).

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

/// Longest a row may take before it counts as hung.
const ROW_TIMEOUT: Duration = Duration::from_secs(60);

/// How a row must end.
#[derive(Debug, Clone, Copy)]
enum Expect {
    /// Refused (nonzero exit), stderr contains this.
    Refused(&'static str),
    /// A command-line usage error (clap, exit 2), stderr contains this.
    Usage(&'static str),
}

/// One hostile input.
struct Row {
    class: &'static str,
    /// Arguments; `{d}` is replaced by the row's own directory (also the
    /// working directory), where `files` are written first.
    args: Vec<&'static str>,
    files: Vec<(&'static str, Vec<u8>)>,
    expect: Expect,
}

fn row(
    class: &'static str,
    args: &[&'static str],
    files: &[(&'static str, &[u8])],
    expect: Expect,
) -> Row {
    Row {
        class,
        args: args.to_vec(),
        files: files.iter().map(|(n, c)| (*n, c.to_vec())).collect(),
        expect,
    }
}

use Expect::{Refused, Usage};

/// A valid control step, to put a bad one after it.
const STEP: &str =
    r#"{"waypoints": [[0.0, -1.0], [0.0, -2.0]], "speed": 1.0, "target": [0.0, -20.0]}"#;

fn step_with(field: &str) -> Vec<u8> {
    format!("{STEP}\n{{\"waypoints\": [[0.0, -1.0], [0.0, -2.0]], {field}}}\n").into_bytes()
}

/// The CLI panic class: values that once reached a slice, a `Duration`, a
/// timer or an allocation unchecked.
fn cli_panics() -> Vec<Row> {
    vec![
        row(
            "frame text off a char boundary",
            &["can", "decode", "120#0\u{e9}0"],
            &[],
            Refused("not hex"),
        ),
        row(
            "frame text, 3-byte char",
            &["can", "decode", "120#0\u{20ac}"],
            &[],
            Refused("not hex"),
        ),
        row(
            "frame id with a sign",
            &["can", "decode", "+12#00"],
            &[],
            Refused("ID is not hex"),
        ),
        row(
            "frame with 9 bytes",
            &["can", "decode", "120#001122334455667788"],
            &[],
            Refused("0..8 bytes"),
        ),
        row(
            "monitor duration huge",
            &[
                "can",
                "monitor",
                "-i",
                "nonexistent0",
                "--duration-s",
                "1e30",
            ],
            &[],
            Refused("MAX_DURATION_S"),
        ),
        row(
            "monitor duration negative",
            &["can", "monitor", "-i", "nonexistent0", "--duration-s=-1"],
            &[],
            Refused("--duration-s"),
        ),
        row(
            "monitor duration NaN",
            &[
                "can",
                "monitor",
                "-i",
                "nonexistent0",
                "--duration-s",
                "NaN",
            ],
            &[],
            Refused("--duration-s"),
        ),
        row(
            "send period zero",
            &[
                "can",
                "send",
                "-i",
                "nonexistent0",
                "actuation",
                "--period-ms",
                "0",
            ],
            &[],
            Refused("MAX_PERIOD_MS"),
        ),
        row(
            "send period u64::MAX",
            &[
                "can",
                "send",
                "-i",
                "nonexistent0",
                "actuation",
                "--period-ms",
                "18446744073709551615",
            ],
            &[],
            Refused("MAX_PERIOD_MS"),
        ),
        row(
            "send zero frames",
            &[
                "can",
                "send",
                "-i",
                "nonexistent0",
                "actuation",
                "--count",
                "0",
            ],
            &[],
            Refused("--count"),
        ),
        row(
            "send counter beyond 4 bits",
            &[
                "can",
                "send",
                "-i",
                "nonexistent0",
                "actuation",
                "--counter",
                "16",
            ],
            &[],
            Refused("--counter"),
        ),
        row(
            "send counter beyond u8",
            &[
                "can",
                "send",
                "-i",
                "nonexistent0",
                "actuation",
                "--counter",
                "300",
            ],
            &[],
            Usage("--counter"),
        ),
        row(
            "send count negative",
            &[
                "can",
                "send",
                "-i",
                "nonexistent0",
                "actuation",
                "--count=-1",
            ],
            &[],
            Usage("--count"),
        ),
        row(
            "plant duration huge",
            &["plant", "--iface", "nonexistent0", "--duration-s", "1e30"],
            &[],
            Refused("MAX_DURATION_S"),
        ),
        row(
            "plant duration infinite",
            &["plant", "--iface", "nonexistent0", "--duration-s", "inf"],
            &[],
            Refused("--duration-s"),
        ),
        row(
            "plant report period negative",
            &["plant", "--iface", "nonexistent0", "--report-s=-1"],
            &[],
            Refused("--report-s"),
        ),
        row(
            "plant report period huge",
            &["plant", "--iface", "nonexistent0", "--report-s", "1e300"],
            &[],
            Refused("MAX_DURATION_S"),
        ),
        row(
            "plant straight of 1e300 m",
            &[
                "plant",
                "--iface",
                "nonexistent0",
                "--route",
                "straight:1e300",
            ],
            &[],
            Refused("MAX_ROUTE_LENGTH_M"),
        ),
        row(
            "plant arc of radius 1e300 m",
            &[
                "plant",
                "--iface",
                "nonexistent0",
                "--route",
                "left:1e300:90",
            ],
            &[],
            Refused("MAX_ROUTE_LENGTH_M"),
        ),
        row(
            "plant arc of 1e12 degrees",
            &[
                "plant",
                "--iface",
                "nonexistent0",
                "--route",
                "right:10:1e12",
            ],
            &[],
            Refused("MAX_ROUTE_LENGTH_M"),
        ),
        row(
            "plant route spec garbage",
            &[
                "plant",
                "--iface",
                "nonexistent0",
                "--route",
                "straight:10,\u{e9}:1",
            ],
            &[],
            Refused("spec element 1"),
        ),
        row(
            "plant route spec empty",
            &["plant", "--iface", "nonexistent0", "--route", ""],
            &[],
            Refused("route"),
        ),
        row(
            "plant light stop line beyond the route",
            &["plant", "--iface", "nonexistent0", "--light", "1e308@red:1"],
            &[],
            Refused("beyond the route"),
        ),
        row(
            "plant light duration overflows",
            &[
                "plant",
                "--iface",
                "nonexistent0",
                "--light",
                "10@red:1e400",
            ],
            &[],
            Refused("duration inf"),
        ),
        row(
            "plant light no phase",
            &["plant", "--iface", "nonexistent0", "--light", "10@"],
            &[],
            Refused("phase"),
        ),
        row(
            "infer frame range overflows",
            &[
                "infer",
                "--model",
                "{d}/none",
                "--dataset",
                "{d}",
                "--frames",
                "0..=18446744073709551615",
            ],
            &[],
            Refused("--frames"),
        ),
        row(
            "infer frame range reversed",
            &[
                "infer",
                "--model",
                "{d}/none",
                "--dataset",
                "{d}",
                "--frames",
                "9..2",
            ],
            &[],
            Refused("empty range"),
        ),
        row(
            "infer threads negative",
            &["infer", "--model", "m", "--threads=-1"],
            &[],
            Usage("--threads"),
        ),
        row(
            "bench load seconds huge",
            &["bench", "--model", "{d}/none", "--load-seconds", "1e30"],
            &[],
            Refused("MAX_DURATION_S"),
        ),
        row(
            "bench frames huge",
            &[
                "bench",
                "--model",
                "{d}/none",
                "--frames",
                "18446744073709551615",
            ],
            &[],
            Refused("--frames"),
        ),
        row(
            "bench period overflows",
            &[
                "bench",
                "--model",
                "{d}/none",
                "--period-us",
                "18446744073709551615",
            ],
            &[],
            Refused("--period-us"),
        ),
        row("unknown subcommand", &["fly"], &[], Usage("fly")),
    ]
}

/// Physical plausibility: finite but absurd speeds, targets and waypoints.
fn plausibility() -> Vec<Row> {
    let img = &[
        "--front",
        "{d}/f.png",
        "--left",
        "{d}/l.png",
        "--right",
        "{d}/r.png",
    ];
    let infer = |speed: &'static str, target: &'static str| {
        let mut a = vec!["infer", "--model", "{d}/none"];
        a.extend_from_slice(img);
        a.extend_from_slice(&["--speed", speed, "--target", target]);
        a
    };
    let mut rows = vec![
        Row {
            class: "infer speed -1e30",
            args: infer("-1e30", "1.5,-12"),
            files: vec![],
            expect: Refused("MAX_SPEED_MPS"),
        },
        Row {
            class: "infer speed reverse",
            args: infer("-0.5", "1.5,-12"),
            files: vec![],
            expect: Refused("MAX_SPEED_MPS"),
        },
        Row {
            class: "infer speed above the DBC",
            args: infer("100.5", "1.5,-12"),
            files: vec![],
            expect: Refused("MAX_SPEED_MPS"),
        },
        Row {
            class: "infer speed beyond f32",
            args: infer("1e39", "1.5,-12"),
            files: vec![],
            expect: Refused("--speed"),
        },
        Row {
            class: "infer target 1e30",
            args: infer("4.2", "1e30,-12"),
            files: vec![],
            expect: Refused("MAX_TARGET_M"),
        },
        Row {
            class: "infer target beyond the DBC",
            args: infer("4.2", "1.5,-300.5"),
            files: vec![],
            expect: Refused("MAX_TARGET_M"),
        },
        Row {
            class: "infer target three numbers",
            args: infer("4.2", "1,2,3"),
            files: vec![],
            expect: Refused("X,Y"),
        },
    ];
    let control = |class, line: &str, needle| Row {
        class,
        args: vec!["control", "--input", "{d}/s.jsonl"],
        files: vec![("s.jsonl", step_with(line))],
        expect: Refused(needle),
    };
    rows.extend([
        control(
            "control speed -1e30",
            r#""speed": -1e30, "target": [0.0, -20.0]"#,
            "MAX_SPEED_MPS",
        ),
        control(
            "control speed above the DBC",
            r#""speed": 101.0, "target": [0.0, -20.0]"#,
            "MAX_SPEED_MPS",
        ),
        control(
            "control target 1e30",
            r#""speed": 1.0, "target": [1e30, -20.0]"#,
            "MAX_TARGET_M",
        ),
        control(
            "control target beyond f32",
            r#""speed": 1.0, "target": [0.0, -1e39]"#,
            "line 2",
        ),
        control(
            "control red-light count negative",
            r#""speed": 1.0, "target": [0.0, -20.0], "red_light": -1"#,
            "red_light",
        ),
        control(
            "control red-light count 1e400",
            r#""speed": 1.0, "target": [0.0, -20.0], "red_light": 1e400"#,
            "line 2",
        ),
    ]);
    rows.push(row(
        "control waypoint 1e30 m away",
        &["control", "--input", "{d}/s.jsonl"],
        &[(
            "s.jsonl",
            br#"{"waypoints": [[0.0, -1.0], [0.0, -1e30]], "speed": 1.0, "target": [0.0, -20.0]}"#,
        )],
        Refused("MAX_WAYPOINT_RANGE_M"),
    ));
    rows.push(row(
        "can encode speed -1e30",
        &["can", "encode", "vehiclespeed", "speed=-1e30"],
        &[],
        Refused("VSP_Speed"),
    ));
    rows.push(row(
        "can send target beyond the DBC",
        &[
            "can",
            "send",
            "-i",
            "nonexistent0",
            "routetarget",
            "targetx=300.5",
        ],
        &[],
        Refused("RTG_TargetX"),
    ));
    rows.push(row(
        "can encode NaN",
        &["can", "encode", "actuation", "steer=NaN"],
        &[],
        Refused("ACT_Steer"),
    ));
    rows.push(row(
        "plant cruise speed 1e30",
        &["plant", "--iface", "nonexistent0", "--cruise-mps", "1e30"],
        &[],
        Refused("MAX_SPEED_MPS"),
    ));
    rows.push(row(
        "plant cruise speed negative",
        &["plant", "--iface", "nonexistent0", "--cruise-mps=-5"],
        &[],
        Refused("cruise_speed_mps"),
    ));
    rows.push(row(
        "plant route file beyond MAX_COORD_M",
        &["plant", "--iface", "nonexistent0", "--route", "{d}/r.json"],
        &[("r.json", b"[[0, 0], [1e308, 0]]")],
        Refused("MAX_COORD_M"),
    ));
    rows
}

/// Empty, truncated, garbage and oversized line files (JSONL steps, candump logs, routes).
fn line_files() -> Vec<Row> {
    let steps = |class, content: &[u8], needle| {
        row(
            class,
            &["control", "--input", "{d}/s.jsonl"],
            &[("s.jsonl", content)],
            Refused(needle),
        )
    };
    let log = |class, content: &[u8], needle| {
        row(
            class,
            &["can", "decode", "--log", "{d}/c.log"],
            &[("c.log", content)],
            Refused(needle),
        )
    };
    let mut rows = vec![
        steps("steps file empty", b"", "holds no steps"),
        steps("steps file blank lines only", b"\n  \n\t\n", "holds no steps"),
        steps("steps line truncated", br#"{"waypoints": [[0.0, -1.0], [0.0, -2"#, "line 1"),
        steps("steps binary garbage", b"\xff\xfe\x00\x01garbage\n", "not UTF-8"),
        steps("steps NUL bytes", b"\x00\x00\x00\n", "line 1"),
        steps("steps wrong type", br#"{"waypoints": "many", "speed": 1.0, "target": [0.0, -20.0]}"#, "line 1"),
        steps("steps not an object", b"[1, 2, 3]\n", "line 1"),
        steps("steps unknown field", &step_with(r#""sped": 1.0, "target": [0.0, -20.0]"#), "sped"),
        steps("steps one waypoint", br#"{"waypoints": [[0.0, -1.0]], "speed": 1.0, "target": [0.0, -20.0]}"#, "waypoints"),
        steps(
            "steps nine waypoints",
            br#"{"waypoints": [[0,-1],[0,-2],[0,-3],[0,-4],[0,-5],[0,-6],[0,-7],[0,-8],[0,-9]], "speed": 1.0, "target": [0.0, -20.0]}"#,
            "waypoints",
        ),
        row("steps file missing", &["control", "--input", "{d}/missing.jsonl"], &[], Refused("missing.jsonl")),
        row("steps path is a directory", &["control", "--input", "{d}"], &[], Refused("line 1")),
        row("steps file without end", &["control", "--input", "/dev/zero"], &[], Refused("MAX_LINE_BYTES")),
        row("candump log without end", &["can", "decode", "--log", "/dev/zero"], &[], Refused("MAX_LINE_BYTES")),
        row("route from a device", &["plant", "--iface", "nonexistent0", "--route", "/dev/zero"], &[], Refused("spec element 0")),
        log("candump log empty", b"", "has no frames"),
        log("candump log binary garbage", b"\xff\xfe\x00\x01\n", "line 1"),
        log("candump log timestamp overflows", b"(99999999999999999999.000000) vcan0 0B0#00\n", "line 1"),
        log("candump log truncated", b"(1.000000) vcan0 0B0#00\n(2.00", "line 2"),
        log("candump log remote frame", b"(1.000000) vcan0 120#R\n", "remote"),
        log("candump log CAN FD frame", b"(1.000000) vcan0 120##1001122\n", "FD"),
        log("candump log off a char boundary", "(1.000000) vcan0 120#0\u{e9}0\n".as_bytes(), "line 1"),
        row("candump log missing", &["can", "decode", "--log", "{d}/none.log"], &[], Refused("none.log")),
        row(
            "route file text garbage",
            &["plant", "--iface", "nonexistent0", "--route", "{d}/r.txt"],
            &[("r.txt", b"0 0\n\xff\xfe\n")],
            Refused("r.txt"),
        ),
        row(
            "route file one point",
            &["plant", "--iface", "nonexistent0", "--route", "{d}/r.json"],
            &[("r.json", b"[[0, 0]]")],
            Refused("at least 2"),
        ),
    ];
    // Generated: a line far longer than any step, and brackets nested deep
    // enough to overflow a recursive parser's stack.
    let long = format!("{{\"waypoints\": [{}[0,0]]}}\n", "[0,0],".repeat(20_000)).into_bytes();
    rows.push(Row {
        class: "steps line of 120 KB",
        args: vec!["control", "--input", "{d}/s.jsonl"],
        files: vec![("s.jsonl", long)],
        expect: Refused("MAX_LINE_BYTES"),
    });
    let deep = format!("{}\n", "[".repeat(50_000)).into_bytes();
    rows.push(Row {
        class: "steps nested 50000 deep",
        args: vec!["control", "--input", "{d}/s.jsonl"],
        files: vec![("s.jsonl", deep)],
        expect: Refused("line 1"),
    });
    let long_log = format!("(1.000000) {} 0B0#00\n", "x".repeat(100_000)).into_bytes();
    rows.push(Row {
        class: "candump line of 100 KB",
        args: vec!["can", "decode", "--log", "{d}/c.log"],
        files: vec![("c.log", long_log)],
        expect: Refused("MAX_LINE_BYTES"),
    });
    rows
}

/// `neat-rt run --config` and `neat-rt control --config`: refused at config
/// validation, before a model, a bus or a thread is touched.
fn configs() -> Vec<Row> {
    let run = |class, toml: &str, needle| Row {
        class,
        args: vec!["run", "--config", "{d}/neat.toml"],
        files: vec![("neat.toml", toml.as_bytes().to_vec())],
        expect: Refused(needle),
    };
    let mut rows = vec![
        run(
            "run wrong type",
            "[control]\nperiod_ms = \"fast\"\n",
            "period_ms",
        ),
        run(
            "run wrong type, table for a number",
            "[control.period_ms]\nx = 1\n",
            "period_ms",
        ),
        run("run unknown key", "[control]\nperiod = 50\n", "period"),
        run("run unknown section", "[turbo]\nboost = true\n", "turbo"),
        run(
            "run period zero",
            "[control]\nperiod_ms = 0\n",
            "control.period_ms",
        ),
        run(
            "run period 1e300",
            "[control]\nperiod_ms = 1e300\n",
            "control.period_ms",
        ),
        run(
            "run period NaN",
            "[control]\nperiod_ms = nan\n",
            "control.period_ms",
        ),
        run(
            "run period infinite",
            "[control]\nperiod_ms = inf\n",
            "control.period_ms",
        ),
        run(
            "run integer beyond i64",
            "[control]\noverrun_limit = 99999999999999999999\n",
            "overrun_limit",
        ),
        run(
            "run integer negative for u32",
            "[control]\noverrun_limit = -1\n",
            "overrun_limit",
        ),
        run(
            "run overrun limit huge",
            "[control]\noverrun_limit = 4000000000\n",
            "control.overrun_limit",
        ),
        run(
            "run waypoint range infinite",
            "[control]\nmax_waypoint_range_m = inf\n",
            "control.max_waypoint_range_m",
        ),
        run(
            "run perception age NaN",
            "[control]\nmax_perception_age_ms = nan\n",
            "control.max_perception_age_ms",
        ),
        run(
            "run status period not a multiple",
            "[control]\nstatus_period_ms = 75\n",
            "control.status_period_ms",
        ),
        run(
            "run safe-stop periods too few",
            "[control]\nexit_safe_stop_periods = 0\n",
            "control.exit_safe_stop_periods",
        ),
        run(
            "run supervisor steer beyond 1",
            "[supervisor]\nmax_steer = 2.0\n",
            "supervisor.max_steer",
        ),
        run(
            "run supervisor brake NaN",
            "[supervisor]\nmax_brake = nan\n",
            "supervisor.max_brake",
        ),
        run(
            "run counter delta zero",
            "[inputs]\nmax_delta_counter = 0\n",
            "inputs.max_delta_counter",
        ),
        run(
            "run counter delta beyond u8",
            "[inputs]\nmax_delta_counter = 300\n",
            "max_delta_counter",
        ),
        run(
            "run timeout cycles huge",
            "[inputs]\ntimeout_cycles = 4000000000\n",
            "inputs.timeout_cycles",
        ),
        run(
            "run bus error hold 1e12 ms",
            "[inputs]\nbus_error_hold_ms = 1e12\n",
            "inputs.bus_error_hold_ms",
        ),
        run(
            "run interface with a slash",
            "[can]\ninterface = \"../etc\"\n",
            "can.interface",
        ),
        run(
            "run interface too long",
            "[can]\ninterface = \"an-interface-name-of-40-characters-long\"\n",
            "can.interface",
        ),
        run(
            "run transport unknown",
            "[can]\ntransport = \"carrier-pigeon\"\n",
            "can.transport",
        ),
        run(
            "run perception mode unknown",
            "[perception]\nmode = \"psychic\"\n",
            "perception.mode",
        ),
        run(
            "run perception threads huge",
            "[perception]\nthreads = 100000\n",
            "perception.threads",
        ),
        run(
            "run perception threads zero",
            "[perception]\nthreads = 0\n",
            "perception.threads",
        ),
        run(
            "run min period negative",
            "[perception]\nmin_period_ms = -1\n",
            "perception.min_period_ms",
        ),
        run(
            "run scripted speed 1e30",
            "[perception]\nmode = \"scripted\"\nscripted_speed_mps = 1e30\n",
            "perception.scripted_speed_mps",
        ),
        run(
            "run scripted red window reversed",
            "[perception]\nscripted_red_from_s = 5.0\nscripted_red_to_s = 1.0\n",
            "scripted_red_to_s",
        ),
        run(
            "run scripted red window from NaN",
            "[perception]\nscripted_red_from_s = nan\nscripted_red_to_s = 1.0\n",
            "perception.scripted_red_from_s",
        ),
        run(
            "run scripted red window without its end",
            "[perception]\nscripted_red_from_s = 2.0\n",
            "perception.scripted_red_to_s",
        ),
        run(
            "run scripted red window before start",
            "[perception]\nscripted_red_from_s = -1.0\nscripted_red_to_s = 1.0\n",
            "perception.scripted_red_from_s",
        ),
        run(
            "run FIFO priority 200",
            "[realtime.control]\nfifo_priority = 200\n",
            "realtime.control.fifo_priority",
        ),
        run(
            "run CPU 99999",
            "[realtime.perception]\ncpu = 99999\n",
            "realtime.perception.cpu",
        ),
        run(
            "run latency bound beyond i32",
            "[realtime]\ncpu_latency_max_us = 4000000000\n",
            "realtime.cpu_latency_max_us",
        ),
        run(
            "run telemetry path wrong type",
            "[logging]\ntelemetry = 5\n",
            "telemetry",
        ),
        run(
            "run TOML syntax error",
            "[control\nperiod_ms = 50\n",
            "neat.toml",
        ),
        run(
            "run route from gnss without a route file",
            "[route]\nsource = \"gnss\"\n",
            "route.file",
        ),
        run(
            "run route source unknown",
            "[route]\nsource = \"gps\"\n",
            "source",
        ),
        run(
            "run route gpsd without a port",
            "[route]\ngpsd = \"localhost\"\n",
            "route.gpsd",
        ),
        run(
            "run route fix age zero",
            "[route]\nmax_fix_age_ms = 0\n",
            "route.max_fix_age_ms",
        ),
        run(
            "run route off-route limit NaN",
            "[route]\nmax_off_route_m = nan\n",
            "route.max_off_route_m",
        ),
        row(
            "run route file holds a point",
            &["run", "--config", "{d}/neat.toml"],
            &[
                (
                    "neat.toml",
                    b"[route]\nsource = \"gnss\"\nfile = \"r.geojson\"\n",
                ),
                (
                    "r.geojson",
                    br#"{"type":"Point","coordinates":[11.0,48.0]}"#,
                ),
            ],
            Refused("route.file: route file r.geojson: geometry is a Point"),
        ),
        row(
            "run route file missing",
            &["run", "--config", "{d}/neat.toml"],
            &[(
                "neat.toml",
                b"[route]\nsource = \"gnss\"\nfile = \"none.gpx\"\n",
            )],
            Refused("cannot read route file none.gpx"),
        ),
        run(
            "run duplicate key",
            "[control]\nperiod_ms = 50\nperiod_ms = 60\n",
            "period_ms",
        ),
        run("run binary garbage", "\u{0}\u{1}\u{2}\u{fffd}", "neat.toml"),
        row(
            "run config missing",
            &["run", "--config", "{d}/none.toml"],
            &[],
            Refused("none.toml"),
        ),
        row(
            "run config not UTF-8",
            &["run", "--config", "{d}/neat.toml"],
            &[("neat.toml", b"\xff\xfe[control]\n")],
            Refused("neat.toml"),
        ),
        row(
            "run config is a directory",
            &["run", "--config", "{d}"],
            &[],
            Refused("cannot read config"),
        ),
        row("run without a config", &["run"], &[], Refused("--config")),
    ];
    let ctl = |class, toml: &str, needle| Row {
        class,
        args: vec![
            "control",
            "--input",
            "{d}/s.jsonl",
            "--config",
            "{d}/neat.toml",
        ],
        files: vec![
            (
                "s.jsonl",
                step_with(r#""speed": 1.0, "target": [0.0, -20.0]"#),
            ),
            ("neat.toml", toml.as_bytes().to_vec()),
        ],
        expect: Refused(needle),
    };
    rows.extend([
        ctl(
            "controller wrong type",
            "[controller]\naim_dist_m = \"far\"\n",
            "aim_dist_m",
        ),
        ctl("controller unknown key", "[controller]\naim = 4.0\n", "aim"),
        ctl(
            "controller PID window huge",
            "[controller.turn]\nkp = 1.25\nki = 0.75\nkd = 0.3\nn = 100000000\n",
            "controller.turn",
        ),
        ctl(
            "controller gain NaN",
            "[controller.speed]\nkp = nan\nki = 0.5\nkd = 1.0\nn = 40\n",
            "controller.speed",
        ),
        ctl(
            "controller gains incomplete",
            "[controller.speed]\nkp = 5.0\n",
            "missing field `ki`",
        ),
    ]);
    rows
}

fn run_row(r: &Row, dir: &Path) -> Result<(), String> {
    for (name, content) in &r.files {
        std::fs::write(dir.join(name), content).map_err(|e| format!("writing {name}: {e}"))?;
    }
    let d = dir.to_str().expect("temp dir path is UTF-8");
    let args: Vec<String> = r.args.iter().map(|a| a.replace("{d}", d)).collect();
    let out_path = dir.join(".stdout");
    let err_path = dir.join(".stderr");
    let mut child = Command::new(BIN)
        .args(&args)
        .current_dir(dir)
        .env("RUST_BACKTRACE", "0")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .map_err(|e| format!("spawn: {e}"))?;
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().map_err(|e| e.to_string())? {
            break s;
        }
        if t0.elapsed() > ROW_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("still running after {ROW_TIMEOUT:?}"));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let stderr = String::from_utf8_lossy(&std::fs::read(&err_path).unwrap()).into_owned();
    let show = |what: &str| format!("{what} (status {status}); stderr:\n{stderr}");
    if let Some(sig) = status.signal() {
        return Err(show(&format!("killed by signal {sig}")));
    }
    if stderr.contains("panicked") || status.code() == Some(101) {
        return Err(show("panicked"));
    }
    let (needle, code_ok) = match r.expect {
        Refused(n) => (n, status.code().is_some_and(|c| c != 0)),
        Usage(n) => (n, status.code() == Some(2)),
    };
    if !code_ok {
        return Err(show(&format!("wrong exit for {:?}", r.expect)));
    }
    if !stderr.contains(needle) {
        return Err(show(&format!("stderr does not name {needle:?}")));
    }
    Ok(())
}

fn run_table(rows: Vec<Row>) {
    let mut failures = Vec::new();
    for r in &rows {
        let dir = tempfile::tempdir().unwrap();
        if let Err(e) = run_row(r, dir.path()) {
            failures.push(format!("[{}] neat-rt {}: {e}", r.class, r.args.join(" ")));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} rows failed:\n\n{}",
        failures.len(),
        rows.len(),
        failures.join("\n\n")
    );
}

#[test]
fn cli_values_that_could_panic_are_refused() {
    run_table(cli_panics());
}

#[test]
fn implausible_physical_inputs_are_refused_with_the_limit() {
    run_table(plausibility());
}

#[test]
fn empty_truncated_garbage_and_huge_line_files_are_refused() {
    run_table(line_files());
}

#[test]
fn bad_configs_are_refused_at_validation() {
    run_table(configs());
}
