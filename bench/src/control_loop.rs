//! the timed control loop on the pinned control thread, and
//! the control thread itself.

use crate::load::perception_load;
use crate::machine::{cpu_interrupts, interrupt_delta, steal_ms};
use crate::stats::{histogram_1us, Stats};
use crate::steps::{step, InputSet};
use crate::{BenchError, Config, LoadKind, Result};
use crate::{ControlLoop, Granted, LoadReport};
use neat_alloc_counter::{allocations_here, set_counting};
use neat_control::NeatController;
use neat_runtime::rt::{apply_realtime, CpuLatencyRequest, PeriodicTimer, RtPolicy};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

struct LoopSamples {
    wake_us: Vec<f64>,
    step_us: Vec<f64>,
    overruns: u64,
    skipped: u64,
    alloc_total: u64,
    alloc_max: u64,
    interrupts: BTreeMap<String, u64>,
}

/// The timed control loop on the calling (already configured) thread.
fn control_loop(
    ctl: &mut NeatController,
    sets: &[InputSet],
    periods: usize,
    period_us: u64,
    cpu: usize,
) -> Result<LoopSamples> {
    let mut s = LoopSamples {
        wake_us: Vec::with_capacity(periods),
        step_us: Vec::with_capacity(periods),
        overruns: 0,
        skipped: 0,
        alloc_total: 0,
        alloc_max: 0,
        interrupts: BTreeMap::new(),
    };
    let mut timer = PeriodicTimer::new(period_us * 1000);
    // Warm-up periods (page faults, caches), not recorded.
    for set in sets.iter().take(20) {
        timer.wait();
        step(ctl, set)?;
    }
    let irq0 = cpu_interrupts(cpu);
    set_counting(true);
    for k in 0..periods {
        let wake = timer.wait();
        let a0 = allocations_here();
        let t0 = Instant::now();
        step(ctl, &sets[k % sets.len()])?;
        let dt = t0.elapsed();
        s.wake_us.push(wake.latency_ns as f64 / 1e3);
        s.step_us.push(dt.as_nanos() as f64 / 1e3);
        s.overruns += u64::from(wake.overran);
        s.skipped += u64::from(wake.skipped);
        let a = allocations_here() - a0;
        s.alloc_total += a;
        s.alloc_max = s.alloc_max.max(a);
    }
    set_counting(false);
    s.interrupts = interrupt_delta(&irq0, &cpu_interrupts(cpu));
    Ok(s)
}

/// Spawns the control thread (pinned, FIFO when permitted) and runs `f` on it.
pub(crate) fn on_control_thread<T: Send>(
    cfg: &Config,
    f: impl FnOnce(Granted) -> Result<T> + Send,
) -> Result<T> {
    let policy = RtPolicy {
        fifo_priority: cfg.fifo_priority,
        cpu: Some(cfg.control_cpu),
        mlockall: true,
    };
    std::thread::scope(|sc| {
        std::thread::Builder::new()
            .name("neat-bench-control".into())
            .spawn_scoped(sc, move || {
                let g = apply_realtime(&policy, "bench-control");
                f(g.into())
            })
            .map_err(|source| BenchError::Spawn {
                thread: "control",
                source,
            })?
            .join()
            .map_err(|_| BenchError::Panicked("control"))?
    })
}

pub(crate) fn timed_loop(
    cfg: &Config,
    controller: &mut NeatController,
    sets: &[InputSet],
    load_cpu: usize,
) -> Result<(ControlLoop, Vec<f64>)> {
    let stop = AtomicBool::new(false);
    let ready = AtomicBool::new(false);
    let mut load_times: Vec<f64> = Vec::with_capacity(1 << 16);
    // The runtime's own request, at 0 us as cyclictest holds it.
    let dma = CpuLatencyRequest::hold(0).ok();
    let steal0 = steal_ms(cfg.control_cpu);
    let (periods, period_us, cpu) = (cfg.periods, cfg.period_us, cfg.control_cpu);
    let (samples, granted, load_frames) = std::thread::scope(|sc| -> Result<_> {
        let loader = if cfg.load == LoadKind::Model {
            let (stop, ready, times) = (&stop, &ready, &mut load_times);
            let model = cfg.model.as_path();
            let h = std::thread::Builder::new()
                .name("neat-bench-load".into())
                .spawn_scoped(sc, move || {
                    perception_load(model, Some(load_cpu), stop, ready, times)
                })
                .map_err(|source| BenchError::Spawn {
                    thread: "load",
                    source,
                })?;
            // Let the load reach steady state (plans warm) before timing.
            wait_ready(ready, &h)?;
            Some(h)
        } else {
            None
        };
        let res = on_control_thread(cfg, move |g| {
            control_loop(controller, sets, periods, period_us, cpu).map(|s| (s, g))
        });
        stop.store(true, Ordering::Relaxed);
        let frames = match loader {
            Some(h) => h.join().map_err(|_| BenchError::Panicked("load"))??,
            None => 0,
        };
        let (s, g) = res?;
        Ok((s, g, frames))
    })?;
    let LoopSamples {
        mut wake_us,
        mut step_us,
        overruns,
        skipped,
        alloc_total,
        alloc_max,
        interrupts,
    } = samples;
    let raw = wake_us.clone();
    let l = ControlLoop {
        periods,
        period_us,
        cpu_dma_latency_zero: dma.is_some(),
        steal_ms: steal0.zip(steal_ms(cfg.control_cpu)).map(|(a, b)| b - a),
        cpu: cfg.control_cpu,
        rt: granted,
        wakeup_histogram_us: histogram_1us(&wake_us),
        wakeup_us: Stats::of(&mut wake_us),
        control_cpu_interrupts: interrupts,
        step_us: Stats::of(&mut step_us),
        overruns,
        skipped_deadlines: skipped,
        allocations_total: alloc_total,
        allocations_max_per_tick: alloc_max,
        load: LoadReport {
            kind: cfg.load,
            cpu: (cfg.load == LoadKind::Model).then_some(load_cpu),
            frames: load_frames,
            frame_ms: Stats::of(&mut load_times),
        },
    };
    Ok((l, raw))
}

/// Waits until the load thread has run its first frame (or has ended).
pub(crate) fn wait_ready(
    ready: &AtomicBool,
    h: &std::thread::ScopedJoinHandle<'_, Result<usize>>,
) -> Result<()> {
    while !ready.load(Ordering::Relaxed) {
        if h.is_finished() {
            return Err(BenchError::LoadEnded);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}
