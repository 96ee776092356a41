//! The shared shape of the fault-injection tests.

use super::*;

/// Ticks of a fault-injection run: engagement and speed-up take 3-6 s in an
/// emulated guest; the fault and 1.5 s of reaction must fit after that.
pub const FAULT_RUN_TICKS: u64 = 240;

/// Drives, then calls `inject` once the vehicle is engaged and moving; keeps
/// the fault for 1.5 s. Returns the injection's bus time via the mark `fault`.
pub fn fault_run(name: &'static str, stall_ref_id: u16, inject: impl Fn(&Ctl) + Sync) -> Outcome {
    run_scenario(
        Setup {
            stall_ref_id,
            ..Setup::new(name, "straight:300", FAULT_RUN_TICKS)
        },
        move |c| {
            c.engage(3.0);
            c.hold(Duration::from_millis(300));
            c.mark("fault");
            inject(c);
            c.hold(Duration::from_millis(1500));
            assert!(
                !c.done.load(Ordering::SeqCst),
                "{name}: the run ended less than 1.5 s after the fault (guest too slow?)"
            );
        },
    )
}

/// "Frames stop" faults: mute `msg`, detectable at the last good frame plus
/// the configured timeout.
pub fn frames_stop(
    name: &'static str,
    msg: u8,
    id: u16,
    cycle_ms: u32,
    fault: Faults,
    bound_us: u64,
) {
    let stall_ref = if id == VEHICLE_SPEED.id {
        DRIVER_HEARTBEAT.id
    } else {
        VEHICLE_SPEED.id
    };
    let o = fault_run(name, stall_ref, move |c| {
        NodeControls::set(&c.controls.mute, msg, true)
    });
    let t_fault = o.mark_us("fault");
    let last = o
        .log
        .last_before(id, t_fault + 10 * CONTRACT_US)
        .unwrap_or_else(|| panic!("{name}: no frame {id:#x} before the fault"));
    assert!(
        o.log.with_id(id).all(|f| f.t_us <= last),
        "{name}: frames {id:#x} after muting"
    );
    let timeout_us =
        u64::from(neat_can::E2eConfig::default().timeout_cycles) * u64::from(cycle_ms) * 1000;
    o.check_fault_within(name, last + timeout_us, fault, bound_us);
}

/// Bad-frame faults: the first frame with `id` after the injection that
/// `is_bad` flags (given the previous frame of that id).
pub fn bad_frames(
    name: &'static str,
    id: u16,
    inject: impl Fn(&Ctl) + Sync,
    is_bad: impl Fn(&CanFrame, &CanFrame) -> bool,
    fault: Faults,
    bound_us: u64,
) {
    let stall_ref = if id == VEHICLE_SPEED.id {
        DRIVER_HEARTBEAT.id
    } else {
        VEHICLE_SPEED.id
    };
    let o = fault_run(name, stall_ref, inject);
    let t_fault = o.mark_us("fault");
    let frames: Vec<&BusFrame> = o.log.with_id(id).collect();
    let first_bad = frames
        .windows(2)
        .find(|w| w[1].t_us >= t_fault && is_bad(&w[0].frame, &w[1].frame))
        .map(|w| w[1].t_us)
        .unwrap_or_else(|| panic!("{name}: no bad frame {id:#x} on the bus after the injection"));
    o.check_fault_within(name, first_bad, fault, bound_us);
}

/// How a table-driven fault is made, and when it becomes detectable.
#[derive(Clone, Copy)]
pub enum Injection {
    /// Message `msg` muted (frames `id`, DBC cycle `cycle_ms`): detectable
    /// at its last frame plus the E2E timeout.
    FramesStop { msg: u8, id: u16, cycle_ms: u32 },
    /// Frames `id` made bad by `inject`: detectable at the first frame
    /// `is_bad` flags (given the previous frame of that id).
    BadFrames {
        id: u16,
        inject: fn(&Ctl),
        is_bad: fn(&CanFrame, &CanFrame) -> bool,
    },
}

/// One row of a fault table: the fault, its injection, the bit the status
/// frame must name, and the reaction bound.
pub struct FaultCase {
    pub name: &'static str,
    pub injection: Injection,
    pub fault: Faults,
    /// Detectable -> first safe-stop frame, µs.
    pub bound_us: u64,
}

/// Runs one row of a fault table.
pub fn run_fault_case(case: &FaultCase) {
    match case.injection {
        Injection::FramesStop { msg, id, cycle_ms } => {
            frames_stop(case.name, msg, id, cycle_ms, case.fault, case.bound_us)
        }
        Injection::BadFrames { id, inject, is_bad } => {
            bad_frames(case.name, id, inject, is_bad, case.fault, case.bound_us)
        }
    }
}
