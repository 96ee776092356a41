//! The control task's work for one tick, independent of how time passes:
//! the real-time loop ([`crate::realtime`]) calls it after each absolute-deadline
//! wake-up, lockstep simulation ([`crate::lockstep`]) after advancing its
//! simulated clock. Allocation-free; proven by `tests/runtime_alloc.rs`.
//!
//! Per tick: supervise inputs (E2E receivers, bus state) -> check the latest
//! perception result (age, finiteness, errors) -> optional ego-motion
//! compensation -> controller -> supervisor -> seal the actuation frame (and
//! the status frame every `status_every` ticks) -> telemetry record.

use crate::faults::Faults;
use crate::gnss::{GnssFix, GnssFlags, GnssGate, GnssLimits};
use crate::link::{VehicleInputs, VehicleLink};
use crate::perception::{compensate_ego_motion, PerceptionResult};
use crate::rtlog::{self, RtLogger};
use crate::supervisor::{Actuation, State, Supervisor, SupervisorConfig, SupervisorInput};
use crate::telemetry::TickRecord;
use neat_can::{CanError, CanFrame, E2eConfig, E2eSender, GnssStatus};
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_models::ControllerConfig;

/// Timing and policy of the control task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlParams {
    /// Control period, ns.
    pub period_ns: u64,
    /// Oldest perception result (capture to now) the controller may use, ns.
    pub max_perception_age_ns: u64,
    /// Consecutive overruns that trigger a safe stop.
    pub overrun_limit: u32,
    /// Compensate waypoints for ego motion since capture.
    pub ego_motion_compensation: bool,
    /// Farthest waypoint from the ego the controller accepts, m; farther
    /// ones are a perception fault, not a command.
    pub max_waypoint_range_m: f32,
    /// Send the status frame every this many ticks (>= 1).
    pub status_every: u32,
    /// E2E receiver tuning for the vehicle inputs.
    pub e2e: E2eConfig,
    /// How long a severe error frame keeps `BUS_ERROR` set, ns.
    pub bus_error_hold_ns: u64,
    /// Supervisor limits.
    pub supervisor: SupervisorConfig,
}

impl Default for ControlParams {
    fn default() -> Self {
        Self {
            period_ns: 50_000_000,
            max_perception_age_ns: 250_000_000,
            overrun_limit: 3,
            ego_motion_compensation: true,
            max_waypoint_range_m: neat_models::limits::MAX_WAYPOINT_RANGE_M as f32,
            status_every: 2,
            e2e: E2eConfig::default(),
            bus_error_hold_ns: 200_000_000,
            supervisor: SupervisorConfig::default(),
        }
    }
}

/// What the caller supplies each tick.
#[derive(Debug, Clone, Copy)]
pub struct TickInput {
    /// Tick index.
    pub tick: u64,
    /// Scheduled release time, ns.
    pub deadline_ns: u64,
    /// Actual wake-up time, ns (= deadline in lockstep).
    pub woke_ns: u64,
    /// The previous tick ran past this deadline.
    pub overran: bool,
    /// Latest perception result.
    pub perception: PerceptionResult,
    /// When `perception` was taken from its cell, ns (>= `woke_ns`: a
    /// result may have been captured after the tick woke, never after this).
    pub perception_read_ns: u64,
    /// Shutdown requested: safe stop.
    pub shutdown: bool,
    /// The previous tick's frames did not all fit the transmit queue: its
    /// actuation may never have reached the bus.
    pub tx_overflow: bool,
    /// A runtime task died or the perception watchdog tripped.
    pub task_failed: bool,
}

/// Frames produced by one tick (at most an actuation, a status, a camera
/// status and a GNSS status frame).
pub type TickFrames = heapless::Vec<CanFrame, 4>;

/// The route target from GNSS fixes instead of `NEAT_RouteTarget`.
struct GnssRoute {
    gate: GnssGate,
    status_tx: E2eSender,
    target_m: [f32; 2],
    last_flags: GnssFlags,
}

/// State of the control task.
pub struct ControlCore {
    params: ControlParams,
    controller: NeatController,
    supervisor: Supervisor,
    link: VehicleLink,
    overruns: crate::rt::OverrunMonitor,
    last_faults: Faults,
    waypoints: [[f32; 2]; neat_models::MAX_PRED_LEN],
    log_degraded: bool,
    camera_status: Option<std::sync::Arc<neat_cameras::SharedStatus>>,
    gnss: Option<GnssRoute>,
}

impl ControlCore {
    /// Builds the task (allocates nothing after this).
    pub fn new(params: ControlParams, controller_cfg: &ControllerConfig, start_ns: u64) -> Self {
        Self {
            params,
            controller: NeatController::new(controller_cfg, ControllerOptions::default()),
            supervisor: Supervisor::new(params.supervisor),
            link: VehicleLink::new(params.e2e, start_ns, params.bus_error_hold_ns),
            overruns: crate::rt::OverrunMonitor::new(params.overrun_limit),
            last_faults: Faults::NONE,
            waypoints: [[0.0; 2]; neat_models::MAX_PRED_LEN],
            log_degraded: false,
            camera_status: None,
            gnss: None,
        }
    }

    /// Sends `NEAT_CameraStatus` with each status frame from this shared
    /// camera health (`None`: not sent).
    pub fn set_camera_status(
        &mut self,
        status: Option<std::sync::Arc<neat_cameras::SharedStatus>>,
    ) {
        self.camera_status = status;
    }

    /// Takes the route target from GNSS fixes ([`Self::set_gnss_fix`])
    /// instead of `NEAT_RouteTarget`: fix faults replace the route frame's
    /// (`route_timeout` for no or a stale fix, `route_invalid` off route),
    /// and `NEAT_GnssStatus` goes out with every status frame.
    pub fn enable_gnss(&mut self, limits: GnssLimits) {
        self.gnss = Some(GnssRoute {
            gate: GnssGate::new(limits),
            status_tx: E2eSender::default(),
            target_m: [0.0; 2],
            last_flags: GnssFlags::default(),
        });
    }

    /// The latest fix of the GNSS task (ignored unless GNSS is enabled).
    pub fn set_gnss_fix(&mut self, fix: GnssFix) {
        if let Some(g) = self.gnss.as_mut() {
            g.gate.set_fix(fix);
        }
    }

    /// The vehicle inputs as the last tick used them: the link's latest
    /// values, with the GNSS route target where GNSS is enabled (for the
    /// network's inputs).
    pub fn ego_inputs(&self) -> VehicleInputs {
        let mut v = self.link.last_inputs();
        if let Some(g) = &self.gnss {
            v.target_m = g.target_m;
        }
        v
    }

    /// Whether the recorder has lost records (`STS_LogDegraded` in the
    /// next status frames); it does not stop the vehicle.
    pub fn set_log_degraded(&mut self, degraded: bool) {
        self.log_degraded = degraded;
    }

    /// The vehicle link (feed received frames with `link_mut().on_event`).
    pub fn link_mut(&mut self) -> &mut VehicleLink {
        &mut self.link
    }

    /// The vehicle link.
    pub fn link(&self) -> &VehicleLink {
        &self.link
    }

    /// Current supervisor state.
    pub fn state(&self) -> State {
        self.supervisor.state()
    }

    /// Overrun monitor.
    pub fn overruns(&self) -> &crate::rt::OverrunMonitor {
        &self.overruns
    }

    /// Parameters.
    pub fn params(&self) -> &ControlParams {
        &self.params
    }

    /// Runs one tick at `input.woke_ns`: returns the frames to send (in
    /// order) and the telemetry record. `clock` stamps the stage times
    /// (monotonic clock in real time, the simulated time in lockstep).
    pub fn tick(
        &mut self,
        input: &TickInput,
        clock: &mut dyn FnMut() -> u64,
        log: &mut RtLogger<'_>,
    ) -> (TickFrames, TickRecord) {
        let now = input.woke_ns;
        let mut rec = TickRecord {
            tick: input.tick,
            deadline_ns: input.deadline_ns,
            woke_ns: now,
            ctrl_steer: f32::NAN,
            ctrl_throttle: f32::NAN,
            ctrl_brake: f32::NAN,
            desired_speed_mps: f32::NAN,
            ..Default::default()
        };

        // 1. Deadlines.
        let overrun_tripped = self.overruns.record(input.overran, now);
        if input.overran {
            log.log(
                now,
                rtlog::id::OVERRUN,
                &[
                    input.tick,
                    now.saturating_sub(input.deadline_ns),
                    self.overruns.consecutive() as u64,
                ],
            );
        }

        // 2. Vehicle inputs.
        let mut vin: VehicleInputs = self.link.inputs(now);
        let gnss = self.gnss.as_mut().map(|g| {
            let v = g.gate.verdict(now);
            g.target_m = v.target_m;
            v
        });
        if let Some(v) = &gnss {
            // The route target is the planner's: the route frame's health is not used.
            vin.faults.0 &= !(Faults::ROUTE_TIMEOUT.0 | Faults::ROUTE_INVALID.0);
            vin.faults.insert(v.flags.faults());
            vin.target_m = v.target_m;
            let g = self.gnss.as_mut().map(|g| &mut g.last_flags);
            if let Some(last) = g.filter(|last| **last != v.flags) {
                *last = v.flags;
                log.log(
                    now,
                    rtlog::id::GNSS_FAULT,
                    &[
                        u64::from(v.flags.no_fix),
                        u64::from(v.flags.stale),
                        u64::from(v.flags.off_route),
                        u64::from(v.fix_age_ms),
                    ],
                );
            }
        }
        let mut faults = vin.faults;
        faults.set_if(overrun_tripped, Faults::OVERRUN);
        faults.set_if(input.shutdown, Faults::SHUTDOWN);
        faults.set_if(input.tx_overflow, Faults::TX_OVERFLOW);
        faults.set_if(input.task_failed, Faults::TASK_FAILED);
        rec.speed_mps = vin.speed_mps;
        rec.yaw_rate_rps = vin.yaw_rate_rps;
        rec.inputs_done_ns = clock();

        // 3. Perception.
        let p = &input.perception;
        // A result captured after the tick woke (fast perception) has age 0;
        // one stamped after it was read is a clock error, never fresh.
        let age = now.saturating_sub(p.capture_ns);
        let fresh = p.seq != 0
            && p.capture_ns <= input.perception_read_ns.max(now)
            && age <= self.params.max_perception_age_ns;
        rec.perception_seq = p.seq;
        rec.perception_age_ns = if p.seq != 0 { age } else { 0 };
        rec.perception_latency_ns = p.done_ns.saturating_sub(p.capture_ns);
        rec.red_light = p.red_light;
        let mut perception_ok = fresh;
        if !fresh {
            faults.insert(Faults::PERCEPTION_STALE);
            if self.last_faults.0 & Faults::PERCEPTION_STALE.0 == 0 {
                log.log(
                    now,
                    rtlog::id::PERCEPTION_STALE,
                    &[rec.perception_age_ns, p.seq],
                );
            }
        } else if p.error {
            faults.insert(Faults::PERCEPTION_ERROR);
            perception_ok = false;
        } else if !p.is_finite() || p.len < 2 {
            faults.insert(Faults::PERCEPTION_NAN);
            if self.last_faults.0 & Faults::PERCEPTION_NAN.0 == 0 {
                log.log(now, rtlog::id::PERCEPTION_NAN, &[p.seq]);
            }
            perception_ok = false;
        } else if p.farthest_waypoint_m() > self.params.max_waypoint_range_m {
            faults.insert(Faults::PERCEPTION_IMPLAUSIBLE);
            if self.last_faults.0 & Faults::PERCEPTION_IMPLAUSIBLE.0 == 0 {
                // Finite here: the cast saturates, never wraps.
                let far_cm = (p.farthest_waypoint_m() * 100.0) as u64;
                log.log(now, rtlog::id::PERCEPTION_IMPLAUSIBLE, &[p.seq, far_cm]);
            }
            perception_ok = false;
        }

        // 4. Controller (only with usable inputs; never on stale data).
        let n = p.waypoints().len();
        let mut command = None;
        let inputs_ok = !vin.faults.contains(Faults::SPEED_TIMEOUT)
            && !vin.faults.contains(Faults::SPEED_INVALID)
            && !vin.faults.contains(Faults::ROUTE_TIMEOUT)
            && !vin.faults.contains(Faults::ROUTE_INVALID);
        if perception_ok && inputs_ok {
            self.waypoints[..n].copy_from_slice(p.waypoints());
            if self.params.ego_motion_compensation {
                let dt_s = age as f32 * 1e-9;
                compensate_ego_motion(
                    &mut self.waypoints[..n],
                    vin.speed_mps,
                    vin.yaw_rate_rps,
                    dt_s,
                );
            }
            let ci = ControlInput {
                waypoints_m: &self.waypoints[..n],
                speed_mps: vin.speed_mps,
                target_m: vin.target_m,
                red_light: p.red_light,
            };
            match self.controller.step(&ci) {
                Ok(out) => {
                    rec.ctrl_steer = out.steer;
                    rec.ctrl_throttle = out.throttle;
                    rec.ctrl_brake = out.brake;
                    rec.desired_speed_mps = out.metadata.desired_speed;
                    if out.steer.is_finite() && out.throttle.is_finite() && out.brake.is_finite() {
                        command = Some(Actuation {
                            steer: out.steer,
                            throttle: out.throttle,
                            brake: out.brake,
                            ..Actuation::default()
                        });
                    } else {
                        faults.insert(Faults::CONTROL_ERROR);
                    }
                }
                Err(_) => {
                    faults.insert(Faults::CONTROL_ERROR);
                    log.log(now, rtlog::id::CONTROL_ERROR, &[input.tick]);
                }
            }
        }
        rec.control_done_ns = clock();

        // 5. Supervisor.
        let before = self.supervisor.state();
        let hb = vin.heartbeat;
        let out = self.supervisor.update(&SupervisorInput {
            faults,
            // The last valid heartbeat's request. A lost heartbeat is a fault
            // (safe stop while engaged, no engagement while faulty), not a
            // release of the request; and its return is no new press.
            engage_request: hb.engage_request,
            brake_override: hb.brake_pedal_override,
            steer_override: hb.steering_override,
            command,
        });
        let state = out.state();
        if out.engaged_now {
            self.controller.reset();
        }
        self.controller
            .set_integrators_frozen(out.freeze_integrators);
        if state != before {
            log.log(
                now,
                rtlog::id::STATE,
                &[before as u64, state as u64, faults.0 as u64],
            );
        }
        if faults != self.last_faults {
            log.log(
                now,
                rtlog::id::FAULTS,
                &[faults.0 as u64, self.last_faults.0 as u64],
            );
        }

        // 6. Frames.
        let mut frames = TickFrames::new();
        match self.link.actuation_frame(&out.actuation) {
            Ok(f) => {
                let _ = frames.push(f);
            }
            Err(CanError::OutOfRange { .. }) | Err(_) => {
                // Cannot happen for supervised values; counted as a control fault.
                faults.insert(Faults::CONTROL_ERROR);
                log.log(now, rtlog::id::TX_ERROR, &[input.tick, 0x120]);
            }
        }
        if input
            .tick
            .is_multiple_of(u64::from(self.params.status_every.max(1)))
        {
            if let Ok(f) = self.link.status_frame(
                state,
                faults,
                self.overruns.count,
                (rec.perception_age_ns / 1_000_000).min(u32::MAX as u64) as u32,
                (rec.perception_latency_ns / 1_000_000).min(u32::MAX as u64) as u32,
                self.log_degraded,
            ) {
                let _ = frames.push(f);
            }
            if let Some(cs) = &self.camera_status {
                if let Ok(f) = self.link.camera_status_frame(&cs.take_report()) {
                    let _ = frames.push(f);
                }
            }
            if let (Some(g), Some(v)) = (self.gnss.as_mut(), &gnss) {
                let m = GnssStatus {
                    fix_mode: v.mode,
                    fix_age_ms: v.fix_age_ms,
                    dist_to_route_m: v.off_route_m,
                    no_fix: v.flags.no_fix,
                    fix_stale: v.flags.stale,
                    off_route: v.flags.off_route,
                };
                if let Ok(f) = g.status_tx.protect(&m) {
                    let _ = frames.push(f);
                }
            }
        }
        self.last_faults = faults;
        rec.steer = out.actuation.steer;
        rec.throttle = out.actuation.throttle;
        rec.brake = out.actuation.brake;
        rec.state = state as u8;
        rec.faults = faults;
        rec.limited = out.limited;
        rec.overruns = self.overruns.count;
        rec.tx_done_ns = clock();
        (frames, rec)
    }
}

#[cfg(test)]
#[path = "control_tests.rs"]
mod tests;
