//! Control-loop jitter: wake-up latency (actual wake-up minus absolute
//! deadline) of the real-time task set over N periods, with a CPU-bound
//! perception stand-in busy on the other core and the CAN I/O task running on
//! the in-process virtual bus.
//!
//! `cargo bench -p neat-runtime --bench jitter -- [periods] [period_ms] [fifo_priority]`
//! (defaults: 10000 periods of 5 ms, SCHED_FIFO 80 when permitted).

use neat_runtime::perception::{EgoState, Perceived, PerceptionSource};
use neat_runtime::realtime::{self, RunOptions};
use neat_runtime::rt::RtPolicy;
use neat_runtime::ControlParams;

/// Burns CPU like inference (~20 ms of float work per frame), then returns
/// straight-ahead waypoints.
struct BusyPerception;

impl PerceptionSource for BusyPerception {
    fn perceive(&mut self, _ego: &EgoState) -> Perceived {
        let t0 = std::time::Instant::now();
        let mut acc = 0.0f32;
        let mut buf = vec![1.0f32; 1 << 16];
        while t0.elapsed() < std::time::Duration::from_millis(20) {
            for (i, v) in buf.iter_mut().enumerate() {
                *v = (*v * 1.000_1 + i as f32 * 1e-7).sin();
                acc += *v;
            }
        }
        std::hint::black_box(acc);
        let mut waypoints = neat_models::Waypoints::new();
        for i in 1..=4 {
            let _ = waypoints.push([0.0, -2.0 * i as f32]);
        }
        Perceived::Ok {
            waypoints,
            red_light: false,
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let periods: u64 = args.first().and_then(|v| v.parse().ok()).unwrap_or(10_000);
    let period_ms: u64 = args.get(1).and_then(|v| v.parse().ok()).unwrap_or(5);
    let prio: u8 = args.get(2).and_then(|v| v.parse().ok()).unwrap_or(80);
    let params = ControlParams {
        period_ns: period_ms * 1_000_000,
        max_perception_age_ns: 250_000_000,
        overrun_limit: 1000,
        status_every: 1,
        ..Default::default()
    };
    let opts = RunOptions {
        params,
        controller: neat_models::ControllerConfig::default(),
        rt_control: RtPolicy {
            fifo_priority: prio,
            cpu: Some(0),
            mlockall: true,
        },
        rt_perception: RtPolicy {
            fifo_priority: 0,
            cpu: Some(1),
            mlockall: false,
        },
        // As cyclictest: shallow idle states only while timing.
        cpu_latency_max_us: Some(0),
        perception_min_period_ns: 0,
        perception_watchdog_ns: 10_000_000_000,
        inject_panic: None,
        exit_safe_stop_periods: 3,
        max_ticks: Some(periods),
        telemetry_path: None,
        log_path: None,
        recording: Default::default(),
    };
    let bus = neat_can::VirtualBus::new(1024);
    let s =
        realtime::run(&opts, move || Ok(bus.open(&[], true)), BusyPerception).expect("run failed");
    let [min, p50, p99, p999, max] = s.wake_latency.percentiles();
    println!(
        "jitter: {} periods of {} ms, fifo={} mlocked={} pinned={}, perception frames {}",
        s.wake_latency.count(),
        period_ms,
        s.control.granted.fifo,
        s.control.granted.mlocked,
        s.control.granted.pinned,
        s.perception_frames
    );
    println!(
        "wake-up latency us: min {:.1} p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}; overruns {}",
        min as f64 / 1e3,
        p50 as f64 / 1e3,
        p99 as f64 / 1e3,
        p999 as f64 / 1e3,
        max as f64 / 1e3,
        s.control.overruns
    );
}
