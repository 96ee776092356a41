//! `neat-rt run`: the run summary as text (perception age from exposure, deadlines, faults, recorder).

use neat_runtime::realtime::RunSummary;
use std::path::PathBuf;

/// The run summary as printed.
pub fn format_summary(s: &RunSummary, period_ns: u64) -> String {
    use std::fmt::Write;
    let [min, p50, p99, p999, max] = s.wake_latency.percentiles();
    let secs = s.control.elapsed_ns as f64 * 1e-9;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "ticks              {} in {:.2} s ({:.1} Hz; period {} ms)",
        s.control.ticks,
        secs,
        s.control.ticks as f64 / secs.max(1e-9),
        period_ns / 1_000_000
    );
    let _ = writeln!(
        o,
        "frames sent        {} (tx errors {}, tx dropped {})",
        s.frames_sent, s.tx_errors, s.tx_dropped
    );
    let _ = writeln!(
        o,
        "rx events          {} (dropped {})",
        s.control.rx_events, s.rx_dropped
    );
    let _ = writeln!(
        o,
        "perception         {} results ({:.1} Hz; {} failed)",
        s.perception_frames,
        s.perception_frames as f64 / secs.max(1e-9),
        s.perception_failures
    );
    let [_, a50, a99, _, amax] = s.perception_age.percentiles();
    let _ = writeln!(
        o,
        "perception age ms  p50 {:.1} p99 {:.1} max {:.1} ({} ticks with a result)",
        a50 as f64 / 1e6,
        a99 as f64 / 1e6,
        amax as f64 / 1e6,
        s.perception_age.count()
    );
    let _ = writeln!(
        o,
        "wake-up latency us min {:.1} p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
        min as f64 / 1e3,
        p50 as f64 / 1e3,
        p99 as f64 / 1e3,
        p999 as f64 / 1e3,
        max as f64 / 1e3
    );
    let _ = writeln!(o, "overruns           {}", s.control.overruns);
    let _ = writeln!(o, "faults seen        {}", s.faults_seen);
    let _ = writeln!(
        o,
        "final state        {}",
        s.final_state.map(|x| x.name()).unwrap_or("none")
    );
    match s.control.ended_in_fault {
        Some(f) => {
            let _ = writeln!(o, "ended in           safe stop for {f}");
        }
        None => {
            let _ = writeln!(o, "ended in           clean stop");
        }
    }
    let _ = writeln!(
        o,
        "scheduling         fifo={} mlocked={} pinned={}",
        s.control.granted.fifo, s.control.granted.mlocked, s.control.granted.pinned
    );
    let _ = match s.cpu_latency_held_us {
        Some(us) => writeln!(o, "cpu wake-up bound  {us} us (PM QoS request held)"),
        None => writeln!(o, "cpu wake-up bound  none held"),
    };
    let _ = writeln!(o, "log events dropped {}", s.log_dropped);
    write_recorder(&mut o, &s.recorder);
    if let Some(g) = &s.gnss {
        let _ = writeln!(
            o,
            "gnss               {} fixes of {} TPV reports (bad lines {}, disconnects {})",
            g.fixes, g.tpv, g.bad_lines, g.disconnects
        );
    }
    o
}

/// Appends what the flight recorder wrote to a summary.
pub fn write_recorder(o: &mut String, r: &neat_runtime::recorder::RecorderStats) {
    use std::fmt::Write;
    let show = |p: &Option<PathBuf>| {
        p.as_ref()
            .map_or("none".into(), |p| p.display().to_string())
    };
    let _ = writeln!(o, "telemetry file     {}", show(&r.telemetry_file));
    let _ = writeln!(o, "log file           {}", show(&r.log_file));
    if r.can_log_file.is_some() || r.can_frames > 0 {
        let _ = writeln!(
            o,
            "can log file       {} ({} frames)",
            show(&r.can_log_file),
            r.can_frames
        );
    }
    let _ = writeln!(
        o,
        "recorded           {} bytes in {} files ({} old removed, {} syncs)",
        r.bytes_written, r.files_opened, r.files_removed, r.syncs
    );
    let _ = writeln!(
        o,
        "log degraded       {} (write errors {}, records lost {})",
        if r.log_degraded { "yes" } else { "no" },
        r.write_errors,
        r.records_lost
    );
}

/// Prints a run summary. A closed stdout (EPIPE; SIGPIPE is ignored) only
/// loses the summary: the run's outcome is the exit code.
pub fn print_summary(s: &RunSummary, period_ns: u64) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = out
        .write_all(format_summary(s, period_ns).as_bytes())
        .and_then(|()| out.flush());
}
