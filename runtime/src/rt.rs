//! Real-time thread set-up and the absolute-deadline periodic timer.
//!
//! [`apply_realtime`] asks for SCHED_FIFO, mlockall and core pinning and
//! reports what was granted; anything refused is logged as a clear warning and
//! the task runs with normal scheduling. With `realtime.require = true`,
//! [`require_realtime`] refuses the run up front instead, naming each refusal. [`PeriodicTimer`] sleeps to absolute
//! deadlines with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, so the
//! period does not drift with the work done in each tick, measures wake-up
//! latency and detects overruns ([`OverrunMonitor`]).

use serde::{Deserialize, Serialize};

/// Nanoseconds of `CLOCK_MONOTONIC`.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `deadline_ns` (retries on EINTR).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Real-time scheduling wishes of one thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtPolicy {
    /// SCHED_FIFO priority (1..=99); 0 keeps normal scheduling.
    pub fifo_priority: u8,
    /// CPU core to pin the thread to; `None` leaves it unpinned.
    pub cpu: Option<usize>,
    /// Lock all current and future pages in memory (process-wide).
    pub mlockall: bool,
}

impl Default for RtPolicy {
    fn default() -> Self {
        Self {
            fifo_priority: 80,
            cpu: None,
            mlockall: true,
        }
    }
}

/// What [`apply_realtime`] obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtGranted {
    /// SCHED_FIFO is in force.
    pub fifo: bool,
    /// Pages are locked.
    pub mlocked: bool,
    /// Thread is pinned to the requested core.
    pub pinned: bool,
}

/// What [`try_realtime`] asked for and the kernel refused, with its reason.
#[derive(Debug, Default)]
pub struct RtRefusals {
    /// `mlockall` refused.
    pub mlockall: Option<std::io::Error>,
    /// Pinning to the core refused (or the core does not exist).
    pub pin: Option<std::io::Error>,
    /// SCHED_FIFO refused.
    pub fifo: Option<std::io::Error>,
}

/// Applies `policy` to the calling thread and reports what was granted and
/// why anything else was refused. Logs nothing.
pub fn try_realtime(policy: &RtPolicy) -> (RtGranted, RtRefusals) {
    let mut g = RtGranted::default();
    let mut r = RtRefusals::default();
    if policy.mlockall {
        // SAFETY: plain syscall with constant flags.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            g.mlocked = true;
        } else {
            r.mlockall = Some(std::io::Error::last_os_error());
        }
    }
    if let Some(cpu) = policy.cpu {
        if cpu >= libc::CPU_SETSIZE as usize {
            r.pin = Some(std::io::Error::from_raw_os_error(libc::EINVAL));
        } else {
            // SAFETY: cpu_set_t is plain data; `cpu` is below its size.
            let rc = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            if rc == 0 {
                g.pinned = true;
            } else {
                r.pin = Some(std::io::Error::last_os_error());
            }
        }
    }
    if policy.fifo_priority > 0 {
        let param = libc::sched_param {
            sched_priority: policy.fifo_priority.min(99) as libc::c_int,
        };
        // SAFETY: pthread_self is always valid; param is a valid sched_param.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc == 0 {
            g.fifo = true;
        } else {
            r.fifo = Some(std::io::Error::from_raw_os_error(rc));
        }
    }
    (g, r)
}

/// Applies `policy` to the calling thread. Never fails: what is not permitted
/// is logged with `tracing::warn!` and left at the default.
pub fn apply_realtime(policy: &RtPolicy, task: &str) -> RtGranted {
    let (g, r) = try_realtime(policy);
    if let Some(error) = r.mlockall {
        tracing::warn!(
            task,
            error = %error,
            "mlockall refused; pages may be swapped (needs CAP_IPC_LOCK or a higher RLIMIT_MEMLOCK)"
        );
    }
    if let (Some(error), Some(cpu)) = (r.pin, policy.cpu) {
        tracing::warn!(task, cpu, error = %error, "core pinning refused; thread unpinned");
    }
    if let Some(error) = r.fifo {
        tracing::warn!(
            task,
            priority = policy.fifo_priority,
            error = %error,
            "SCHED_FIFO refused (needs CAP_SYS_NICE or RLIMIT_RTPRIO); running with normal scheduling"
        );
    }
    g
}

/// One real-time request refused under `realtime.require = true`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// What was asked for, with the config key that asks for it.
    pub what: String,
    /// What the kernel said, and what would grant it.
    pub why: String,
}

/// `realtime.require = true` and the process may not have everything the
/// `[realtime]` table asks for: the run is refused before it starts.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "real-time set-up refused (realtime.require = true): {}",
    .refused.iter().map(|r| format!("{}: {}", r.what, r.why)).collect::<Vec<_>>().join("; ")
)]
pub struct RealtimeRefused {
    /// Every refusal, control task first.
    pub refused: Vec<Refusal>,
}

/// Checks, before a run, that this process is granted every real-time
/// request of the control and perception policies and the CPU wake-up latency
/// request (`cpu_latency_max_us`, held at `latency_path`). Each scheduling
/// request is tried on a short-lived probe thread (same credentials and
/// limits as the task threads); `mlockall` is undone again (the control task
/// locks the pages itself once the model is loaded), the latency request is
/// released.
pub fn require_realtime(
    control: &RtPolicy,
    perception: &RtPolicy,
    cpu_latency_max_us: Option<u32>,
    latency_path: &std::path::Path,
) -> Result<(), RealtimeRefused> {
    let mut refused = Vec::new();
    for (task, key, policy) in [
        ("control", "realtime.control", control),
        ("perception", "realtime.perception", perception),
    ] {
        let policy = *policy;
        let (_, r) = std::thread::scope(|s| {
            s.spawn(move || {
                let out = try_realtime(&policy);
                if out.0.mlocked {
                    // SAFETY: plain syscall; undoes the probe's own mlockall.
                    unsafe { libc::munlockall() };
                }
                out
            })
            .join()
            .unwrap_or_default()
        });
        if let Some(e) = r.mlockall {
            refused.push(Refusal {
                what: format!("mlockall for the {task} task ({key}.mlockall)"),
                why: format!("{e} (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)"),
            });
        }
        if let (Some(e), Some(cpu)) = (r.pin, policy.cpu) {
            refused.push(Refusal {
                what: format!("pinning the {task} task to CPU {cpu} ({key}.cpu)"),
                why: format!("{e} (the CPU must exist and be in this process's allowed set)"),
            });
        }
        if let Some(e) = r.fifo {
            refused.push(Refusal {
                what: format!(
                    "SCHED_FIFO priority {} for the {task} task ({key}.fifo_priority)",
                    policy.fifo_priority
                ),
                why: format!("{e} (needs CAP_SYS_NICE or LimitRTPRIO)"),
            });
        }
    }
    if let Some(us) = cpu_latency_max_us {
        if let Err(e) = CpuLatencyRequest::hold_at(latency_path, us) {
            refused.push(Refusal {
                what: format!(
                    "the CPU wake-up latency request of {us} us (realtime.cpu_latency_max_us)"
                ),
                why: e.to_string(),
            });
        }
    }
    if refused.is_empty() {
        Ok(())
    } else {
        Err(RealtimeRefused { refused })
    }
}

/// Runs `f` on a short-lived thread pinned to `cpu` (`None`: not pinned) and
/// returns its result. Threads that `f` starts inherit the pin: loading the
/// network here keeps the split encoder's workers on the perception core
/// instead of wherever the loading thread was allowed to run (the control
/// core included). A refused pin is logged, as in [`apply_realtime`].
pub fn on_cpu<T: Send>(cpu: Option<usize>, task: &str, f: impl FnOnce() -> T + Send) -> T {
    let policy = RtPolicy {
        fifo_priority: 0,
        cpu,
        mlockall: false,
    };
    std::thread::scope(|sc| {
        let h = sc.spawn(move || {
            apply_realtime(&policy, task);
            f()
        });
        match h.join() {
            Ok(v) => v,
            Err(panic) => std::panic::resume_unwind(panic),
        }
    })
}

/// The kernel's PM QoS file for the CPU wake-up latency bound.
pub const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// Why a CPU latency request could not be held.
#[derive(Debug, thiserror::Error)]
pub enum CpuLatencyError {
    /// The request file could not be opened or written (absent, or not permitted).
    #[error("cannot hold a CPU wake-up latency request of {max_us} us at {path}: {source}")]
    Write {
        /// The request file.
        path: std::path::PathBuf,
        /// The requested bound, us.
        max_us: u32,
        /// What the kernel said.
        source: std::io::Error,
    },
    /// The bound does not fit the kernel's signed 32-bit request.
    #[error(
        "CPU wake-up latency bound {max_us} us is above the kernel's limit of {} us",
        CpuLatencyRequest::MAX_US
    )]
    TooLarge {
        /// The requested bound, us.
        max_us: u32,
    },
}

/// A held PM QoS request: while it lives, no CPU enters an idle state whose
/// exit latency exceeds `max_us` (0: the shallowest only), so a timer
/// wake-up of the control thread does not first pay a deep C-state exit.
/// cyclictest holds the same request by default; the kernel drops it when the
/// file is closed, i.e. when this value is dropped (also on a crash).
#[derive(Debug)]
pub struct CpuLatencyRequest {
    _file: std::fs::File,
    max_us: u32,
}

impl CpuLatencyRequest {
    /// The largest bound the kernel takes (its request is a signed 32-bit value).
    pub const MAX_US: u32 = i32::MAX as u32;

    /// Holds a request of `max_us` at [`CPU_DMA_LATENCY`].
    pub fn hold(max_us: u32) -> Result<Self, CpuLatencyError> {
        Self::hold_at(std::path::Path::new(CPU_DMA_LATENCY), max_us)
    }

    /// Holds a request of `max_us` at `path` (the kernel reads one native-endian
    /// `s32`; tests point this at a plain file).
    pub fn hold_at(path: &std::path::Path, max_us: u32) -> Result<Self, CpuLatencyError> {
        use std::io::Write;
        let value = i32::try_from(max_us).map_err(|_| CpuLatencyError::TooLarge { max_us })?;
        let err = |source| CpuLatencyError::Write {
            path: path.to_path_buf(),
            max_us,
            source,
        };
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(err)?;
        file.write_all(&value.to_ne_bytes()).map_err(err)?;
        Ok(Self {
            _file: file,
            max_us,
        })
    }

    /// The bound held, us.
    pub fn max_us(&self) -> u32 {
        self.max_us
    }
}

/// Counts deadline overruns and latches a fault after `k` in a row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OverrunMonitor {
    k: u32,
    consecutive: u32,
    /// Total overruns since start.
    pub count: u64,
    /// Monotonic time of the last overrun, ns (0 = never).
    pub last_ns: u64,
}

impl OverrunMonitor {
    /// A monitor that trips after `k` consecutive overruns (`k >= 1`).
    pub fn new(k: u32) -> Self {
        Self {
            k: k.max(1),
            consecutive: 0,
            count: 0,
            last_ns: 0,
        }
    }

    /// Records one tick; `overran` if the previous tick's work ended after
    /// this tick's deadline. Returns true while `k` consecutive overruns stand.
    pub fn record(&mut self, overran: bool, now_ns: u64) -> bool {
        if overran {
            self.count += 1;
            self.last_ns = now_ns;
            self.consecutive = self.consecutive.saturating_add(1);
        } else {
            self.consecutive = 0;
        }
        self.tripped()
    }

    /// True while the last `k` ticks all overran.
    pub fn tripped(&self) -> bool {
        self.consecutive >= self.k
    }

    /// Current run of consecutive overruns.
    pub fn consecutive(&self) -> u32 {
        self.consecutive
    }
}

/// One wake-up of the [`PeriodicTimer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// Tick index since start.
    pub tick: u64,
    /// The absolute deadline this tick was scheduled for, ns.
    pub deadline_ns: u64,
    /// Actual wake-up time, ns.
    pub woke_ns: u64,
    /// `woke_ns - deadline_ns` (0 if the timer was already late).
    pub latency_ns: u64,
    /// The previous tick's work ended after this deadline.
    pub overran: bool,
    /// Deadlines skipped because the loop fell more than a period behind.
    pub skipped: u32,
}

/// Fixed-period timer on absolute `CLOCK_MONOTONIC` deadlines.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    period_ns: u64,
    next_ns: u64,
    tick: u64,
}

impl PeriodicTimer {
    /// Starts a timer whose first deadline is one period from now.
    pub fn new(period_ns: u64) -> Self {
        Self::starting_at(period_ns, monotonic_ns() + period_ns)
    }

    /// Starts a timer with an explicit first deadline.
    pub fn starting_at(period_ns: u64, first_deadline_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            next_ns: first_deadline_ns,
            tick: 0,
        }
    }

    /// Period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Sleeps to the next deadline and reports the wake-up. If the caller is
    /// already past the deadline, it returns at once with `overran`; if more
    /// than a whole period late, missed deadlines are skipped (counted) so the
    /// loop keeps its phase instead of bursting.
    pub fn wait(&mut self) -> Wake {
        let before = monotonic_ns();
        let deadline = self.next_ns;
        let overran = before > deadline;
        if !overran {
            sleep_until_ns(deadline);
        }
        let woke = monotonic_ns();
        let mut skipped = 0u32;
        self.next_ns = deadline + self.period_ns;
        while self.next_ns <= woke {
            self.next_ns += self.period_ns;
            skipped = skipped.saturating_add(1);
        }
        let w = Wake {
            tick: self.tick,
            deadline_ns: deadline,
            woke_ns: woke,
            latency_ns: woke.saturating_sub(deadline),
            overran,
            skipped,
        };
        self.tick += 1;
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_latency_request_writes_one_native_s32_and_names_a_bad_path() {
        let (dir, path) = crate::test_support::dir_with_file("cpu_dma_latency", b"");
        let held = CpuLatencyRequest::hold_at(&path, 20).unwrap();
        assert_eq!(held.max_us(), 20);
        assert_eq!(std::fs::read(&path).unwrap(), 20i32.to_ne_bytes());
        drop(held);

        let missing = dir.path().join("absent");
        let e = CpuLatencyRequest::hold_at(&missing, 0).unwrap_err();
        assert!(matches!(e, CpuLatencyError::Write { max_us: 0, .. }));
        assert!(e.to_string().contains("absent"), "{e}");
        // Never creates the file: the request exists only where the kernel offers it.
        assert!(!missing.exists());

        let e = CpuLatencyRequest::hold_at(&path, u32::MAX).unwrap_err();
        assert!(matches!(e, CpuLatencyError::TooLarge { .. }), "{e}");
    }

    #[test]
    fn require_realtime_names_each_refusal() {
        let (dir, latency) = crate::test_support::dir_with_file("cpu_dma_latency", b"");
        let none = RtPolicy {
            fifo_priority: 0,
            cpu: None,
            mlockall: false,
        };
        // Nothing asked for: nothing refused; a writable request file is held and released.
        require_realtime(&none, &none, Some(0), &latency).unwrap();
        // A CPU no machine here has, and no latency request file.
        let far = RtPolicy {
            cpu: Some(1023),
            ..none
        };
        let e = require_realtime(&none, &far, Some(5), &dir.path().join("absent")).unwrap_err();
        assert_eq!(e.refused.len(), 2, "{e}");
        let text = e.to_string();
        for part in [
            "realtime.require = true",
            "pinning the perception task to CPU 1023 (realtime.perception.cpu)",
            "latency request of 5 us (realtime.cpu_latency_max_us)",
            "absent",
        ] {
            assert!(text.contains(part), "{part:?} not in: {text}");
        }
        // SCHED_FIFO: refused or granted depends on this machine's
        // privileges; a refusal is named with the key that asked for it.
        let fifo = RtPolicy {
            fifo_priority: 10,
            ..none
        };
        if let Err(e) = require_realtime(&fifo, &none, None, &latency) {
            assert!(
                e.to_string().contains(
                    "SCHED_FIFO priority 10 for the control task (realtime.control.fifo_priority)"
                ),
                "{e}"
            );
        }
    }

    #[test]
    fn overrun_monitor_trips_after_k_consecutive() {
        let mut m = OverrunMonitor::new(3);
        assert!(!m.record(true, 10));
        assert!(!m.record(true, 20));
        assert!(!m.record(false, 30));
        assert!(!m.record(true, 40));
        assert!(!m.record(true, 50));
        assert!(m.record(true, 60));
        assert_eq!(m.count, 5);
        assert_eq!(m.last_ns, 60);
        assert!(!m.record(false, 70));
    }

    #[test]
    fn timer_keeps_absolute_phase() {
        let period = 2_000_000;
        let start = monotonic_ns() + period;
        let mut t = PeriodicTimer::starting_at(period, start);
        let mut next = start;
        for _ in 0..5 {
            let w = t.wait();
            // On the absolute grid; a wake-up later than a whole period
            // (a loaded machine) skips deadlines but never shifts the phase.
            assert_eq!(w.deadline_ns, next, "{w:?}");
            assert_eq!((w.deadline_ns - start) % period, 0, "{w:?}");
            assert!(w.woke_ns >= w.deadline_ns);
            next = w.deadline_ns + (1 + u64::from(w.skipped)) * period;
        }
    }

    #[test]
    fn timer_reports_overrun_and_skips() {
        let period = 1_000_000;
        let mut t = PeriodicTimer::starting_at(period, monotonic_ns() + period);
        t.wait();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let w = t.wait();
        assert!(w.overran);
        assert!(w.skipped >= 2, "{w:?}");
        // Phase kept: the next deadline is on the original grid.
        let w2 = t.wait();
        assert_eq!((w2.deadline_ns - w.deadline_ns) % period, 0);
    }

    #[test]
    fn apply_realtime_never_fails() {
        // Whatever this machine permits, the call returns and reports it.
        let g = apply_realtime(
            &RtPolicy {
                fifo_priority: 0,
                cpu: Some(0),
                mlockall: false,
            },
            "test",
        );
        assert!(!g.fifo && !g.mlocked);
    }

    /// CPUs the calling thread may run on.
    fn affinity() -> Vec<usize> {
        // SAFETY: cpu_set_t is plain data, written by the kernel.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(
                libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set),
                0
            );
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect()
        }
    }

    #[test]
    fn threads_started_on_a_pinned_loader_inherit_its_cpu() {
        let allowed = affinity();
        let cpu = *allowed.last().unwrap();
        let (own, child) = on_cpu(Some(cpu), "test loader", || {
            let child = std::thread::spawn(affinity).join().unwrap();
            (affinity(), child)
        });
        assert_eq!(own, [cpu]);
        assert_eq!(child, [cpu], "a worker started by the loader keeps its pin");
        // The caller is untouched, and `None` pins nothing.
        assert_eq!(affinity(), allowed);
        assert_eq!(on_cpu(None, "test", affinity), allowed);
        assert_eq!(on_cpu(None, "test", || 7), 7);
    }
}
