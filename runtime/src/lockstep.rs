//! Lockstep mode: a simulated clock driven by the caller. Each tick runs
//! perception synchronously, then the control task, with every timestamp taken
//! from the simulated clock, so the same inputs give a byte-identical stream
//! of CAN frames (the process-replay idea). The caller (a test, the demo or a
//! replay tool) delivers received frames with their simulated timestamps.

use crate::control::{ControlCore, ControlParams, TickFrames, TickInput};
use crate::perception::{EgoState, PerceptionResult, PerceptionSource};
use crate::rtlog::RtLogger;
use crate::telemetry::TickRecord;
use neat_can::{CanError, RxEvent};
use neat_models::ControllerConfig;

/// Runtime under a simulated clock.
pub struct Lockstep<P: PerceptionSource> {
    core: ControlCore,
    perception: P,
    period_ns: u64,
    start_ns: u64,
    tick: u64,
    perception_every: u64,
    perception_latency_ns: u64,
    latest: PerceptionResult,
    seq: u64,
    shutdown: bool,
}

impl<P: PerceptionSource> Lockstep<P> {
    /// A lockstep runtime starting at simulated time `start_ns`. Perception
    /// runs every `perception_every` ticks (>= 1); its results are stamped
    /// as finished `perception_latency_ns` after capture.
    pub fn new(
        params: ControlParams,
        controller: &ControllerConfig,
        perception: P,
        start_ns: u64,
        perception_every: u32,
        perception_latency_ns: u64,
    ) -> Self {
        Self {
            core: ControlCore::new(params, controller, start_ns),
            perception,
            period_ns: params.period_ns,
            start_ns,
            tick: 0,
            perception_every: u64::from(perception_every.max(1)),
            perception_latency_ns,
            latest: PerceptionResult::NONE,
            seq: 0,
            shutdown: false,
        }
    }

    /// Simulated time of the next tick, ns.
    pub fn next_tick_ns(&self) -> u64 {
        self.start_ns + (self.tick + 1) * self.period_ns
    }

    /// Delivers a received event at simulated time `t_ns`.
    pub fn on_event(&mut self, event: Result<RxEvent, CanError>, t_ns: u64) {
        self.core.link_mut().on_event(event, t_ns);
    }

    /// Requests a shutdown (safe stop from the next tick on).
    pub fn request_shutdown(&mut self) {
        self.shutdown = true;
    }

    /// Access to the perception source (e.g. to inject faults in tests).
    pub fn perception_mut(&mut self) -> &mut P {
        &mut self.perception
    }

    /// Ends the run and hands the perception source back (e.g. to reuse a
    /// loaded network for another run).
    pub fn into_perception(self) -> P {
        self.perception
    }

    /// The control task.
    pub fn core(&self) -> &ControlCore {
        &self.core
    }

    /// Advances the clock one period and runs one tick.
    pub fn step(&mut self, log: &mut RtLogger<'_>) -> (TickFrames, TickRecord) {
        let now = self.next_tick_ns();
        if self.tick.is_multiple_of(self.perception_every) {
            let vin = self.core.ego_inputs();
            let ego = EgoState {
                now_ns: now,
                speed_mps: vin.speed_mps,
                target_m: vin.target_m,
            };
            let out = self.perception.perceive(&ego);
            if matches!(out, crate::Perceived::Exhausted) {
                // No new frame: the last result keeps ageing (a stall).
                return self.control(now, log);
            }
            self.seq += 1;
            // The result becomes visible once its (simulated) latency has passed;
            // with a latency longer than the period it is used from a later tick.
            self.latest = PerceptionResult::from_perceived(
                self.seq,
                now.saturating_sub(self.perception_latency_ns),
                now,
                &out,
            );
        }
        self.control(now, log)
    }

    fn control(&mut self, now: u64, log: &mut RtLogger<'_>) -> (TickFrames, TickRecord) {
        let input = TickInput {
            tick: self.tick,
            deadline_ns: now,
            woke_ns: now,
            overran: false,
            perception: self.latest,
            perception_read_ns: now,
            shutdown: self.shutdown,
            // Lockstep hands the frames back to its caller: no queue to overflow.
            tx_overflow: false,
            // One thread, no tasks to die.
            task_failed: false,
        };
        let mut clock = move || now;
        let r = self.core.tick(&input, &mut clock, log);
        self.tick += 1;
        r
    }
}
