//! `neat-rt demo`: its perception statistics and the scripted driver of the simulated vehicle.

#[allow(unused_imports)]
use super::*;

/// Time in each runtime state, perception latency (capture to result) and age
/// at use, from the telemetry: one latency sample per distinct result, one age
/// sample per tick.
pub(super) fn print_perception_stats(recs: &[neat_runtime::TickRecord], period_ns: u64) {
    let mut ticks_in = [0u64; 4];
    for r in recs {
        if let Some(st) = r.state() {
            ticks_in[st as usize] += 1;
        }
    }
    let s = |n: u64| n as f64 * period_ns as f64 * 1e-9;
    println!(
        "time in state      init {:.1} s, standby {:.1} s, engaged {:.1} s, safe_stop {:.1} s",
        s(ticks_in[0]),
        s(ticks_in[1]),
        s(ticks_in[2]),
        s(ticks_in[3])
    );
    let mut latency_ns: Vec<u64> = Vec::new();
    let mut last_seq = 0;
    for r in recs {
        if r.perception_seq != 0 && r.perception_seq != last_seq {
            latency_ns.push(r.perception_latency_ns);
            last_seq = r.perception_seq;
        }
    }
    let age_ns: Vec<u64> = recs
        .iter()
        .filter(|r| r.perception_seq != 0)
        .map(|r| r.perception_age_ns)
        .collect();
    for (name, v) in [
        ("perception latency", &latency_ns),
        ("perception age", &age_ns),
    ] {
        let [min, p50, p99, _, max] = realtime::percentiles(v);
        println!(
            "{name:<18} ms min {:.1} p50 {:.1} p99 {:.1} max {:.1} ({} samples)",
            min as f64 / 1e6,
            p50 as f64 / 1e6,
            p99 as f64 / 1e6,
            max as f64 / 1e6,
            v.len()
        );
    }
}

/// The demo's driver at the engage button, polled every 5 ms (`k` counts
/// polls): from 1 s on, presses engage while the runtime shows Standby; a
/// press that did not engage within 1 s (the runtime was not healthy yet, and
/// only a rising edge engages) is released for 0.2 s and tried again. While
/// engaged the button is held; in SafeStop it is released, so the runtime
/// drops to Standby once its faults clear, and the driver engages again.
#[derive(Debug, Default)]
pub(super) struct Driver {
    pressed_at: Option<u64>,
    released_until: u64,
}

impl Driver {
    pub(super) fn engage(&mut self, k: u64, shown: Option<neat_can::codec::RuntimeState>) -> bool {
        use neat_can::codec::RuntimeState as S;
        let press = match shown {
            Some(S::Engaged) => true,
            Some(S::Standby) if k >= 200 && k >= self.released_until => match self.pressed_at {
                Some(t) if k - t > 200 => {
                    self.released_until = k + 40;
                    false
                }
                _ => true,
            },
            _ => false,
        };
        if press {
            self.pressed_at.get_or_insert(k);
        } else {
            self.pressed_at = None;
        }
        press
    }
}
