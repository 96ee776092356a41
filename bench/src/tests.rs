//! Unit tests of the bench harness.

use crate::machine::{interrupt_delta, parse_cpu_interrupts, vector_flags};
use crate::stats::{histogram_1us, Stats};
use crate::steps::{control_steps, input_sets, step, RETIMED_STEPS, RUNS_PER_STEP};
use crate::Granted;
use crate::{BenchError, Config};
use neat_control::{ControlInput, ControllerOptions, NeatController};

#[test]
fn nearest_rank_percentiles() {
    let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
    let s = Stats::of(&mut v);
    assert_eq!(
        (s.min, s.p50, s.p99, s.p999, s.max),
        (1.0, 50.0, 99.0, 100.0, 100.0)
    );
    assert_eq!(Stats::of(&mut []).max, 0.0);
    // Even count: the lower middle sample, as `neat-rt run` reports it.
    let s = Stats::of(&mut [4.0, 1.0, 3.0, 2.0]);
    assert_eq!((s.min, s.p50, s.p99, s.max), (1.0, 2.0, 4.0, 4.0));
    let run = neat_runtime::stats::percentiles(&[4, 1, 3, 2]);
    assert_eq!(run[1] as f64, s.p50);
}

#[test]
fn options_out_of_bounds_are_named() {
    let ok = Config::new("none".into());
    for (cfg, name) in [
        (
            Config {
                frames: 0,
                ..ok.clone()
            },
            "--frames 0: must be in 1..=1000000",
        ),
        (
            Config {
                periods: 100_000_001,
                ..ok.clone()
            },
            "--periods 100000001",
        ),
        (
            Config {
                period_us: 0,
                ..ok.clone()
            },
            "--period-us 0",
        ),
        (
            Config {
                control_cpu: 4096,
                ..ok.clone()
            },
            "--control-cpu 4096 does not exist",
        ),
        (
            Config {
                load_cpu: Some(4096),
                ..ok.clone()
            },
            "--load-cpu 4096 does not exist",
        ),
    ] {
        let e = crate::run(&cfg).err().expect("accepted");
        assert!(e.to_string().starts_with(name), "{e}");
        assert!(matches!(
            e,
            BenchError::OutOfRange { .. } | BenchError::NoSuchCpu { .. }
        ));
    }
    // Checked before anything loads: the model directory is never read.
    assert!(matches!(
        crate::run(&ok).err(),
        Some(BenchError::Perception(_))
    ));
}

#[test]
fn controller_steps_do_not_allocate() {
    let sets = input_sets();
    let mut ctl = NeatController::new(
        &neat_models::ControllerConfig::default(),
        ControllerOptions::default(),
    );
    let r = control_steps(
        &mut ctl,
        &sets,
        20_000,
        0,
        Granted {
            fifo: false,
            mlocked: false,
            pinned: false,
        },
    )
    .unwrap();
    assert_eq!(r.allocations, 0);
    assert_eq!(r.steps, 20_000);
    assert_eq!(r.runs_per_step, RUNS_PER_STEP);
    assert!(r.step_fastest_run_us.max <= r.step_us.max);
    assert!(r.step_fastest_run_us.p50 <= r.step_us.p50);
    // The kept steps are the slowest by fastest run, slowest first, and
    // their record matches the per-step numbers.
    let kept = &r.slowest_steps_retimed;
    assert_eq!(kept.len(), RETIMED_STEPS);
    assert_eq!(kept[0].fastest_of_runs_us, r.step_fastest_run_us.max);
    assert!(kept
        .windows(2)
        .all(|w| w[0].fastest_of_runs_us >= w[1].fastest_of_runs_us));
    for s in kept {
        assert!(s.fastest_of_runs_us <= s.first_run_us);
        assert!(s.retimed_fastest_us <= s.retimed_p50_us);
        assert!(s.retimed_fastest_us > 0.0);
        assert_eq!(s.input_set, s.step % sets.len());
    }
    assert_eq!(
        r.retimed_fastest_max_us,
        kept.iter()
            .map(|s| s.retimed_fastest_us)
            .fold(0.0, f64::max)
    );
}

#[test]
fn repeated_step_runs_leave_the_controller_as_one_run_would() {
    // The repeats restore the state from before the step: after the timed
    // steps the controller must be where single steps take it.
    let sets = input_sets();
    let cfg = neat_models::ControllerConfig::default();
    let mut timed = NeatController::new(&cfg, ControllerOptions::default());
    let mut plain = NeatController::new(&cfg, ControllerOptions::default());
    let granted = Granted {
        fifo: false,
        mlocked: false,
        pinned: false,
    };
    control_steps(&mut timed, &sets, 3000, 0, granted).unwrap();
    // Same sequence as `control_steps`: its warm-up, then the timed steps.
    for set in sets.iter().cycle().take(10_000) {
        step(&mut plain, set).unwrap();
    }
    for k in 0..3000 {
        step(&mut plain, &sets[k % sets.len()]).unwrap();
    }
    for set in sets.iter().take(50) {
        let input = ControlInput {
            waypoints_m: &set.0,
            speed_mps: set.1,
            target_m: set.2,
            red_light: set.3,
        };
        assert_eq!(timed.step(&input).unwrap(), plain.step(&input).unwrap());
    }
}

#[test]
fn interrupts_of_one_cpu_by_row() {
    let before = "           CPU0       CPU1\n  \
         1:          9          0   IO-APIC    1-edge      i8042\n \
        LOC:    1000    2000   Local timer interrupts\n \
        ERR:          0\n \
        TLB:       5       7   TLB shootdowns\n";
    let after = before.replace("1000", "1013").replace("    7 ", "    9 ");
    let (b0, a0) = (
        parse_cpu_interrupts(before, 0),
        parse_cpu_interrupts(&after, 0),
    );
    assert_eq!(b0.get("LOC"), Some(&1000));
    assert_eq!(b0.get("1"), Some(&9));
    assert_eq!(b0.get("ERR"), Some(&0));
    let d0 = interrupt_delta(&b0, &a0);
    assert_eq!(
        d0.into_iter().collect::<Vec<_>>(),
        [("LOC".to_string(), 13)]
    );
    let d1 = interrupt_delta(
        &parse_cpu_interrupts(before, 1),
        &parse_cpu_interrupts(&after, 1),
    );
    assert_eq!(d1.into_iter().collect::<Vec<_>>(), [("TLB".to_string(), 2)]);
    // ERR has no CPU1 column; an absent CPU gives nothing.
    assert!(!parse_cpu_interrupts(before, 1).contains_key("ERR"));
    assert!(parse_cpu_interrupts(before, 2).is_empty());
}

#[test]
fn one_microsecond_buckets() {
    let h = histogram_1us(&[0.2, 12.9, 12.1, 13.0, 250.5]);
    assert_eq!(h, vec![[0, 1], [12, 2], [13, 1], [250, 1]]);
}

#[test]
fn vector_flags_of_x86_and_arm_cpuinfo() {
    let x86 = "processor\t: 0\nflags\t\t: fpu sse4_2 avx2 fma avx512f amx_bf16 popcnt\n";
    assert_eq!(
        vector_flags(x86),
        ["amx_bf16", "avx2", "avx512f", "fma", "sse4_2"]
    );
    let arm = "processor\t: 0\nFeatures\t: fp asimd evtstrm asimdhp asimddp sve i8mm bf16\n";
    assert_eq!(
        vector_flags(arm),
        ["asimd", "asimddp", "asimdhp", "bf16", "i8mm", "sve"]
    );
    assert!(vector_flags("no flags here").is_empty());
}
