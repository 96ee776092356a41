//! `neat-rt bench`: the timed control loop on the pinned control thread, and
//! the control thread itself.

#[allow(unused_imports)]
use super::*;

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
    sets: &[(Waypoints, f32, [f32; 2], bool)],
    periods: usize,
    period_us: u64,
    cpu: usize,
) -> anyhow::Result<LoopSamples> {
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
    count_allocations(true);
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
    count_allocations(false);
    s.interrupts = interrupt_delta(&irq0, &cpu_interrupts(cpu));
    Ok(s)
}

/// Spawns the control thread (pinned, FIFO when permitted) and runs `f` on it.
pub(super) fn on_control_thread<T: Send>(
    args: &Args,
    f: impl FnOnce(Granted) -> anyhow::Result<T> + Send,
) -> anyhow::Result<T> {
    let policy = RtPolicy {
        fifo_priority: args.fifo_priority,
        cpu: Some(args.control_cpu),
        mlockall: true,
    };
    std::thread::scope(|sc| {
        std::thread::Builder::new()
            .name("neat-bench-control".into())
            .spawn_scoped(sc, move || {
                let g = apply_realtime(&policy, "bench-control");
                f(g.into())
            })
            .context("spawning the control thread")?
            .join()
            .map_err(|_| anyhow::anyhow!("control thread panicked"))?
    })
}

pub(super) fn timed_loop(
    args: &Args,
    controller: &mut NeatController,
    sets: &[(Waypoints, f32, [f32; 2], bool)],
    load_cpu: usize,
) -> anyhow::Result<(ControlLoop, Vec<f64>)> {
    let stop = AtomicBool::new(false);
    let ready = AtomicBool::new(false);
    let mut load_times: Vec<f64> = Vec::with_capacity(1 << 16);
    // The runtime's own request, at 0 us as cyclictest holds it.
    let dma = CpuLatencyRequest::hold(0).ok();
    let steal0 = steal_ms(args.control_cpu);
    let (periods, period_us, cpu) = (args.periods, args.period_us, args.control_cpu);
    let (samples, granted, load_frames) = std::thread::scope(|sc| -> anyhow::Result<_> {
        let loader = if args.load == LoadKind::Model {
            let (stop, ready, times) = (&stop, &ready, &mut load_times);
            let model = args.model.as_path();
            let h = std::thread::Builder::new()
                .name("neat-bench-load".into())
                .spawn_scoped(sc, move || {
                    perception_load(model, Some(load_cpu), stop, ready, times)
                })
                .context("spawning the load thread")?;
            // Let the load reach steady state (plans warm) before timing.
            wait_ready(ready, &h)?;
            Some(h)
        } else {
            None
        };
        let res = on_control_thread(args, move |g| {
            control_loop(controller, sets, periods, period_us, cpu).map(|s| (s, g))
        });
        stop.store(true, Ordering::Relaxed);
        let frames = match loader {
            Some(h) => h
                .join()
                .map_err(|_| anyhow::anyhow!("load thread panicked"))??,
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
        steal_ms: steal0.zip(steal_ms(args.control_cpu)).map(|(a, b)| b - a),
        cpu: args.control_cpu,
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
            kind: args.load,
            cpu: (args.load == LoadKind::Model).then_some(load_cpu),
            frames: load_frames,
            frame_ms: Stats::of(&mut load_times),
        },
    };
    Ok((l, raw))
}

/// Waits until the load thread has run its first frame (or has ended).
pub(super) fn wait_ready(
    ready: &AtomicBool,
    h: &std::thread::ScopedJoinHandle<'_, anyhow::Result<usize>>,
) -> anyhow::Result<()> {
    while !ready.load(Ordering::Relaxed) {
        if h.is_finished() {
            bail!("the load thread ended before its first frame");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}
