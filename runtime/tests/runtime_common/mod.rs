//! Test fixtures shared by the runtime system tests: a small deterministic
//! vehicle on the CAN contract (publishes speed, heartbeat and route target at
//! their DBC rates, consumes actuation frames) and scripted perception from
//! its straight route. (neat-plant provides the full plant; this fixture keeps
//! the runtime tests independent of it.)
#![allow(dead_code)]

use neat_can::codec::{Actuation, DriverHeartbeat, RouteTarget, VehicleSpeed};
use neat_can::{CanFrame, E2eSender};
use neat_runtime::{EgoState, Perceived};

/// A kinematic bicycle on the straight route `y = 0` (heading +x).
#[derive(Debug, Clone)]
pub struct SimVehicle {
    pub x_m: f32,
    pub y_m: f32,
    pub yaw_rad: f32,
    pub v_mps: f32,
    pub cmd: Actuation,
    pub engage_after_ns: u64,
    pub brake_override_at_ns: Option<u64>,
    speed_tx: E2eSender,
    hb_tx: E2eSender,
    route_tx: E2eSender,
    /// Corrupt the CRC of speed frames from this time on.
    pub corrupt_speed_from_ns: Option<u64>,
    /// Stop sending speed frames from this time on.
    pub mute_speed_from_ns: Option<u64>,
    /// Driver behaviour: after a safe stop, release the engage request for
    /// 200 ms, then press again (re-engages once faults are clear).
    pub auto_reengage: bool,
    release_until_ns: u64,
    last_t_ns: u64,
}

impl SimVehicle {
    pub fn new(y0_m: f32) -> Self {
        Self {
            x_m: 0.0,
            y_m: y0_m,
            yaw_rad: 0.0,
            v_mps: 0.0,
            cmd: Actuation::default(),
            engage_after_ns: 500_000_000,
            brake_override_at_ns: None,
            speed_tx: E2eSender::default(),
            hb_tx: E2eSender::default(),
            route_tx: E2eSender::default(),
            corrupt_speed_from_ns: None,
            mute_speed_from_ns: None,
            auto_reengage: true,
            release_until_ns: 0,
            last_t_ns: 0,
        }
    }

    /// Advances 10 ms under the last command.
    pub fn advance(&mut self, dt_s: f32) {
        let c = self.cmd;
        let engaged = c.state == neat_can::codec::RuntimeState::Engaged
            || c.state == neat_can::codec::RuntimeState::SafeStop;
        let (thr, brk, steer) = if engaged {
            (c.throttle, c.brake, c.steer)
        } else {
            (0.0, 0.0, 0.0)
        };
        let a = 4.0 * thr - 8.0 * brk - 0.05 * self.v_mps;
        self.v_mps = (self.v_mps + a * dt_s).max(0.0);
        // NEAT/CARLA steer: positive to the right -> negative yaw rate.
        let max_wheel_rad = 0.6f32;
        let yaw_rate = -self.v_mps * (steer * max_wheel_rad).tan() / 2.8;
        self.yaw_rad += yaw_rate * dt_s;
        self.x_m += self.v_mps * self.yaw_rad.cos() * dt_s;
        self.y_m += self.v_mps * self.yaw_rad.sin() * dt_s;
    }

    pub fn yaw_rate(&self) -> f32 {
        let c = self.cmd;
        -self.v_mps * (c.steer * 0.6).tan() / 2.8
    }

    /// World point -> NEAT ego frame (x right, y forward-negative).
    pub fn to_ego(&self, px: f32, py: f32) -> [f32; 2] {
        let (dx, dy) = (px - self.x_m, py - self.y_m);
        let (s, c) = self.yaw_rad.sin_cos();
        let fwd = c * dx + s * dy;
        let left = -s * dx + c * dy;
        [-left, -fwd]
    }

    /// Frames the vehicle sends at simulated time `t_ns` (called every 10 ms).
    pub fn frames(&mut self, t_ns: u64, out: &mut Vec<CanFrame>) {
        let ms = t_ns / 1_000_000;
        self.last_t_ns = t_ns;
        if ms.is_multiple_of(20) {
            let muted = self.mute_speed_from_ns.is_some_and(|m| t_ns >= m);
            if !muted {
                let mut f = self
                    .speed_tx
                    .protect(&VehicleSpeed {
                        speed_mps: self.v_mps,
                        yaw_rate_radps: self.yaw_rate().clamp(-2.9, 2.9),
                    })
                    .unwrap();
                if self.corrupt_speed_from_ns.is_some_and(|c| t_ns >= c) {
                    f.payload_mut()[0] ^= 0x5A;
                }
                out.push(f);
            }
            let f = self
                .hb_tx
                .protect(&DriverHeartbeat {
                    engage_request: t_ns >= self.engage_after_ns && t_ns >= self.release_until_ns,
                    brake_pedal_override: self.brake_override_at_ns.is_some_and(|b| t_ns >= b),
                    ..Default::default()
                })
                .unwrap();
            out.push(f);
        }
        if ms.is_multiple_of(100) {
            let t = self.to_ego(self.x_m + 30.0, 0.0);
            out.push(
                self.route_tx
                    .protect(&RouteTarget {
                        x_m: t[0].clamp(-100.0, 100.0),
                        y_m: t[1].clamp(-100.0, 100.0),
                    })
                    .unwrap(),
            );
        }
    }

    /// Applies a frame the runtime sent.
    pub fn on_runtime_frame(&mut self, f: &CanFrame) {
        if let Ok((a, _)) = neat_can::decode::<Actuation>(f) {
            if self.auto_reengage
                && a.state == neat_can::codec::RuntimeState::SafeStop
                && self.last_t_ns >= self.release_until_ns + 1_000_000_000
            {
                self.release_until_ns = self.last_t_ns + 200_000_000;
            }
            self.cmd = a;
        }
    }

    /// Scripted perception: four waypoints on the route, spaced for `cruise_mps`
    /// at the official 0.5 s step, and red light in `[red_from, red_to)` s.
    pub fn scripted(&self, cruise_mps: f32, red: Option<(f32, f32)>, ego: &EgoState) -> Perceived {
        let t_s = ego.now_ns as f32 * 1e-9;
        let red_light = red.is_some_and(|(a, b)| t_s >= a && t_s < b);
        let mut waypoints = neat_models::Waypoints::new();
        for i in 1..=4 {
            let d = cruise_mps * 0.5 * i as f32;
            let _ = waypoints.push(self.to_ego(self.x_m + d, 0.0));
        }
        Perceived::Ok {
            waypoints,
            red_light,
        }
    }
}

use neat_can::candump::LogRecord;
use neat_can::RxEvent;
use neat_runtime::rtlog::RtLogger;
use neat_runtime::{ControlParams, Lockstep, PerceptionSource, TickRecord};
use std::sync::{Arc, Mutex};

/// Perception with injectable faults around a vehicle's scripted waypoints.
pub struct FaultyScript {
    pub veh: Arc<Mutex<SimVehicle>>,
    pub cruise_mps: f32,
    pub red: Option<(f32, f32)>,
    /// Return NaN waypoints from this time on.
    pub nan_from_ns: Option<u64>,
    /// Report a perception error (`Failed`) from this time on.
    pub fail_from_ns: Option<u64>,
    /// Stall (no new result: `Exhausted`) from this time on.
    pub stall_from_ns: Option<u64>,
}

impl PerceptionSource for FaultyScript {
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        if self.nan_from_ns.is_some_and(|t| ego.now_ns >= t) {
            return Perceived::NonFinite;
        }
        if self.fail_from_ns.is_some_and(|t| ego.now_ns >= t) {
            return Perceived::Failed;
        }
        if self.stall_from_ns.is_some_and(|t| ego.now_ns >= t) {
            return Perceived::Exhausted;
        }
        self.veh
            .lock()
            .unwrap()
            .scripted(self.cruise_mps, self.red, ego)
    }
}

/// Closed loop of the lockstep runtime and [`SimVehicle`] at 10 ms steps,
/// recording every frame as a candump log and every tick record.
pub struct Harness {
    pub ls: Lockstep<FaultyScript>,
    pub veh: Arc<Mutex<SimVehicle>>,
    pub log: String,
    pub records: Vec<TickRecord>,
    pub t_ns: u64,
    /// (time, frame) of every runtime frame.
    pub sent: Vec<(u64, CanFrame)>,
    out: Vec<CanFrame>,
}

impl Harness {
    pub fn new(y0_m: f32, red: Option<(f32, f32)>, params: ControlParams) -> Self {
        let veh = Arc::new(Mutex::new(SimVehicle::new(y0_m)));
        let script = FaultyScript {
            veh: veh.clone(),
            cruise_mps: 6.0,
            red,
            nan_from_ns: None,
            fail_from_ns: None,
            stall_from_ns: None,
        };
        let ls = Lockstep::new(
            params,
            &neat_models::ControllerConfig::default(),
            script,
            0,
            2,
            30_000_000,
        );
        Self {
            ls,
            veh,
            log: String::new(),
            records: Vec::new(),
            t_ns: 0,
            sent: Vec::new(),
            out: Vec::new(),
        }
    }

    fn push_line(&mut self, t: u64, f: &CanFrame) {
        let r = LogRecord {
            t_us: t / 1000,
            iface: "vcan0".into(),
            event: RxEvent::Frame(*f),
        };
        self.log.push_str(&r.to_line().unwrap());
        self.log.push('\n');
    }

    /// Runs until simulated time `end_ns`.
    pub fn run_until(&mut self, end_ns: u64, log: &mut RtLogger<'_>) {
        let step_ns = 10_000_000u64;
        while self.t_ns < end_ns {
            self.t_ns += step_ns;
            let t = self.t_ns;
            self.out.clear();
            {
                let mut v = self.veh.lock().unwrap();
                v.advance(step_ns as f32 * 1e-9);
                v.frames(t, &mut self.out);
            }
            let out = std::mem::take(&mut self.out);
            for f in &out {
                self.push_line(t, f);
                self.ls.on_event(Ok(RxEvent::Frame(*f)), t);
            }
            self.out = out;
            while self.ls.next_tick_ns() <= t {
                let tick_t = self.ls.next_tick_ns();
                let (frames, rec) = self.ls.step(log);
                for f in &frames {
                    self.push_line(tick_t, f);
                    self.veh.lock().unwrap().on_runtime_frame(f);
                    self.sent.push((tick_t, *f));
                }
                self.records.push(rec);
            }
        }
    }

    /// First tick at or after `from_ns` whose actuation frame shows a safe
    /// stop (state SafeStop, throttle 0, brake > 0); returns its time.
    pub fn first_safe_stop_after(&self, from_ns: u64) -> Option<u64> {
        self.sent.iter().find_map(|(t, f)| {
            let (a, _) = neat_can::decode::<Actuation>(f).ok()?;
            (*t >= from_ns
                && a.state == neat_can::codec::RuntimeState::SafeStop
                && a.throttle == 0.0
                && a.brake > 0.0)
                .then_some(*t)
        })
    }

    /// Fault bits of the last status frame sent at or before `t_ns`.
    pub fn status_faults_at(&self, t_ns: u64) -> Option<u16> {
        self.sent
            .iter()
            .filter(|(t, _)| *t <= t_ns)
            .filter_map(|(_, f)| neat_can::decode::<neat_can::codec::RuntimeStatus>(f).ok())
            .next_back()
            .map(|(s, _)| s.fault_bits)
    }
}
