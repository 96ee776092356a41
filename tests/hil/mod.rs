//! The hardware-in-the-loop harness shared by the guest test files
//! (`tests/vcan_hil.rs`, `tests/v4l2_hil.rs`), over real SocketCAN (the
//! kernel's vcan driver, `tests/vm/run.sh`): the real-time runtime
//! (`realtime::run`, the task set of `neat-rt run`) in this process with
//! scripted perception, the simulated vehicle (`neat-plant`'s
//! [`VehicleNode`]) on its own thread polled every 5 ms in real time, and
//! `candump -L` as a child process recording every frame with its kernel
//! receive timestamp. The SIGTERM test runs `neat-rt run --config` as a
//! child process instead, this process being the vehicle.
//!
//! # Reaction time
//!
//! All times are bus times (candump's kernel timestamps, `CLOCK_REALTIME`).
//! Times that never appear on the bus (a perception result's capture or
//! publication, an `ip link` command) are taken on the monotonic clock and
//! mapped to bus time with an offset sampled at the start of the run.
//!
//! The reaction time of a fault is the time from the instant the runtime can
//! know of the fault to the first actuation frame on the bus that shows the
//! safe stop (state `SafeStop`, throttle 0, brake > 0):
//! - frames stop (speed, route target, heartbeat): the last good frame's bus
//!   time plus the configured timeout (`inputs.timeout_cycles` x the DBC cycle
//!   time: 3 x 20 ms, 3 x 100 ms, 3 x 20 ms);
//! - bad frames (CRC corrupted, counter frozen, counter jumps): the bus time
//!   of the first bad frame (the receivers run with
//!   `inputs.max_consecutive_errors = 1`, as the lockstep fault tests, so the
//!   first bad frame is also the detection instant);
//! - driver brake override: the first heartbeat frame carrying the flag, to
//!   the first actuation frame in `Standby` (the driver has the vehicle: the
//!   runtime disengages at once and sends throttle 0; the plant brakes by the
//!   pedal);
//! - perception stalls: the capture time of the last result before the stall
//!   plus `control.max_perception_age_ms` (250 ms);
//! - perception returns NaN: publication of the first NaN result;
//! - interface down: the `ip link set down` command (start); no frame can
//!   reach a down bus, so this one is read from the runtime's telemetry (the
//!   first tick deciding the safe stop) and the bus shows the latched safe
//!   stop once the interface is up again;
//! - SIGTERM: the `kill -TERM` (start).
//!
//! The contract is 2 control periods (2 x 50 ms). The runtime acts at its
//! next tick after the instant above (<= 1 period later) and the CAN I/O task
//! hands the frame to the kernel within 1 ms, so about 1 period is the
//! expected worst case and the second period is the margin for an emulated
//! guest (no bound here is tighter than the contract).
//!
//! Every measured number is written to stderr (uncaptured, so the VM's
//! console log keeps it) on lines starting with `HIL `.
//!
//! # Guest stalls
//!
//! A TCG guest on a loaded host is descheduled for up to hundreds of ms at a
//! time (seen: 100-800 ms, whole guest or one vCPU). The runtime then
//! rightly safe-stops (inputs time out, perception goes stale), which spoils
//! the precondition of a fault test (engaged and healthy until the
//! injection) or a closed-loop run. Such an attempt is discarded and the
//! scenario repeated, at most [`MAX_ATTEMPTS`] times, each discard reported
//! with its numbers; the criterion is objective and taken before the
//! injection only: a silence of the vehicle's 20 ms stream longer than the
//! E2E timeout (the vehicle thread runs at FIFO priority), or in telemetry
//! any runtime fault (late inputs, stale perception, overrun) before it.
//! Nothing after the injection is excused. The runtime's threads keep their
//! configured priorities but are not pinned to cores in these tests, so a
//! stalled vCPU does not hold them.
//!
//! Development without vcan: `NEAT_HIL_TRANSPORT=virtual cargo test --test
//! vcan_hil -- --ignored --test-threads=1` runs the same scenarios on the
//! in-process virtual bus (bus times are then taken by a recorder thread;
//! the SIGTERM test needs vcan).

#![allow(dead_code)]

mod bus;
mod cameras;
mod faults;
mod gnss;
mod outcome;
mod perception;
mod run;
mod scenario;
mod vehicle;

pub use bus::*;
pub use cameras::*;
pub use faults::*;
pub use gnss::*;
pub use outcome::*;
pub use perception::*;
pub use run::*;
pub use scenario::*;
pub use vehicle::*;

use neat_can::codec::{Actuation as ActuationMsg, RuntimeState, RuntimeStatus};
use neat_can::spec::{ACTUATION, DRIVER_HEARTBEAT, RUNTIME_STATUS, VEHICLE_SPEED};
use neat_can::{CanError, CanFrame, CanRx, CanTx, IdFilter, RxEvent, VirtualBus};
use neat_plant::can::{NodeConfig, NodeControls, VehicleNode, MSG_ROUTE_TARGET};
use neat_plant::{
    LightPhase, Plant, PlantConfig, Route, ScriptedFrame, TrafficLight, VehicleParams,
};
use neat_runtime::config::RuntimeConfig;
use neat_runtime::realtime::{self, RunOptions, RunSummary};
use neat_runtime::rt::monotonic_ns;
use neat_runtime::{EgoState, Faults, Perceived, PerceptionSource, ScriptedPerception, TickRecord};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Control period of every run, µs.
pub const PERIOD_US: u64 = 50_000;
/// The reaction contract: 2 control periods, µs.
pub const CONTRACT_US: u64 = 2 * PERIOD_US;
/// Plant poll period (the node publishes at its DBC rates from these polls).
pub const PLANT_POLL: Duration = Duration::from_millis(5);

// ------------------------------------------------------------------ output

/// Writes one result line to stderr, bypassing the test harness's capture
/// (which only captures the `print!` family), so the VM log keeps it.
pub fn report(line: &str) {
    let mut e = std::io::stderr().lock();
    let _ = writeln!(e, "HIL {line}");
}

/// Panics seen in any thread of this process (the runtime's threads swallow
/// their join results, so "no panic" is proven by this hook).
pub static PANICS: AtomicU64 = AtomicU64::new(0);

pub fn count_panics() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            PANICS.fetch_add(1, Ordering::SeqCst);
            prev(info);
        }));
    });
}

/// One scenario at a time: they share the interface.
pub static SERIAL: Mutex<()> = Mutex::new(());

// ------------------------------------------------------------------ clocks

/// `CLOCK_REALTIME` now, µs (the clock of candump's kernel timestamps).
pub fn realtime_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// Realtime minus monotonic, µs (the tightest of a few bracketed samples).
pub fn clock_offset_us() -> i64 {
    let mut best = (u64::MAX, 0i64);
    for _ in 0..16 {
        let a = monotonic_ns() / 1000;
        let r = realtime_us();
        let b = monotonic_ns() / 1000;
        if b - a < best.0 {
            best = (b - a, r as i64 - ((a + b) / 2) as i64);
        }
    }
    best.1
}
