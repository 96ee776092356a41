//! What the machine is and does (`/proc`: CPU, load, interrupts, steal).

use std::collections::BTreeMap;

#[cfg(test)]
pub(crate) use neat_perception::tuning::kernel_flags as vector_flags;

/// The CPU's model name (`/proc/cpuinfo`), `unknown` where absent.
pub(crate) fn cpu_model() -> String {
    neat_perception::CpuSignature::detect().model
}

/// The CPU vendor (`vendor_id` on x86, `CPU implementer` on Arm).
pub(crate) fn cpu_vendor() -> String {
    neat_perception::CpuSignature::detect().vendor
}

/// The CPU's vector and matrix extensions that decide kernel choice (x86
/// `flags`, Arm `Features`), sorted.
pub(crate) fn cpu_vector_flags() -> Vec<String> {
    neat_perception::CpuSignature::detect().flags
}

/// The 1, 5 and 15 minute load averages (`/proc/loadavg`).
pub(crate) fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".to_string())
}

/// The kernel release.
pub(crate) fn kernel() -> String {
    std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".to_string())
}

/// Hypervisor steal time of `cpu` so far, ms (`/proc/stat`, USER_HZ = 100 assumed
/// as on every Linux ABI Rust targets); `None` where unreadable.
pub(crate) fn steal_ms(cpu: usize) -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let name = format!("cpu{cpu}");
    let line = stat
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name.as_str()))?;
    // cpuN user nice system idle iowait irq softirq steal ...
    let ticks: f64 = line.split_whitespace().nth(8)?.parse().ok()?;
    Some(ticks * 10.0)
}

/// Interrupt counts of `cpu` per `/proc/interrupts` row; empty where unreadable.
pub(crate) fn cpu_interrupts(cpu: usize) -> BTreeMap<String, u64> {
    let text = std::fs::read_to_string("/proc/interrupts").unwrap_or_default();
    parse_cpu_interrupts(&text, cpu)
}

pub(crate) fn parse_cpu_interrupts(text: &str, cpu: usize) -> BTreeMap<String, u64> {
    let mut lines = text.lines();
    // Header: one `CPUn` column per online CPU, in order.
    let col = lines
        .next()
        .and_then(|h| h.split_whitespace().position(|c| c == format!("CPU{cpu}")));
    let Some(col) = col else {
        return BTreeMap::new();
    };
    lines
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let name = f.next()?.trim_end_matches(':').to_string();
            let n = f.nth(col)?.parse().ok()?;
            Some((name, n))
        })
        .collect()
}

/// `after - before` per row, rows that moved only.
pub(crate) fn interrupt_delta(
    before: &BTreeMap<String, u64>,
    after: &BTreeMap<String, u64>,
) -> BTreeMap<String, u64> {
    after
        .iter()
        .filter_map(|(k, &b)| {
            let d = b.saturating_sub(before.get(k).copied().unwrap_or(0));
            (d > 0).then(|| (k.clone(), d))
        })
        .collect()
}

/// Logical CPUs this process may use.
pub(crate) fn logical_cpus() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}
