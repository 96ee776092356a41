//! `neat-rt bench`: its phases in order, one report.

#[allow(unused_imports)]
use super::*;

/// The phases of `neat-rt bench` in order (frames, control steps, control
/// loop), one report.
pub(super) fn run_phases(args: Args) -> anyhow::Result<()> {
    // Each count sizes a sample buffer allocated up front: bounded here.
    for (option, n, max) in [
        ("--frames", args.frames, 1_000_000),
        ("--warmup", args.warmup, 1_000_000),
        ("--control-steps", args.control_steps, 100_000_000),
        ("--periods", args.periods, 100_000_000),
    ] {
        if n > max || (option == "--frames" && n == 0) {
            bail!(
                "{option} {n}: must be in {}..={max}",
                usize::from(option == "--frames")
            );
        }
    }
    if !(1..=1_000_000).contains(&args.period_us) {
        bail!(
            "--period-us {}: must be in 1..=1000000 (1 s)",
            args.period_us
        );
    }
    let cpus = logical_cpus();
    if args.control_cpu >= cpus {
        bail!(
            "--control-cpu {} does not exist ({cpus} logical CPUs)",
            args.control_cpu
        );
    }
    let load_cpu = args.load_cpu.unwrap_or((args.control_cpu + 1) % cpus);
    if load_cpu >= cpus {
        bail!("--load-cpu {load_cpu} does not exist ({cpus} logical CPUs)");
    }
    if let Some(secs) = args.load_seconds {
        let load_for = crate::cli::args::duration_s("--load-seconds", secs)?;
        return load_only(&args.model, load_cpu, load_for);
    }
    let load_start = load_average();
    let mut perception = Perception::load(
        &args.model,
        PerceptionOptions {
            threads: args.threads,
            plan_start: PlanStart::Warm,
        },
    )?;
    let ctrl_cfg = perception.config().controller;
    let mut controller = NeatController::new(&ctrl_cfg, ControllerOptions::default());
    let mut source = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let n = args.frames;
    let mut base = match &args.baseline_model {
        Some(dir) => Some(Perception::load(
            dir,
            PerceptionOptions {
                threads: args.threads,
                plan_start: PlanStart::Warm,
            },
        )?),
        None => None,
    };
    let mut cols: [Vec<f64>; 6] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut base_cols: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
    for i in 0..args.warmup + n {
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
        if i < args.warmup {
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
    let steps = if args.control_steps > 0 {
        let ctl = &mut controller;
        let sets = &sets;
        let (n, cpu) = (args.control_steps, args.control_cpu);
        Some(on_control_thread(&args, move |g| {
            control_steps(ctl, sets, n, cpu, g)
        })?)
    } else {
        None
    };

    let (control_loop, wake_us) = if args.periods > 0 {
        let (l, w) = timed_loop(&args, &mut controller, &sets, load_cpu)?;
        (Some(l), w)
    } else {
        (None, Vec::new())
    };

    let [mut f, mut p, mut e, mut fi, mut d, mut c] = cols;
    let baseline = args.baseline_model.as_ref().map(|dir| {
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
        threads: args.threads,
        encoder_mode: format!("{:?}", perception.encoder_mode()).to_lowercase(),
        encoder_workers: perception.encoder_workers(),
        kernels: perception.kernel_uses(),
        cpu: cpu_model(),
        model: args.model.display().to_string(),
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
    if let (Some(png), Some(cl)) = (&args.png, &report.control_loop) {
        latency_png(&wake_us, cl, png)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}
