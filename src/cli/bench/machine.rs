//! `neat-rt bench`: what the machine is and does (`/proc`: CPU, load, interrupts, steal).

#[allow(unused_imports)]
use super::*;

pub(super) fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".to_string())
}

/// The first `/proc/cpuinfo` value of `key` (`None` where absent).
fn cpuinfo_value(cpuinfo: &str, key: &str) -> Option<String> {
    cpuinfo
        .lines()
        .filter_map(|l| l.split_once(':'))
        .find(|(k, _)| k.trim() == key)
        .map(|(_, v)| v.trim().to_string())
}

/// The CPU vendor (`vendor_id` on x86, `CPU implementer` on Arm).
pub(super) fn cpu_vendor() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    cpuinfo_value(&info, "vendor_id")
        .or_else(|| cpuinfo_value(&info, "CPU implementer"))
        .unwrap_or_else(|| "unknown".to_string())
}

/// The CPU's vector and matrix extensions that decide kernel choice (x86
/// `flags`, Arm `Features`), sorted.
pub(super) fn cpu_vector_flags() -> Vec<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    vector_flags(&info)
}

pub(super) fn vector_flags(cpuinfo: &str) -> Vec<String> {
    const PREFIXES: &[&str] = &[
        "avx", "fma", "f16c", "sse4", "amx", "asimd", "fphp", "sve", "sme", "i8mm", "bf16",
    ];
    let all = cpuinfo_value(cpuinfo, "flags")
        .or_else(|| cpuinfo_value(cpuinfo, "Features"))
        .unwrap_or_default();
    let mut flags: Vec<String> = all
        .split_whitespace()
        .filter(|f| PREFIXES.iter().any(|p| f.starts_with(p)))
        .map(str::to_string)
        .collect();
    flags.sort();
    flags.dedup();
    flags
}

pub(super) fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".to_string())
}

pub(super) fn kernel() -> String {
    std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".to_string())
}

/// Hypervisor steal time of `cpu` so far, ms (`/proc/stat`, USER_HZ = 100 assumed
/// as on every Linux ABI Rust targets); `None` where unreadable.
pub(super) fn steal_ms(cpu: usize) -> Option<f64> {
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
pub(super) fn cpu_interrupts(cpu: usize) -> BTreeMap<String, u64> {
    let text = std::fs::read_to_string("/proc/interrupts").unwrap_or_default();
    parse_cpu_interrupts(&text, cpu)
}

pub(super) fn parse_cpu_interrupts(text: &str, cpu: usize) -> BTreeMap<String, u64> {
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
pub(super) fn interrupt_delta(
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

/// 1 us buckets of `v` (us), non-empty only, ascending.
pub(super) fn histogram_1us(v: &[f64]) -> Vec<[u64; 2]> {
    let mut h: BTreeMap<u64, u64> = BTreeMap::new();
    for &x in v {
        *h.entry(x.max(0.0) as u64).or_default() += 1;
    }
    h.into_iter().map(|(k, n)| [k, n]).collect()
}

pub(super) fn logical_cpus() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}
