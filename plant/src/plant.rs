//! The plant: vehicle + route + light, advanced by explicit time.

use crate::error::{check_params, param, PlantError};
use crate::frames::to_vehicle_ego;
use crate::light::{LightPhase, TrafficLight};
use crate::route::Route;
use crate::vehicle::{self, wrap_angle, Actuation, VehicleParams, VehicleState};
use neat_models::bev::EgoPointM;
use neat_models::check::Rule;
use neat_models::limits::{MAX_SPEED_MPS, MIN_SPEED_MPS};
use neat_models::{Waypoints, MAX_PRED_LEN};

/// Settings of the simulation and of its scripted route planner and perception.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Integration step, nanoseconds. Time only advances in whole steps, so a
    /// run is bit-reproducible for the same sequence of commands and times.
    pub step_ns: u64,
    /// How far ahead of the vehicle the route target point lies, metres.
    pub target_ahead_m: f64,
    /// Number of scripted future waypoints (official NEAT: 4).
    pub num_waypoints: usize,
    /// Time between scripted waypoints, seconds (official NEAT: 0.5 s).
    pub waypoint_dt_s: f64,
    /// Speed the scripted waypoints are spaced at, m/s (the route's cruise
    /// speed: the NEAT control law reads its desired speed off the spacing).
    pub cruise_speed_mps: f64,
    /// Below this speed the vehicle counts as stopped, m/s.
    pub stopped_below_mps: f64,
    /// The scripted red-light flag is raised when the light is red and the
    /// stop line is at most this far ahead of the front bumper, metres.
    pub light_detect_range_m: f64,
    /// ... and at most this far behind it (a car that stopped just over the
    /// line still sees its light), metres.
    pub light_behind_tolerance_m: f64,
    /// Rear axle to front bumper, metres (the stop-line check uses the front).
    pub rear_axle_to_front_m: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            step_ns: 2_000_000,
            target_ahead_m: 8.0,
            num_waypoints: 4,
            waypoint_dt_s: 0.5,
            cruise_speed_mps: 6.0,
            stopped_below_mps: 0.05,
            light_detect_range_m: 15.0,
            light_behind_tolerance_m: 2.0,
            rear_axle_to_front_m: 3.9,
        }
    }
}

impl PlantConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlantError> {
        if self.step_ns == 0 || self.step_ns > 100_000_000 {
            return Err(param(
                "step_ns",
                self.step_ns,
                "must be in 1..=100_000_000 (100 ms)",
            ));
        }
        if self.num_waypoints == 0 || self.num_waypoints > MAX_PRED_LEN {
            return Err(param(
                "num_waypoints",
                self.num_waypoints,
                "must be in 1..=8",
            ));
        }
        check_params(&[
            ("target_ahead_m", self.target_ahead_m, Rule::Positive),
            ("waypoint_dt_s", self.waypoint_dt_s, Rule::Positive),
            (
                "light_detect_range_m",
                self.light_detect_range_m,
                Rule::Positive,
            ),
        ])?;
        if !(self.cruise_speed_mps >= MIN_SPEED_MPS && self.cruise_speed_mps <= MAX_SPEED_MPS) {
            return Err(param(
                "cruise_speed_mps",
                self.cruise_speed_mps,
                "must be in [0, 100] m/s (MIN_SPEED_MPS..=MAX_SPEED_MPS, the DBC range of VSP_Speed)",
            ));
        }
        check_params(&[
            (
                "stopped_below_mps",
                self.stopped_below_mps,
                Rule::NonNegative,
            ),
            (
                "light_behind_tolerance_m",
                self.light_behind_tolerance_m,
                Rule::NonNegative,
            ),
            (
                "rear_axle_to_front_m",
                self.rear_axle_to_front_m,
                Rule::NonNegative,
            ),
        ])
    }
}

/// How well the vehicle follows the route, at the current plant time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// Plant time, seconds.
    pub time_s: f64,
    /// Signed distance of the rear axle from the route, metres, positive right.
    pub lateral_error_m: f64,
    /// Vehicle heading minus route heading, radians, wrapped; positive = the
    /// vehicle points left of the route.
    pub heading_error_rad: f64,
    /// Arc length travelled along the route, metres.
    pub progress_m: f64,
    /// `progress_m / route length`, 0 ..= 1.
    pub progress_frac: f64,
    /// Vehicle speed, m/s.
    pub speed_mps: f64,
    /// Yaw rate, rad/s, counter-clockwise positive.
    pub yaw_rate_rad_s: f64,
    /// Speed below [`PlantConfig::stopped_below_mps`].
    pub stopped: bool,
    /// Reached the route's end (within 0.5 m).
    pub finished: bool,
    /// Stop line minus front bumper, metres, when a light is scripted
    /// (negative once the front is past the line).
    pub to_stop_line_m: Option<f64>,
    /// What the light shows now, when one is scripted.
    pub light: Option<LightPhase>,
}

/// What scripted perception hands the controller instead of the network.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptedFrame {
    /// Future waypoints from the route ahead, NEAT ego frame, metres (the
    /// official `plan` output convention: x right, y forward-negative).
    pub waypoints: Waypoints,
    /// Whether a red light is detected (the official light-grid decision).
    pub red_light: bool,
    /// The route target point in the NEAT ego frame, metres.
    pub target_ego_m: EgoPointM,
}

/// The simulated vehicle on its route.
#[derive(Debug, Clone)]
pub struct Plant {
    params: VehicleParams,
    cfg: PlantConfig,
    route: Route,
    light: Option<TrafficLight>,
    state: VehicleState,
    command: Actuation,
    time_ns: u64,
    /// Current route arc length of the rear axle (projection hint).
    s_m: f64,
}

impl Plant {
    /// A plant at rest at the start of `route`, aligned with it.
    pub fn new(
        params: VehicleParams,
        cfg: PlantConfig,
        route: Route,
        light: Option<TrafficLight>,
    ) -> Result<Self, PlantError> {
        params.validate()?;
        cfg.validate()?;
        if let Some(l) = &light {
            if l.stop_line_s_m > route.length_m() {
                return Err(param(
                    "light.stop_line_s_m",
                    l.stop_line_s_m,
                    "lies beyond the route's end",
                ));
            }
        }
        let (start, heading) = route.sample(0.0);
        Ok(Self {
            params,
            cfg,
            route,
            light,
            state: VehicleState::at_rest(start, heading),
            command: Actuation::default(),
            time_ns: 0,
            s_m: 0.0,
        })
    }

    /// Replaces the vehicle state (e.g. to start off the route or moving).
    pub fn set_state(&mut self, state: VehicleState) {
        self.state = state;
        self.s_m = self.route.project(state.position_m, None).s_m;
    }

    /// Sets the command the actuators follow from now on; refused (and the
    /// previous command kept) when a value is NaN or out of range.
    pub fn set_command(&mut self, cmd: Actuation) -> Result<(), PlantError> {
        vehicle::validate_command(&cmd)?;
        self.command = cmd;
        Ok(())
    }

    /// The command being followed.
    pub fn command(&self) -> Actuation {
        self.command
    }

    /// Advances in whole integration steps up to plant time `t_ns` (a
    /// remainder below one step waits for the next call). Allocation-free.
    pub fn advance_to(&mut self, t_ns: u64) -> Result<(), PlantError> {
        if t_ns < self.time_ns {
            return Err(PlantError::TimeBackwards {
                now_ns: self.time_ns,
                asked_ns: t_ns,
            });
        }
        let dt_s = self.cfg.step_ns as f64 * 1e-9;
        while t_ns - self.time_ns >= self.cfg.step_ns {
            vehicle::step(&self.params, &mut self.state, &self.command, dt_s);
            self.time_ns += self.cfg.step_ns;
            let moved = self.state.speed_mps * dt_s;
            self.s_m = self
                .route
                .project(
                    self.state.position_m,
                    Some((self.s_m, 2.0 + moved, 5.0 + moved)),
                )
                .s_m;
        }
        Ok(())
    }

    /// Advances by `dt_ns` (see [`Plant::advance_to`]).
    pub fn advance(&mut self, dt_ns: u64) -> Result<(), PlantError> {
        self.advance_to(self.time_ns.saturating_add(dt_ns))
    }

    /// Plant time, nanoseconds (a multiple of the step).
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// The vehicle state.
    pub fn state(&self) -> &VehicleState {
        &self.state
    }

    /// The vehicle constants.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The plant settings.
    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// The route.
    pub fn route(&self) -> &Route {
        &self.route
    }

    /// The scripted light, if any.
    pub fn light(&self) -> Option<&TrafficLight> {
        self.light.as_ref()
    }

    fn time_s(&self) -> f64 {
        self.time_ns as f64 * 1e-9
    }

    /// Route-following figures now.
    pub fn tracking(&self) -> Tracking {
        let pr = self
            .route
            .project(self.state.position_m, Some((self.s_m, 1.0, 1.0)));
        let len = self.route.length_m();
        Tracking {
            time_s: self.time_s(),
            lateral_error_m: pr.lateral_m,
            heading_error_rad: wrap_angle(self.state.yaw_rad - pr.heading_rad),
            progress_m: pr.s_m,
            progress_frac: pr.s_m / len,
            speed_mps: self.state.speed_mps,
            yaw_rate_rad_s: self.state.yaw_rate_rad_s,
            stopped: self.state.speed_mps < self.cfg.stopped_below_mps,
            finished: len - pr.s_m < 0.5,
            to_stop_line_m: self
                .light
                .as_ref()
                .map(|l| l.stop_line_s_m - (pr.s_m + self.cfg.rear_axle_to_front_m)),
            light: self
                .light
                .as_ref()
                .map(|l| l.schedule.phase_at(self.time_s())),
        }
    }

    /// The route target point a route planner would send, in the NEAT ego
    /// frame: the route point [`PlantConfig::target_ahead_m`] ahead.
    pub fn route_target_ego_m(&self) -> EgoPointM {
        let (p, _) = self.route.sample(self.s_m + self.cfg.target_ahead_m);
        to_vehicle_ego(p, &self.state)
    }

    /// Whether scripted perception reports a red light now.
    pub fn red_light_detected(&self) -> bool {
        let Some(l) = &self.light else { return false };
        if l.schedule.phase_at(self.time_s()) != LightPhase::Red {
            return false;
        }
        let ahead = l.stop_line_s_m - (self.s_m + self.cfg.rear_axle_to_front_m);
        ahead <= self.cfg.light_detect_range_m && ahead >= -self.cfg.light_behind_tolerance_m
    }

    /// Scripted perception: waypoints from the route geometry ahead, spaced at
    /// the cruise speed every [`PlantConfig::waypoint_dt_s`], the red-light
    /// flag and the route target. Allocation-free.
    ///
    /// The spacing uses the cruise speed, not the current speed: the NEAT
    /// control law takes its desired speed from the waypoint spacing, so
    /// waypoints spaced at the current speed would never start a stopped car.
    pub fn scripted(&self) -> ScriptedFrame {
        let mut waypoints = Waypoints::new();
        let step_m = self.cfg.cruise_speed_mps * self.cfg.waypoint_dt_s;
        for i in 1..=self.cfg.num_waypoints {
            let (p, _) = self.route.sample(self.s_m + step_m * i as f64);
            let e = to_vehicle_ego(p, &self.state);
            // Capacity: num_waypoints <= MAX_PRED_LEN is validated.
            let _ = waypoints.push([e.x, e.y]);
        }
        ScriptedFrame {
            waypoints,
            red_light: self.red_light_detected(),
            target_ego_m: self.route_target_ego_m(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::light::LightSchedule;
    use nalgebra::Point2;

    const TICK_NS: u64 = 50_000_000; // a 20 Hz controller

    /// Pure pursuit on the route target (read in the NEAT ego frame, so this
    /// also checks the frame) plus a proportional speed loop: a test
    /// controller independent of neat-control.
    fn pure_pursuit(p: &Plant, v_ref: f64) -> Actuation {
        let t = p.route_target_ego_m();
        let (left, fwd) = (-(t.x as f64), -(t.y as f64));
        let ld2 = left * left + fwd * fwd;
        let curvature = 2.0 * left / ld2;
        let delta = (p.params().wheelbase_m * curvature).atan(); // + = left
        let steer = (-delta / p.params().max_steer_rad).clamp(-1.0, 1.0);
        let e = v_ref - p.state().speed_mps;
        Actuation {
            steer: steer as f32,
            throttle: (0.5 * e).clamp(0.0, 1.0) as f32,
            brake: if e < -1.0 { 0.5 } else { 0.0 },
            ..Actuation::default()
        }
    }

    /// Drives for `seconds` (braking once the route's end is reached);
    /// returns the largest |lateral error| before the end, overall and after
    /// the first 5 s.
    fn run(p: &mut Plant, seconds: f64, v_ref: f64) -> (f64, f64) {
        let (mut max_lat, mut max_lat_after_5s) = (0.0f64, 0.0f64);
        let ticks = (seconds * 1e9 / TICK_NS as f64) as u64;
        for _ in 0..ticks {
            let cmd = if p.tracking().finished {
                vehicle::FULL_BRAKE
            } else {
                pure_pursuit(p, v_ref)
            };
            p.set_command(cmd).unwrap();
            p.advance(TICK_NS).unwrap();
            let tr = p.tracking();
            if tr.finished {
                continue;
            }
            max_lat = max_lat.max(tr.lateral_error_m.abs());
            if tr.time_s > 5.0 {
                max_lat_after_5s = max_lat_after_5s.max(tr.lateral_error_m.abs());
            }
        }
        (max_lat, max_lat_after_5s)
    }

    fn plant(route: Route, light: Option<TrafficLight>) -> Plant {
        Plant::new(
            VehicleParams::default(),
            PlantConfig::default(),
            route,
            light,
        )
        .unwrap()
    }

    #[test]
    fn straight_line_stays_on() {
        let mut p = plant(Route::straight(300.0).unwrap(), None);
        let (max_lat, _) = run(&mut p, 20.0, 8.0);
        let tr = p.tracking();
        assert!(max_lat < 1e-6, "lateral drift {max_lat}");
        assert!(tr.heading_error_rad.abs() < 1e-9);
        assert!((tr.speed_mps - 8.0).abs() < 0.5, "speed {}", tr.speed_mps);
        assert!(tr.progress_m > 100.0 && !tr.stopped);
    }

    #[test]
    fn straight_line_recovers_from_offset() {
        let mut p = plant(Route::straight(300.0).unwrap(), None);
        let mut s = *p.state();
        s.position_m = Point2::new(1.5, 0.0); // 1.5 m right of the route
        p.set_state(s);
        assert!((p.tracking().lateral_error_m - 1.5).abs() < 1e-9);
        let (_, after) = run(&mut p, 15.0, 8.0);
        assert!(after < 0.1, "still {after} m off after 5 s");
    }

    #[test]
    fn curve_tracking_with_pure_pursuit() {
        // 20 m straight, a 30 m-radius left quarter, a 25 m-radius right half, straight.
        let route = Route::parse_spec("straight:20,left:30:90,right:25:180,straight:40").unwrap();
        let mut p = plant(route, None);
        let (max_lat, _) = run(&mut p, 45.0, 6.0);
        // Bound: the errors come from the curvature steps at the curve ends
        // (actuator lag 0.1 s, steer rate limit) and the S-bend reversal;
        // 0.38 m was measured, 0.6 m leaves margin yet stays far inside half
        // a 3.5 m lane. Pure pursuit's steady corner cut of a look-ahead
        // point off the path (ld^2 / 2R = 1.3 m here) does not apply: the
        // target lies on the route.
        assert!(max_lat < 0.6, "max lateral error {max_lat} m");
        let tr = p.tracking();
        assert!(tr.finished && tr.stopped, "{tr:?}");
    }

    #[test]
    fn stops_under_brake() {
        let mut p = plant(Route::straight(500.0).unwrap(), None);
        let mut s = *p.state();
        s.speed_mps = 10.0;
        p.set_state(s);
        p.set_command(vehicle::FULL_BRAKE).unwrap();
        let mut t_stop = None;
        for k in 1..=500 {
            p.advance(10_000_000).unwrap();
            if t_stop.is_none() && p.tracking().stopped {
                t_stop = Some(k as f64 * 0.01);
            }
        }
        let tr = p.tracking();
        let t_stop = t_stop.expect("vehicle never stopped");
        // v^2 / (2 a) = 6.25 m plus about v * tau_brake = 1.5 m of lag.
        assert!(
            tr.progress_m > 6.25 && tr.progress_m < 9.0,
            "{}",
            tr.progress_m
        );
        assert!(t_stop > 1.25 && t_stop < 1.6, "stopped after {t_stop} s");
        assert_eq!(tr.speed_mps, 0.0);
        let before = tr.progress_m;
        p.advance(1_000_000_000).unwrap();
        assert_eq!(p.tracking().progress_m, before, "a braked car stays put");
    }

    #[test]
    fn time_is_whole_steps_and_reproducible() {
        let mut a = plant(Route::straight(100.0).unwrap(), None);
        let mut b = a.clone();
        let cmd = Actuation {
            steer: 0.1,
            throttle: 0.6,
            ..Actuation::default()
        };
        a.set_command(cmd).unwrap();
        b.set_command(cmd).unwrap();
        a.advance_to(1_000_000_000).unwrap();
        for k in 1..=1000 {
            b.advance_to(k * 1_000_000 + 500_000).unwrap(); // partial steps wait
        }
        b.advance_to(1_000_000_000).unwrap();
        assert_eq!(a.time_ns(), b.time_ns());
        assert_eq!(a.state(), b.state());
        assert!(a.advance_to(5).is_err());
        let bad = Actuation {
            throttle: f32::INFINITY,
            ..Default::default()
        };
        assert!(a.set_command(bad).is_err());
        assert_eq!(a.command(), cmd, "refused command leaves the old one");
    }

    #[test]
    fn scripted_waypoints_follow_the_route_in_the_ego_frame() {
        let mut p = plant(Route::straight(100.0).unwrap(), None);
        let f = p.scripted();
        assert_eq!(f.waypoints.len(), 4);
        for (i, w) in f.waypoints.iter().enumerate() {
            // 6 m/s * 0.5 s = 3 m per waypoint, straight ahead (y negative).
            assert!(w[0].abs() < 1e-6, "{w:?}");
            assert!((w[1] + 3.0 * (i + 1) as f32).abs() < 1e-5, "{w:?}");
        }
        assert!((f.target_ego_m.y + 8.0).abs() < 1e-5 && f.target_ego_m.x.abs() < 1e-6);
        // Off to the left of a straight route: the route is to the right (x > 0).
        let mut s = *p.state();
        s.position_m = Point2::new(-2.0, 0.0);
        p.set_state(s);
        assert!(p
            .scripted()
            .waypoints
            .iter()
            .all(|w| (w[0] - 2.0).abs() < 1e-5));
        // On a right curve the far waypoints bend right.
        let p = plant(Route::parse_spec("right:10:90,straight:20").unwrap(), None);
        let w = p.scripted().waypoints;
        assert!(w[3][0] > w[0][0] && w[3][0] > 1.0, "{w:?}");
    }

    #[test]
    fn red_light_flag_follows_schedule_and_distance() {
        let light = TrafficLight {
            stop_line_s_m: 40.0,
            schedule: LightSchedule::red_then_green(10.0).unwrap(),
        };
        let mut p = plant(Route::straight(100.0).unwrap(), Some(light));
        // Stop line 36.1 m ahead of the bumper: too far to see.
        assert!(!p.scripted().red_light);
        let mut s = *p.state();
        s.position_m = Point2::new(0.0, 30.0); // line 6.1 m ahead
        p.set_state(s);
        assert!(p.scripted().red_light);
        assert!((p.tracking().to_stop_line_m.unwrap() - 6.1).abs() < 1e-9);
        p.advance_to(10_000_000_000).unwrap();
        assert_eq!(p.tracking().light, Some(LightPhase::Green));
        assert!(!p.scripted().red_light);
        let far = TrafficLight {
            stop_line_s_m: 200.0,
            schedule: LightSchedule::red_then_green(1.0).unwrap(),
        };
        let e = Plant::new(
            VehicleParams::default(),
            PlantConfig::default(),
            Route::straight(100.0).unwrap(),
            Some(far),
        )
        .unwrap_err();
        assert!(e.to_string().contains("stop_line_s_m"), "{e}");
    }
}
