//! Unit tests of the runtime configuration (`config.rs`).

use super::*;

#[test]
fn defaults_validate_and_roundtrip() {
    let d = RuntimeConfig::default();
    d.validate().unwrap();
    let t = RuntimeConfig::example_toml();
    assert_eq!(RuntimeConfig::from_toml_str(&t, "ex").unwrap(), d);
    let p = d.control_params();
    assert_eq!(p.period_ns, 50_000_000);
    assert_eq!(p.status_every, 2);
}

#[test]
fn f32_values_print_in_shortest_form() {
    let t = RuntimeConfig::example_toml();
    assert!(t.contains("max_steer_delta_per_tick = 0.1\n"), "{t}");
    assert!(t.contains("safe_stop_steer_delta_per_tick = 0.05\n"), "{t}");
    assert!(!t.contains("0000000"), "an f32 printed widened:\n{t}");
    let mut c = RuntimeConfig::default();
    c.supervisor.max_throttle = 0.3;
    c.perception.scripted_speed_mps = 8.3;
    let t = c.to_toml();
    assert!(
        t.contains("max_throttle = 0.3\n") && t.contains("scripted_speed_mps = 8.3\n"),
        "{t}"
    );
    assert_eq!(RuntimeConfig::from_toml_str(&t, "t").unwrap(), c);
}

#[test]
fn errors_name_the_field() {
    let cases = [
        ("[control]\nperiod_ms = 0.0\n", "control.period_ms"),
        (
            "[control]\nmax_perception_age_ms = 10.0\n",
            "control.max_perception_age_ms",
        ),
        (
            "[control]\nstatus_period_ms = 120.0\n",
            "control.status_period_ms",
        ),
        (
            "[control]\nexit_safe_stop_periods = 1\n",
            "control.exit_safe_stop_periods",
        ),
        ("[control]\noverrun_limit = 0\n", "control.overrun_limit"),
        (
            "[control]\nmax_waypoint_range_m = 5.0\n",
            "control.max_waypoint_range_m",
        ),
        ("[supervisor]\nmax_steer = 2.0\n", "supervisor.max_steer"),
        ("[inputs]\ntimeout_cycles = 0\n", "inputs.timeout_cycles"),
        ("[can]\ntransport = \"usb\"\n", "can.transport"),
        (
            "[can]\ninterface = \"a very long interface name\"\n",
            "can.interface",
        ),
        ("[perception]\nmode = \"dream\"\n", "perception.mode"),
        ("[perception]\nthreads = 0\n", "perception.threads"),
        (
            "[perception]\nmin_period_ms = 0.0\n",
            "perception.min_period_ms",
        ),
        (
            "[perception]\nwatchdog_ms = 100.0\n",
            "perception.watchdog_ms",
        ),
        (
            "[realtime.control]\nfifo_priority = 120\n",
            "realtime.control.fifo_priority",
        ),
        (
            "[realtime]\ncpu_latency_max_us = 4000000000\n",
            "realtime.cpu_latency_max_us",
        ),
        ("[control]\nperod_ms = 50.0\n", "perod_ms"),
        ("[logging]\nkeep_files = 0\n", "logging.keep_files"),
        ("[logging]\nsync_period_ms = 0\n", "logging.sync_period_ms"),
        ("[logging]\nmax_bytes = 10\n", "logging.max_bytes"),
        (
            "[logging]\ntelemetry = \"a.bin\"\nlog = \"a.bin\"\n",
            "logging.log",
        ),
        ("[logging]\ncan = true\n", "logging.can"),
    ];
    for (text, field) in cases {
        let e = RuntimeConfig::from_toml_str(text, "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains(field), "{text:?} -> {e}");
    }
}
