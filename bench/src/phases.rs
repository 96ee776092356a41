//! The phases in order, one report.

use crate::control_loop::{on_control_thread, timed_loop};
use crate::machine::{cpu_model, cpu_vector_flags, cpu_vendor, kernel, load_average, logical_cpus};
use crate::stats::Stats;
use crate::steps::{control_steps, input_sets};
use crate::{Baseline, Machine, Report};
use crate::{BenchError, Config, Result};
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_perception::{
    CameraFrame, FrameSource, Perception, PerceptionOptions, PlanStart, SyntheticSource,
};
use std::time::{Duration, Instant};

impl Config {
    /// Checks the counts, the period and the cores; returns the load core.
    /// Each count sizes a sample buffer allocated up front: bounded here.
    pub fn check(&self) -> Result<usize> {
        for (option, n, max) in [
            ("--frames", self.frames, 1_000_000),
            ("--warmup", self.warmup, 1_000_000),
            ("--control-steps", self.control_steps, 100_000_000),
            ("--periods", self.periods, 100_000_000),
        ] {
            let min = usize::from(option == "--frames");
            if n > max || n < min {
                return Err(BenchError::OutOfRange {
                    option,
                    value: n as u64,
                    range: format!("{min}..={max}"),
                });
            }
        }
        if !(1..=1_000_000).contains(&self.period_us) {
            return Err(BenchError::OutOfRange {
                option: "--period-us",
                value: self.period_us,
                range: "1..=1000000 (1 s)".into(),
            });
        }
        let cpus = logical_cpus();
        let load_cpu = self.load_cpu.unwrap_or((self.control_cpu + 1) % cpus);
        for (option, cpu) in [
            ("--control-cpu", self.control_cpu),
            ("--load-cpu", load_cpu),
        ] {
            if cpu >= cpus {
                return Err(BenchError::NoSuchCpu { option, cpu, cpus });
            }
        }
        Ok(load_cpu)
    }
}

/// A finished bench: the report and the wake-up latencies it was made of.
pub struct Outcome {
    /// The report (`neat-rt bench --json` prints it).
    pub report: Report,
    /// Every control-loop wake-up latency, us, in period order (empty
    /// without a control loop).
    pub wakeup_us: Vec<f64>,
}

/// Runs the phases of `cfg` in order (frames, control steps, control loop).
pub fn run(cfg: &Config) -> Result<Outcome> {
    let load_cpu = cfg.check()?;
    if (cfg.control_steps > 0 || cfg.periods > 0) && !neat_alloc_counter::is_installed() {
        return Err(BenchError::NoAllocationCounter);
    }
    let cpus = logical_cpus();
    let load_start = load_average();
    let mut perception = Perception::load_tuned(
        &cfg.model,
        PerceptionOptions {
            threads: cfg.threads,
            plan_start: PlanStart::Warm,
        },
    )?;
    let ctrl_cfg = perception.config().controller;
    let mut controller = NeatController::new(&ctrl_cfg, ControllerOptions::default());
    let mut source = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let n = cfg.frames;
    let mut base = match &cfg.baseline_model {
        Some(dir) => Some(Perception::load(
            dir,
            PerceptionOptions {
                threads: cfg.threads,
                plan_start: PlanStart::Warm,
            },
        )?),
        None => None,
    };
    let mut cols: [Vec<f64>; 6] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut base_cols: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
    for i in 0..cfg.warmup + n {
        source.next_frame(&mut frame)?;
        // Alternate which model runs first so neither always gets the warmer cache.
        let base_out = match base.as_mut() {
            Some(b) if i % 2 == 0 => Some(b.run(&frame)?.timings),
            _ => None,
        };
        let t0 = Instant::now();
        let out = perception.run(&frame)?;
        let c0 = Instant::now();
        controller.step(&ControlInput {
            waypoints_m: &out.waypoints_m[..],
            speed_mps: frame.speed_mps,
            target_m: frame.target_point_m,
            red_light: out.red_light,
        })?;
        let c1 = Instant::now();
        let base_out = match (base.as_mut(), base_out) {
            (Some(b), None) => Some(b.run(&frame)?.timings),
            (_, done) => done,
        };
        if i < cfg.warmup {
            continue;
        }
        let t = out.timings;
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        if let Some(bt) = base_out {
            base_cols[0].push(ms(bt.encoder));
            base_cols[1].push(ms(bt.field));
            base_cols[2].push(ms(bt.total()));
        }
        cols[0].push(ms(c1 - t0));
        cols[1].push(ms(t.preprocess));
        cols[2].push(ms(t.encoder));
        cols[3].push(ms(t.field));
        cols[4].push(ms(t.decode));
        cols[5].push((c1 - c0).as_secs_f64() * 1e6);
    }

    let sets = input_sets();
    let steps = if cfg.control_steps > 0 {
        let ctl = &mut controller;
        let sets = &sets;
        let (n, cpu) = (cfg.control_steps, cfg.control_cpu);
        Some(on_control_thread(cfg, move |g| {
            control_steps(ctl, sets, n, cpu, g)
        })?)
    } else {
        None
    };

    let (control_loop, wake_us) = if cfg.periods > 0 {
        let (l, w) = timed_loop(cfg, &mut controller, &sets, load_cpu)?;
        (Some(l), w)
    } else {
        (None, Vec::new())
    };

    let [mut f, mut p, mut e, mut fi, mut d, mut c] = cols;
    let baseline = cfg.baseline_model.as_ref().map(|dir| {
        let [mut be, mut bf, mut bt] = base_cols;
        // The model's own perception frame (without the control step) for the ratio.
        let mut own: Vec<f64> = (0..p.len()).map(|k| p[k] + e[k] + fi[k] + d[k]).collect();
        let (bf, own_field) = (Stats::of(&mut bf), Stats::of(&mut fi.clone()));
        let (bt, own_frame) = (Stats::of(&mut bt), Stats::of(&mut own));
        Baseline {
            model: dir.display().to_string(),
            encoder_ms: Stats::of(&mut be),
            field_ratio_p50: bf.p50 / own_field.p50,
            field_ratio_min: bf.min / own_field.min,
            frame_ratio_p50: bt.p50 / own_frame.p50,
            field_ms: bf,
            frame_ms: bt,
        }
    });
    let report = Report {
        frames: n,
        threads: cfg.threads,
        encoder_mode: format!("{:?}", perception.encoder_mode()).to_lowercase(),
        encoder_workers: perception.encoder_workers(),
        precision: perception.manifest().precision.to_string(),
        kernels: perception.kernel_uses(),
        tuning: perception.tuning().clone(),
        cpu: cpu_model(),
        model: cfg.model.display().to_string(),
        machine: Machine {
            arch: std::env::consts::ARCH,
            vendor: cpu_vendor(),
            cpu: cpu_model(),
            cpu_flags: cpu_vector_flags(),
            tract: neat_perception::TractMachine::detect(),
            logical_cpus: cpus,
            kernel: kernel(),
            load_average_start: load_start,
            load_average_end: load_average(),
        },
        frame_ms: Stats::of(&mut f),
        preprocess_ms: Stats::of(&mut p),
        encoder_ms: Stats::of(&mut e),
        field_ms: Stats::of(&mut fi),
        decode_ms: Stats::of(&mut d),
        control_us: Stats::of(&mut c),
        baseline,
        control_steps: steps,
        control_loop,
    };
    Ok(Outcome {
        report,
        wakeup_us: wake_us,
    })
}
