//! Checked conversions of command-line values shared by the subcommands:
//! durations and periods within named bounds (a `Duration` or a timer built
//! from an unchecked number can panic). The physical inputs have their
//! limits in `neat_models::limits`.

use anyhow::{bail, Context};
use std::time::Duration;

/// Longest time a `--duration-s` / `--report-s` option accepts, s (30 days).
pub const MAX_DURATION_S: f64 = 30.0 * 86_400.0;

/// Longest period a `--period-ms` option accepts, ms (1 hour).
pub const MAX_PERIOD_MS: u64 = 3_600_000;

/// A duration of `secs` seconds in `(0, MAX_DURATION_S]`; the error names `option`.
pub fn duration_s(option: &str, secs: f64) -> anyhow::Result<Duration> {
    if !(secs.is_finite() && secs > 0.0 && secs <= MAX_DURATION_S) {
        bail!("{option} {secs}: must be a number of seconds in (0, {MAX_DURATION_S}] (MAX_DURATION_S)");
    }
    Duration::try_from_secs_f64(secs).with_context(|| format!("{option} {secs}"))
}

/// A timer period of `ms` milliseconds in `1..=MAX_PERIOD_MS`; the error names `option`.
pub fn period_ms(option: &str, ms: u64) -> anyhow::Result<Duration> {
    if !(1..=MAX_PERIOD_MS).contains(&ms) {
        bail!("{option} {ms}: must be in 1..={MAX_PERIOD_MS} ms (MAX_PERIOD_MS)");
    }
    Ok(Duration::from_millis(ms))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_are_named() {
        assert_eq!(
            duration_s("--duration-s", 1.5).unwrap(),
            Duration::from_millis(1500)
        );
        for bad in [
            0.0,
            -1.0,
            f64::NAN,
            f64::INFINITY,
            1e30,
            MAX_DURATION_S * 2.0,
        ] {
            let e = duration_s("--duration-s", bad).unwrap_err().to_string();
            assert!(
                e.contains("--duration-s") && e.contains("MAX_DURATION_S"),
                "{e}"
            );
        }
        assert!(duration_s("--x", MAX_DURATION_S).is_ok());
        assert_eq!(
            period_ms("--period-ms", 20).unwrap(),
            Duration::from_millis(20)
        );
        for bad in [0, MAX_PERIOD_MS + 1, u64::MAX] {
            let e = period_ms("--period-ms", bad).unwrap_err().to_string();
            assert!(e.contains("MAX_PERIOD_MS"), "{e}");
        }
    }
}
