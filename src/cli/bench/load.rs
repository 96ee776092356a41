//! `neat-rt bench`: the network as background load on another core.

#[allow(unused_imports)]
use super::*;

/// Runs perception frame after frame until `stop`, recording frame times (ms)
/// into `times` (preallocated; frames beyond its capacity are counted only).
/// The network is loaded here, after pinning, so that every thread it starts
/// (the split encoder's worker, tract's executor) inherits the pin and the
/// load stays on `cpu`; `ready` is set after the first frame.
pub(super) fn perception_load(
    model: &Path,
    cpu: Option<usize>,
    stop: &AtomicBool,
    ready: &AtomicBool,
    times: &mut Vec<f64>,
) -> anyhow::Result<usize> {
    if let Some(cpu) = cpu {
        apply_realtime(
            &RtPolicy {
                fifo_priority: 0,
                cpu: Some(cpu),
                mlockall: false,
            },
            "bench-load",
        );
    }
    let mut perception = Perception::load(
        model,
        PerceptionOptions {
            threads: 1,
            plan_start: PlanStart::Warm,
        },
    )?;
    let mut source = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let mut n = 0usize;
    while !stop.load(Ordering::Relaxed) {
        source.next_frame(&mut frame)?;
        let t0 = Instant::now();
        perception.run(&frame)?;
        ready.store(true, Ordering::Relaxed);
        if times.len() < times.capacity() {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        n += 1;
    }
    Ok(n)
}

pub(super) fn load_only(model: &Path, cpu: usize, load_for: Duration) -> anyhow::Result<()> {
    let stop = AtomicBool::new(false);
    let ready = AtomicBool::new(false);
    let mut times = Vec::with_capacity(1 << 16);
    let frames = std::thread::scope(|sc| -> anyhow::Result<usize> {
        let (stop_ref, ready_ref, t) = (&stop, &ready, &mut times);
        let h = sc.spawn(move || perception_load(model, Some(cpu), stop_ref, ready_ref, t));
        if let Err(e) = wait_ready(&ready, &h) {
            return match h.join() {
                Ok(Err(load_err)) => Err(load_err),
                _ => Err(e),
            };
        }
        // Scripts wait for this line before timing anything against the load.
        let secs = load_for.as_secs_f64();
        eprintln!("neat-rt bench: load running on cpu {cpu} for {secs} s");
        std::thread::sleep(load_for);
        stop.store(true, Ordering::Relaxed);
        h.join()
            .map_err(|_| anyhow::anyhow!("load thread panicked"))?
    })?;
    let r = LoadReport {
        kind: LoadKind::Model,
        cpu: Some(cpu),
        frames,
        frame_ms: Stats::of(&mut times),
    };
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}
