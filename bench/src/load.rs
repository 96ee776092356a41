//! The network as background load on another core.

use crate::control_loop::wait_ready;
use crate::stats::Stats;
use crate::LoadReport;
use crate::{BenchError, Config, LoadKind, Result};
use neat_perception::{
    CameraFrame, FrameSource, Perception, PerceptionOptions, PlanStart, SyntheticSource,
};
use neat_runtime::rt::{apply_realtime, RtPolicy};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Runs perception frame after frame until `stop`, recording frame times (ms)
/// into `times` (preallocated; frames beyond its capacity are counted only).
/// The network is loaded here, after pinning, so that every thread it starts
/// (the split encoder's worker, tract's executor) inherits the pin and the
/// load stays on `cpu`; `ready` is set after the first frame.
pub(crate) fn perception_load(
    model: &Path,
    cpu: Option<usize>,
    stop: &AtomicBool,
    ready: &AtomicBool,
    times: &mut Vec<f64>,
) -> Result<usize> {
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
    let mut perception = Perception::load_tuned(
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

/// Runs only the perception load of `cfg` (its model on its load core) for
/// `load_for` and reports its frames; `running(cpu)` is called once the
/// first frame has run, so a caller can announce the load to a script that
/// times something else against it. The options of `cfg` are checked as by
/// [`crate::run`].
pub fn load_only(
    cfg: &Config,
    load_for: Duration,
    running: impl FnOnce(usize),
) -> Result<LoadReport> {
    let cpu = cfg.check()?;
    let model = cfg.model.as_path();
    let stop = AtomicBool::new(false);
    let ready = AtomicBool::new(false);
    let mut times = Vec::with_capacity(1 << 16);
    let frames = std::thread::scope(|sc| -> Result<usize> {
        let (stop_ref, ready_ref, t) = (&stop, &ready, &mut times);
        let h = sc.spawn(move || perception_load(model, Some(cpu), stop_ref, ready_ref, t));
        if let Err(e) = wait_ready(&ready, &h) {
            return match h.join() {
                Ok(Err(load_err)) => Err(load_err),
                _ => Err(e),
            };
        }
        running(cpu);
        std::thread::sleep(load_for);
        stop.store(true, Ordering::Relaxed);
        h.join().map_err(|_| BenchError::Panicked("load"))?
    })?;
    Ok(LoadReport {
        kind: LoadKind::Model,
        cpu: Some(cpu),
        frames,
        frame_ms: Stats::of(&mut times),
    })
}
