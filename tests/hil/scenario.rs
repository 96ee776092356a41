//! A scenario's set-up and what its script can reach while it runs.

use super::*;

// ------------------------------------------------------------------ scenario

/// How the runtime runs in a scenario.
#[derive(Clone, Copy)]
pub enum RuntimeMode {
    /// `realtime::run` in this process for this many ticks.
    InProcess { ticks: u64 },
    /// `neat-rt run --config <toml>` as a child process (stopped by the script).
    Child,
}

/// A scenario: route, light, vehicle start, runtime.
#[derive(Clone, Copy)]
pub struct Setup {
    pub name: &'static str,
    pub route: &'static str,
    pub light: Option<&'static str>,
    /// Lateral offset of the vehicle at start, metres, positive right.
    pub start_offset_m: f64,
    pub runtime: RuntimeMode,
    /// The vehicle stream whose punctuality tells a guest stall (one the
    /// scenario does not fault): `VEHICLE_SPEED.id` or `DRIVER_HEARTBEAT.id`.
    pub stall_ref_id: u16,
    /// The precondition window ends at this mark (the injection); `None`:
    /// the whole run is the measurement (closed loop).
    pub quiet_until: Option<&'static str>,
    /// One environment variable for the child process (`RuntimeMode::Child`).
    pub child_env: Option<(&'static str, &'static str)>,
    /// The route target from GNSS (`route.source = "gnss"`): the vehicle's
    /// pose as NMEA through a pseudo-terminal into gpsd, the runtime's
    /// planner on gpsd's reports, `NEAT_RouteTarget` muted.
    pub gnss: bool,
    /// Perception reads these V4L2 cameras (`perception.source = "v4l2"`
    /// with `mode = "scripted"`): every result waits for a frame set, is
    /// stamped with its exposure time, and a camera fault is a perception
    /// error; the waypoints stay scripted.
    pub cameras: Option<fn() -> neat_cameras::CamerasConfig>,
}

impl Setup {
    /// A scenario on `route` with the runtime in process for `ticks`.
    pub fn new(name: &'static str, route: &'static str, ticks: u64) -> Self {
        Self {
            name,
            route,
            light: None,
            start_offset_m: 0.0,
            runtime: RuntimeMode::InProcess { ticks },
            stall_ref_id: VEHICLE_SPEED.id,
            quiet_until: Some("fault"),
            child_env: None,
            gnss: false,
            cameras: None,
        }
    }
}

/// Attempts per scenario: a repeat is made only when the guest stalled.
pub const MAX_ATTEMPTS: usize = 3;

/// A silence of the reference stream longer than the E2E timeout (3 cycles
/// of 20 ms) is a guest stall: the vehicle thread runs at FIFO priority and
/// does nothing else, so only a descheduled guest (an overloaded host)
/// silences it that long, and the runtime then rightly sees a vehicle fault.
pub const STALL_US: u64 = 60_000;

/// What the scenario script can reach while the run goes on.
pub struct Ctl {
    pub bus: Bus,
    pub controls: Arc<NodeControls>,
    pub snapshot: Arc<Mutex<Snapshot>>,
    pub perception: Arc<PerceptionCtl>,
    pub marks: Mutex<HashMap<&'static str, (u64, u64)>>,
    pub done: AtomicBool,
    pub child_pid: AtomicU32,
    pub child_exit: Mutex<Option<std::process::ExitStatus>>,
    /// Stop the GNSS feed (a lost fix).
    pub gnss_stop: AtomicBool,
    /// UTC time of the last fix the feed wrote, µs (bus time).
    pub gnss_last_fix_us: AtomicU64,
}

impl Ctl {
    /// Records a named instant (monotonic ns, bus-time µs).
    pub fn mark(&self, name: &'static str) -> u64 {
        let m = monotonic_ns();
        let r = realtime_us();
        self.marks
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name, (m, r));
        r
    }

    pub fn snap(&self) -> Snapshot {
        self.snapshot
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Waits for `cond` on the vehicle's view; panics naming `what` on timeout.
    pub fn wait(&self, what: &str, timeout: Duration, cond: impl Fn(&Snapshot) -> bool) {
        let t0 = Instant::now();
        loop {
            if cond(&self.snap()) {
                return;
            }
            assert!(
                !self.done.load(Ordering::SeqCst),
                "run ended while waiting for {what}"
            );
            assert!(
                t0.elapsed() < timeout,
                "timed out after {timeout:?} waiting for {what} (vehicle sees {:?})",
                self.snap().runtime_state
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Sleeps `d` unless the run ends first.
    pub fn hold(&self, d: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < d && !self.done.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn state_is(s: RuntimeState) -> impl Fn(&Snapshot) -> bool {
        move |x| x.runtime_state == Some(s)
    }

    /// The driver engages once the runtime is in Standby; returns when the
    /// vehicle follows Engaged commands and drives faster than `speed_mps`.
    pub fn engage(&self, speed_mps: f64) {
        self.wait(
            "runtime Standby",
            Duration::from_secs(20),
            Self::state_is(RuntimeState::Standby),
        );
        self.controls.engage_request.store(true, Ordering::SeqCst);
        self.wait(
            "runtime Engaged",
            Duration::from_secs(5),
            Self::state_is(RuntimeState::Engaged),
        );
        self.mark("engaged");
        self.wait(
            &format!("speed > {speed_mps} m/s"),
            Duration::from_secs(10),
            |s| s.speed_mps > speed_mps,
        );
    }
}
