//! The human-readable summary table.

use crate::steps::RETIMES;
use crate::LoadKind;
use crate::Report;
use std::fmt::Write;

/// The human-readable summary of `report`: machine, kernels, one row of
/// statistics per stage, the control phases' counts.
pub fn table(report: &Report) -> String {
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = write_table(&mut out, report);
    out
}

fn write_table(out: &mut String, report: &Report) -> std::fmt::Result {
    writeln!(
        out,
        "{} frames, {} thread(s), encoder {} ({} workers), precision {}, {} (load {} -> {})",
        report.frames,
        report.threads,
        report.encoder_mode,
        report.encoder_workers,
        report.precision,
        report.cpu,
        report.machine.load_average_start,
        report.machine.load_average_end
    )?;
    let m = &report.machine;
    writeln!(
        out,
        "{} {} [{}]; tract {} isa {} tiers {}",
        m.arch,
        m.vendor,
        m.cpu_flags.join(" "),
        m.tract.tract_version,
        m.tract.isa,
        m.tract.mmm_tiers.join(" > ")
    )?;
    writeln!(out, "tuning: {}", report.tuning.describe())?;
    for k in &report.kernels {
        writeln!(
            out,
            "  {:<28} {:<40} {:>3} products {:>8.3} GMAC",
            k.graph,
            k.kernel,
            k.products,
            k.macs as f64 / 1e9
        )?;
    }
    writeln!(
        out,
        "{:<16} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "stage", "min", "p50", "p99", "p99.9", "max"
    )?;
    let mut rows = vec![
        ("frame ms", report.frame_ms),
        ("preprocess ms", report.preprocess_ms),
        ("encoder ms", report.encoder_ms),
        ("field ms", report.field_ms),
        ("decode ms", report.decode_ms),
        ("control us", report.control_us),
    ];
    if let Some(b) = &report.baseline {
        rows.push(("base field ms", b.field_ms));
        rows.push(("base frame ms", b.frame_ms));
    }
    if let Some(s) = &report.control_steps {
        rows.push(("step us (1e6)", s.step_us));
        rows.push(("step fastest us", s.step_fastest_run_us));
    }
    if let Some(l) = &report.control_loop {
        rows.push(("wake-up us", l.wakeup_us));
        rows.push(("tick step us", l.step_us));
        if l.load.kind == LoadKind::Model {
            rows.push(("load frame ms", l.load.frame_ms));
        }
    }
    for (name, s) in rows {
        writeln!(
            out,
            "{name:<16} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
            s.min, s.p50, s.p99, s.p999, s.max
        )?;
    }
    if let Some(s) = &report.control_steps {
        writeln!(
        out,
            "control steps: {} over 5 us ({} with the fastest of {} runs; the {} slowest re-timed {}x: max {:.3} us), {} allocations, rt {:?}",
            s.steps_over_5us,
            s.steps_fastest_run_over_5us,
            s.runs_per_step,
            s.slowest_steps_retimed.len(),
            RETIMES,
            s.retimed_fastest_max_us,
            s.allocations,
            (s.rt.fifo, s.rt.mlocked, s.rt.pinned)
        )?;
    }
    if let Some(l) = &report.control_loop {
        writeln!(
        out,
            "control loop: {} periods of {} us, {} overruns, {} allocations (max {} per tick), load {:?} ({} frames)",
            l.periods,
            l.period_us,
            l.overruns,
            l.allocations_total,
            l.allocations_max_per_tick,
            l.load.kind,
            l.load.frames
        )?;
    }
    Ok(())
}
