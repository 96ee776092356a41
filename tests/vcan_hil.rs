//! Hardware-in-the-loop tests over real SocketCAN (the kernel's vcan driver,
//! `tests/vm/run.sh`): the real-time runtime (`realtime::run`, the task set of
//! `neat-rt run`) in this process with scripted perception, the simulated
//! vehicle (`neat-plant`'s [`VehicleNode`]) on its own thread polled every
//! 5 ms in real time, and `candump -L` as a child process recording every
//! frame with its kernel receive timestamp. The SIGTERM test runs
//! `neat-rt run --config` as a child process instead, this process being the
//! vehicle.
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

use neat_can::codec::{Actuation as ActuationMsg, DriverHeartbeat, RuntimeState, RuntimeStatus};
use neat_can::spec::{ACTUATION, DRIVER_HEARTBEAT, ROUTE_TARGET, RUNTIME_STATUS, VEHICLE_SPEED};
use neat_can::{CanError, CanFrame, CanRx, CanTx, IdFilter, RxEvent, VirtualBus};
use neat_plant::can::{
    NodeConfig, NodeControls, VehicleNode, MSG_HEARTBEAT, MSG_ROUTE_TARGET, MSG_SPEED,
};
use neat_plant::{
    LightPhase, Plant, PlantConfig, Route, ScriptedFrame, TrafficLight, VehicleParams,
};
use neat_runtime::config::RuntimeConfig;
use neat_runtime::realtime::{self, RunOptions, RunSummary};
use neat_runtime::rt::monotonic_ns;
use neat_runtime::{EgoState, Faults, Perceived, ScriptedPerception, TickRecord};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Control period of every run, µs.
const PERIOD_US: u64 = 50_000;
/// The reaction contract: 2 control periods, µs.
const CONTRACT_US: u64 = 2 * PERIOD_US;
/// Plant poll period (the node publishes at its DBC rates from these polls).
const PLANT_POLL: Duration = Duration::from_millis(5);

// ------------------------------------------------------------------ output

/// Writes one result line to stderr, bypassing the test harness's capture
/// (which only captures the `print!` family), so the VM log keeps it.
fn report(line: &str) {
    let mut e = std::io::stderr().lock();
    let _ = writeln!(e, "HIL {line}");
}

/// Panics seen in any thread of this process (the runtime's threads swallow
/// their join results, so "no panic" is proven by this hook).
static PANICS: AtomicU64 = AtomicU64::new(0);

fn count_panics() {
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
static SERIAL: Mutex<()> = Mutex::new(());

// ------------------------------------------------------------------ clocks

/// `CLOCK_REALTIME` now, µs (the clock of candump's kernel timestamps).
fn realtime_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// Realtime minus monotonic, µs (the tightest of a few bracketed samples).
fn clock_offset_us() -> i64 {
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

// ------------------------------------------------------------------ transport

/// The bus under test.
#[derive(Clone)]
enum Bus {
    /// A SocketCAN interface (vcan in the guest).
    Vcan(String),
    /// The in-process virtual bus (development without vcan).
    Virtual(VirtualBus),
}

impl Bus {
    fn from_env() -> Self {
        match std::env::var("NEAT_HIL_TRANSPORT").as_deref() {
            Ok("virtual") => Bus::Virtual(VirtualBus::new(4096)),
            _ => Bus::Vcan(std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into())),
        }
    }

    /// Takes the interface down or up.
    fn set_up(&self, up: bool) {
        match self {
            Bus::Vcan(iface) => {
                let st = Command::new("ip")
                    .args(["link", "set", iface, if up { "up" } else { "down" }])
                    .status()
                    .expect("run `ip link set`");
                assert!(st.success(), "ip link set {iface} up={up}: {st}");
            }
            Bus::Virtual(b) => b.set_up(up),
        }
    }
}

/// One recorded frame: bus time (realtime µs) and the frame.
#[derive(Debug, Clone, Copy)]
struct BusFrame {
    t_us: u64,
    frame: CanFrame,
}

/// Records every frame on the bus with its bus time.
enum Recorder {
    Candump {
        child: Child,
        path: PathBuf,
    },
    Tap {
        stop: Arc<AtomicBool>,
        handle: std::thread::JoinHandle<Vec<BusFrame>>,
    },
}

impl Recorder {
    fn start(bus: &Bus, dir: &Path) -> Self {
        match bus {
            Bus::Vcan(iface) => {
                let path = dir.join("candump.log");
                let out = std::fs::File::create(&path).expect("create candump log");
                // -L: log format on stdout (kernel timestamps); -D: keep
                // running while the interface is down.
                let child = Command::new("candump")
                    .args(["-L", "-D", iface])
                    .stdout(Stdio::from(out))
                    .stderr(Stdio::null())
                    .spawn()
                    .expect("start candump (can-utils)");
                // No readiness signal: give it time to open its socket. The
                // analyses check that the log covers the fault window.
                std::thread::sleep(Duration::from_millis(300));
                Recorder::Candump { child, path }
            }
            Bus::Virtual(b) => {
                let (_tx, mut rx) = b.open(&[], false);
                let stop = Arc::new(AtomicBool::new(false));
                let s2 = stop.clone();
                let handle = std::thread::spawn(move || {
                    let mut v = Vec::new();
                    while !s2.load(Ordering::SeqCst) {
                        while let Some(ev) = rx.try_recv() {
                            if let Ok(RxEvent::Frame(f)) = ev {
                                v.push(BusFrame {
                                    t_us: realtime_us(),
                                    frame: f,
                                });
                            }
                        }
                        std::thread::sleep(Duration::from_micros(500));
                    }
                    v
                });
                Recorder::Tap { stop, handle }
            }
        }
    }

    fn finish(self) -> BusLog {
        match self {
            Recorder::Candump { mut child, path } => {
                // SIGTERM (not SIGKILL) so candump flushes its output.
                let _ = Command::new("kill")
                    .args(["-TERM", &child.id().to_string()])
                    .status();
                let _ = child.wait();
                let f = std::fs::File::open(&path).expect("open candump log");
                let recs = neat_can::candump::read_log(std::io::BufReader::new(f))
                    .expect("parse candump log");
                BusLog {
                    frames: recs
                        .into_iter()
                        .filter_map(|r| match r.event {
                            RxEvent::Frame(frame) => Some(BusFrame {
                                t_us: r.t_us,
                                frame,
                            }),
                            _ => None,
                        })
                        .collect(),
                }
            }
            Recorder::Tap { stop, handle } => {
                stop.store(true, Ordering::SeqCst);
                BusLog {
                    frames: handle.join().expect("recorder thread"),
                }
            }
        }
    }
}

/// The recorded bus traffic of one run, in bus-time order.
struct BusLog {
    frames: Vec<BusFrame>,
}

impl BusLog {
    fn with_id(&self, id: u16) -> impl Iterator<Item = &BusFrame> + '_ {
        self.frames
            .iter()
            .filter(move |f| f.frame.id().raw() == u32::from(id))
    }

    /// Decoded actuation frames.
    fn actuations(&self) -> Vec<(u64, ActuationMsg)> {
        self.with_id(ACTUATION.id)
            .filter_map(|f| Some((f.t_us, neat_can::decode::<ActuationMsg>(&f.frame).ok()?.0)))
            .collect()
    }

    /// Decoded status frames.
    fn statuses(&self) -> Vec<(u64, RuntimeStatus)> {
        self.with_id(RUNTIME_STATUS.id)
            .filter_map(|f| Some((f.t_us, neat_can::decode::<RuntimeStatus>(&f.frame).ok()?.0)))
            .collect()
    }

    /// The first safe-stop actuation frame (SafeStop, throttle 0, brake > 0)
    /// at or after `t_us`.
    fn first_safe_stop_after(&self, t_us: u64) -> Option<(u64, ActuationMsg)> {
        self.actuations()
            .into_iter()
            .find(|(t, a)| *t >= t_us && is_safe_stop(a))
    }

    /// The first status frame at or after `t_us`.
    fn status_after(&self, t_us: u64) -> Option<(u64, RuntimeStatus)> {
        self.statuses().into_iter().find(|(t, _)| *t >= t_us)
    }

    /// Bus time of the last frame with `id` before `t_us`.
    fn last_before(&self, id: u16, t_us: u64) -> Option<u64> {
        self.with_id(id)
            .filter(|f| f.t_us < t_us)
            .map(|f| f.t_us)
            .last()
    }

    fn span_us(&self) -> (u64, u64) {
        (
            self.frames.first().map_or(0, |f| f.t_us),
            self.frames.last().map_or(0, |f| f.t_us),
        )
    }
}

fn is_safe_stop(a: &ActuationMsg) -> bool {
    a.state == RuntimeState::SafeStop && a.throttle == 0.0 && a.brake > 0.0
}

/// The alive counter of a frame (the low nibble of byte 1 for every message
/// of can/neat.dbc), read without checking the CRC.
fn counter_of(f: &CanFrame) -> u8 {
    f.data()[1] & 0x0F
}

// ------------------------------------------------------------------ vehicle

/// What the vehicle thread shares after every poll.
#[derive(Debug, Clone, Default)]
struct Snapshot {
    /// Scripted perception from the route geometry (None before the first poll).
    scripted: Option<ScriptedFrame>,
    /// The vehicle's pose (what the GNSS feed reports).
    state: Option<neat_plant::VehicleState>,
    /// State carried by the last valid actuation frame the vehicle received.
    runtime_state: Option<RuntimeState>,
    /// Vehicle speed, m/s.
    speed_mps: f64,
}

/// One plant sample (every poll).
#[derive(Debug, Clone, Copy)]
struct Sample {
    /// Monotonic time, ns.
    t_ns: u64,
    lateral_m: f64,
    progress_m: f64,
    speed_mps: f64,
    to_stop_line_m: Option<f64>,
    light: Option<LightPhase>,
}

struct VehicleOut {
    samples: Vec<Sample>,
    tx_errors: u64,
    actuation_ok: u64,
}

/// Runs the node on `open`'s transport until `stop`, on a current-thread
/// tokio runtime (neat-plant's `run`).
fn drive_vehicle<T: CanTx, R: CanRx>(
    open: impl FnOnce() -> Result<(T, R), CanError>,
    mut node: VehicleNode,
    controls: &NodeControls,
    snapshot: &Mutex<Snapshot>,
    stop: &AtomicBool,
) -> VehicleOut {
    // The vehicle stands for an ECU with its own hard timing: real-time
    // priority (below the runtime's control task) where permitted, so that
    // its 20 ms messages stay punctual in a loaded guest. Refusal is a
    // warning; the bus-gap figures in the report show the punctuality.
    let _ = neat_runtime::rt::apply_realtime(
        &neat_runtime::rt::RtPolicy {
            fifo_priority: 70,
            cpu: None,
            mlockall: false,
        },
        "hil-vehicle",
    );
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let mut samples = Vec::with_capacity(8192);
    rt.block_on(async {
        let (mut tx, mut rx) = open().expect("vehicle: open bus");
        let stop_fut = async {
            while !stop.load(Ordering::SeqCst) {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        };
        neat_plant::can::run(
            &mut node,
            controls,
            &mut tx,
            &mut rx,
            PLANT_POLL,
            || monotonic_ns() / 1000,
            stop_fut,
            |n| {
                let tr = n.plant().tracking();
                samples.push(Sample {
                    t_ns: monotonic_ns(),
                    lateral_m: tr.lateral_error_m,
                    progress_m: tr.progress_m,
                    speed_mps: tr.speed_mps,
                    to_stop_line_m: tr.to_stop_line_m,
                    light: tr.light,
                });
                let mut s = snapshot.lock().unwrap_or_else(|e| e.into_inner());
                s.scripted = Some(n.plant().scripted());
                s.state = Some(*n.plant().state());
                s.runtime_state = n.last_command().map(|c| c.state);
                s.speed_mps = tr.speed_mps;
            },
        )
        .await;
    });
    VehicleOut {
        samples,
        tx_errors: node.stats().tx_errors,
        actuation_ok: node.stats().actuation_ok,
    }
}

// ------------------------------------------------------------------ perception

/// Perception fault modes.
const PERC_OK: u8 = 0;
const PERC_NAN: u8 = 1;
const PERC_STALL: u8 = 2;

/// Fault injection into the scripted perception closure.
#[derive(Default)]
struct PerceptionCtl {
    mode: AtomicU8,
    /// Capture time (monotonic ns) of the latest good result.
    last_good_capture_ns: AtomicU64,
    /// Monotonic ns when the first faulty result was produced / the stall began.
    first_bad_ns: AtomicU64,
    /// Capture time of the last good result before the first fault.
    last_good_before_fault_ns: AtomicU64,
    /// The run is over: end any stall.
    done: AtomicBool,
}

impl PerceptionCtl {
    /// On the first faulty call: remembers when, and the last good capture
    /// before it (calls are sequential on the perception thread).
    fn note_first_bad(&self) {
        let now = monotonic_ns();
        if self
            .first_bad_ns
            .compare_exchange(0, now, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
        {
            self.last_good_before_fault_ns.store(
                self.last_good_capture_ns.load(Ordering::SeqCst),
                Ordering::SeqCst,
            );
        }
    }
}

fn scripted_perception(
    snapshot: Arc<Mutex<Snapshot>>,
    ctl: Arc<PerceptionCtl>,
) -> ScriptedPerception<impl FnMut(&EgoState) -> Perceived + Send> {
    ScriptedPerception::new(move |ego: &EgoState| {
        let mode = ctl.mode.load(Ordering::SeqCst);
        match mode {
            PERC_NAN => {
                ctl.note_first_bad();
                return Perceived::NonFinite;
            }
            PERC_STALL => {
                ctl.note_first_bad();
                // The injected delay: this call does not return until the
                // stall is lifted (or the run ends).
                while ctl.mode.load(Ordering::SeqCst) == PERC_STALL
                    && !ctl.done.load(Ordering::SeqCst)
                {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            _ => {}
        }
        let s = snapshot
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .scripted
            .clone();
        match s {
            Some(s) => {
                // A call that began healthy publishes a good result even if
                // a fault is injected meanwhile.
                if mode == PERC_OK {
                    ctl.last_good_capture_ns.store(ego.now_ns, Ordering::SeqCst);
                }
                Perceived::Ok {
                    waypoints: s.waypoints,
                    red_light: s.red_light,
                }
            }
            None => Perceived::Failed,
        }
    })
}

// ------------------------------------------------------------------ gnss

/// The GNSS side of a bench: the plant's route as a route file, a
/// pseudo-terminal carrying the vehicle's NMEA, and gpsd reading it.
struct GnssBench {
    gpsd: Child,
    port: u16,
    nmea: neat_plant::nmea_out::NmeaOut,
    planner: neat_route::RoutePlanner,
}

/// NMEA fixes per second of the feed.
const GNSS_FIX_PERIOD: Duration = Duration::from_millis(100);

impl GnssBench {
    fn start(dir: &Path, route: &Route) -> Self {
        let route_file = dir.join("route.geojson");
        let spacing_m = PlantConfig::default().target_ahead_m;
        std::fs::write(
            &route_file,
            neat_plant::nmea::route_geojson(route, spacing_m),
        )
        .expect("write route file");
        let points = neat_route::read_route_file(&route_file).expect("read route file");
        let planner = neat_route::RoutePlanner::official(&points).expect("planner");
        let (nmea, device) =
            neat_plant::nmea_out::NmeaOut::pty(&dir.join("gps0")).expect("NMEA pseudo-terminal");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("free port")
            .port();
        let gpsd_bin = ["gpsd", "/usr/sbin/gpsd"]
            .into_iter()
            .find(|b| Command::new(b).arg("-V").output().is_ok())
            .expect("gpsd (Debian package gpsd) on PATH or in /usr/sbin");
        // -N foreground, -n read the device without a client, -b read-only
        // (no probing writes), -S port, -F its control socket.
        let gpsd = Command::new(gpsd_bin)
            .args(["-N", "-n", "-b", "-S", &port.to_string(), "-F"])
            .arg(dir.join("gpsd.sock"))
            .arg(&device)
            .stdout(Stdio::null())
            .stderr(Stdio::from(
                std::fs::File::create(dir.join("gpsd.err")).expect("gpsd.err"),
            ))
            .spawn()
            .expect("start gpsd");
        let t0 = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "gpsd does not listen on {port}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        report(&format!(
            "gnss bench: gpsd on port {port} reading {} ({} route points every {spacing_m} m)",
            device.display(),
            points.len()
        ));
        Self {
            gpsd,
            port,
            nmea,
            planner,
        }
    }

    fn options(&self) -> realtime::GnssOptions {
        let r = neat_route::RouteConfig::default();
        realtime::GnssOptions {
            gpsd: format!("127.0.0.1:{}", self.port),
            planner: self.planner.clone(),
            limits: neat_runtime::gnss::GnssLimits {
                max_fix_age_ns: r.max_fix_age_ms * 1_000_000,
                max_off_route_m: r.max_off_route_m as f32,
            },
        }
    }

    /// Writes the vehicle's pose every [`GNSS_FIX_PERIOD`] until the run
    /// ends or the script stops the feed. Fix times are whole centiseconds
    /// (NMEA's resolution), so the recorded time is the one gpsd reports.
    fn feed(&self, ctl: &Ctl) {
        while !ctl.done.load(Ordering::SeqCst) {
            if !ctl.gnss_stop.load(Ordering::SeqCst) {
                if let Some(state) = ctl.snap().state {
                    let utc_us = realtime_us() / 10_000 * 10_000;
                    let utc = std::time::UNIX_EPOCH + Duration::from_micros(utc_us);
                    let mut burst = String::new();
                    neat_plant::nmea::write_fix(&mut burst, &state, utc);
                    self.nmea.send(burst);
                    ctl.gnss_last_fix_us.store(utc_us, Ordering::SeqCst);
                }
            }
            std::thread::sleep(GNSS_FIX_PERIOD);
        }
    }
}

impl Drop for GnssBench {
    fn drop(&mut self) {
        let _ = self.gpsd.kill();
        let _ = self.gpsd.wait();
    }
}

// ------------------------------------------------------------------ scenario

/// How the runtime runs in a scenario.
#[derive(Clone, Copy)]
enum RuntimeMode {
    /// `realtime::run` in this process for this many ticks.
    InProcess { ticks: u64 },
    /// `neat-rt run --config <toml>` as a child process (stopped by the script).
    Child,
}

/// A scenario: route, light, vehicle start, runtime.
#[derive(Clone, Copy)]
struct Setup {
    name: &'static str,
    route: &'static str,
    light: Option<&'static str>,
    /// Lateral offset of the vehicle at start, metres, positive right.
    start_offset_m: f64,
    runtime: RuntimeMode,
    /// The vehicle stream whose punctuality tells a guest stall (one the
    /// scenario does not fault): `VEHICLE_SPEED.id` or `DRIVER_HEARTBEAT.id`.
    stall_ref_id: u16,
    /// The precondition window ends at this mark (the injection); `None`:
    /// the whole run is the measurement (closed loop).
    quiet_until: Option<&'static str>,
    /// One environment variable for the child process (`RuntimeMode::Child`).
    child_env: Option<(&'static str, &'static str)>,
    /// The route target from GNSS (`route.source = "gnss"`): the vehicle's
    /// pose as NMEA through a pseudo-terminal into gpsd, the runtime's
    /// planner on gpsd's reports, `NEAT_RouteTarget` muted.
    gnss: bool,
}

impl Setup {
    /// A scenario on `route` with the runtime in process for `ticks`.
    fn new(name: &'static str, route: &'static str, ticks: u64) -> Self {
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
        }
    }
}

/// Attempts per scenario: a repeat is made only when the guest stalled.
const MAX_ATTEMPTS: usize = 3;

/// A silence of the reference stream longer than the E2E timeout (3 cycles
/// of 20 ms) is a guest stall: the vehicle thread runs at FIFO priority and
/// does nothing else, so only a descheduled guest (an overloaded host)
/// silences it that long, and the runtime then rightly sees a vehicle fault.
const STALL_US: u64 = 60_000;

/// What the scenario script can reach while the run goes on.
struct Ctl {
    bus: Bus,
    controls: Arc<NodeControls>,
    snapshot: Arc<Mutex<Snapshot>>,
    perception: Arc<PerceptionCtl>,
    marks: Mutex<HashMap<&'static str, (u64, u64)>>,
    done: AtomicBool,
    child_pid: AtomicU32,
    child_exit: Mutex<Option<std::process::ExitStatus>>,
    /// Stop the GNSS feed (a lost fix).
    gnss_stop: AtomicBool,
    /// UTC time of the last fix the feed wrote, µs (bus time).
    gnss_last_fix_us: AtomicU64,
}

impl Ctl {
    /// Records a named instant (monotonic ns, bus-time µs).
    fn mark(&self, name: &'static str) -> u64 {
        let m = monotonic_ns();
        let r = realtime_us();
        self.marks
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name, (m, r));
        r
    }

    fn snap(&self) -> Snapshot {
        self.snapshot
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Waits for `cond` on the vehicle's view; panics naming `what` on timeout.
    fn wait(&self, what: &str, timeout: Duration, cond: impl Fn(&Snapshot) -> bool) {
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
    fn hold(&self, d: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < d && !self.done.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn state_is(s: RuntimeState) -> impl Fn(&Snapshot) -> bool {
        move |x| x.runtime_state == Some(s)
    }

    /// The driver engages once the runtime is in Standby; returns when the
    /// vehicle follows Engaged commands and drives faster than `speed_mps`.
    fn engage(&self, speed_mps: f64) {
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

/// What a scenario produced.
struct Outcome {
    name: &'static str,
    log: BusLog,
    summary: Option<RunSummary>,
    telemetry: Vec<TickRecord>,
    samples: Vec<Sample>,
    marks: HashMap<&'static str, (u64, u64)>,
    /// Realtime minus monotonic, µs.
    offset_us: i64,
    perc_last_good_capture_ns: u64,
    perc_first_bad_ns: u64,
    child_exit: Option<std::process::ExitStatus>,
    child_output: String,
    vehicle_tx_errors: u64,
    vehicle_actuation_ok: u64,
    /// UTC time of the last fix the GNSS feed wrote, µs (0: no feed).
    gnss_last_fix_us: u64,
}

impl Outcome {
    /// Bus time of a mark.
    fn mark_us(&self, name: &str) -> u64 {
        self.marks
            .get(name)
            .unwrap_or_else(|| panic!("{}: no mark `{name}`", self.name))
            .1
    }

    /// Monotonic ns -> bus time µs.
    fn to_bus_us(&self, mono_ns: u64) -> u64 {
        ((mono_ns / 1000) as i64 + self.offset_us) as u64
    }

    /// Prints the run's timing health (overruns, wake-up latency).
    fn report_timing(&self) {
        if let Some(s) = &self.summary {
            let [min, p50, p99, _, max] = s.wake_latency.percentiles();
            report(&format!(
                "{}: ticks {} overruns {} wake-up latency us min {:.0} p50 {:.0} p99 {:.0} max {:.0}; frames sent {} tx errors {} rx dropped {} perception {} results; fifo={}; vehicle accepted {} actuation frames",
                self.name,
                s.ticks,
                s.overruns,
                min as f64 / 1e3,
                p50 as f64 / 1e3,
                p99 as f64 / 1e3,
                max as f64 / 1e3,
                s.frames_sent,
                s.tx_errors,
                s.rx_dropped,
                s.perception_frames,
                s.granted.fifo,
                self.vehicle_actuation_ok,
            ));
            report(&format!(
                "{}: faults seen {}; final state {:?}",
                self.name, s.faults_seen, s.final_state
            ));
        }
        // Input punctuality on the bus: the vehicle's 20 ms messages.
        let gap = |id: u16| {
            let t: Vec<u64> = self.log.with_id(id).map(|f| f.t_us).collect();
            // Saturating: the capture clock (CLOCK_REALTIME in candump) may
            // step back in the guest; a report must not panic on it.
            t.windows(2)
                .map(|w| w[1].saturating_sub(w[0]))
                .max()
                .unwrap_or(0)
        };
        let (a, b) = self.log.span_us();
        report(&format!(
            "{}: bus log {:.1} s, {} frames; largest gap speed {:.1} ms, heartbeat {:.1} ms, actuation {:.1} ms (includes injected silences); status changes: {}",
            self.name,
            b.saturating_sub(a) as f64 * 1e-6,
            self.log.frames.len(),
            gap(VEHICLE_SPEED.id) as f64 / 1e3,
            gap(DRIVER_HEARTBEAT.id) as f64 / 1e3,
            gap(ACTUATION.id) as f64 / 1e3,
            self.fault_changes(8)
        ));
    }

    /// The precondition (engaged and healthy until the injection, or for the
    /// whole closed-loop run) broken, from telemetry: any fault before the
    /// `quiet_until` mark. Without injection only the guest's scheduling
    /// explains one (inputs seen late by the runtime's I/O thread, a stale
    /// perception result, an overrun); the runtime then rightly safe-stops.
    /// A runtime that faulted by itself would fail every attempt, reported.
    fn runtime_stall(&self, quiet_until: Option<&str>) -> Option<String> {
        let from = self.marks.get("engaged")?.0;
        let until = quiet_until
            .and_then(|m| self.marks.get(m).map(|x| x.0))
            .unwrap_or(u64::MAX);
        let r = self.telemetry.iter().find(|r| {
            r.woke_ns > from
                && r.woke_ns < until
                && Faults(r.faults.0 & !Faults::SHUTDOWN.0) != Faults::NONE
        })?;
        Some(format!(
            "fault before the injection, tick at {:+.2} s after engaging: faults {}, perception result {:.1} ms old, {} overruns so far, wake-up {:.1} ms late",
            (r.woke_ns - from) as f64 * 1e-9,
            r.faults,
            r.perception_age_ns as f64 / 1e6,
            r.overruns,
            r.woke_ns.saturating_sub(r.deadline_ns) as f64 / 1e6
        ))
    }

    /// The runtime's own word on the bus, for a runtime without in-process
    /// telemetry (the child process): an actuation frame in SafeStop after it
    /// first engaged and before `quiet_until` (the injection) means it
    /// faulted by itself before the injection, as `runtime_stall` sees in
    /// telemetry. Only for scenarios with an injection mark.
    fn bus_stall(&self, quiet_until: Option<&str>) -> Option<String> {
        let until = self.marks.get(quiet_until?).map_or(u64::MAX, |x| x.1);
        let acts = self.log.actuations();
        let engaged = acts
            .iter()
            .find(|(_, a)| a.state == RuntimeState::Engaged)?
            .0;
        let (t, _) = acts
            .iter()
            .find(|(t, a)| *t > engaged && *t < until && a.state == RuntimeState::SafeStop)?;
        Some(format!(
            "runtime in SafeStop before the injection, {:+.2} s after first engaging (bus)",
            (*t - engaged) as f64 * 1e-6
        ))
    }

    /// The largest silence of frames `id` within `[from_us, until_us]` and
    /// where it ended.
    fn largest_gap(&self, id: u16, from_us: u64, until_us: u64) -> Option<(u64, u64)> {
        let t: Vec<u64> = self
            .log
            .with_id(id)
            .map(|f| f.t_us)
            .filter(|t| *t >= from_us && *t <= until_us)
            .collect();
        t.windows(2)
            .map(|w| (w[1].saturating_sub(w[0]), w[1]))
            .max()
    }

    /// The first `n` changes of state or fault set in the status frames, relative
    /// to engagement (or the log start).
    fn fault_changes(&self, n: usize) -> String {
        let t0 = self
            .marks
            .get("engaged")
            .map(|m| m.1)
            .unwrap_or(self.log.span_us().0);
        let mut out = String::new();
        let mut last = None;
        let mut k = 0;
        for (t, st) in self.log.statuses() {
            if last != Some((st.fault_bits, st.state)) {
                last = Some((st.fault_bits, st.state));
                if k < n {
                    out.push_str(&format!(
                        "[{:+.2} s {:?} {}] ",
                        (t as f64 - t0 as f64) * 1e-6,
                        st.state,
                        Faults(u32::from(st.fault_bits))
                    ));
                }
                k += 1;
            }
        }
        out
    }

    /// Asserts no panic, a full run, and frames on the bus from before `t_us`.
    fn assert_sane(&self, covers_from_us: u64) {
        assert_eq!(
            PANICS.load(Ordering::SeqCst),
            0,
            "{}: a thread panicked",
            self.name
        );
        if let Some(s) = &self.summary {
            assert!(
                s.ticks >= 3,
                "{}: control task ran {} ticks",
                self.name,
                s.ticks
            );
        }
        let (a, b) = self.log.span_us();
        assert!(
            a < covers_from_us && b > covers_from_us,
            "{}: bus log ({a}..{b}) does not cover {covers_from_us}",
            self.name
        );
    }

    /// Checks one fault: safe stop within the contract of `detect_us` and
    /// `fault` named in the next status frame. Returns the reaction, µs.
    fn check_fault(&self, what: &str, detect_us: u64, fault: Faults) -> u64 {
        self.assert_sane(detect_us);
        let (t_ss, a) = self
            .log
            .first_safe_stop_after(detect_us.saturating_sub(CONTRACT_US))
            .unwrap_or_else(|| panic!("{what}: no safe-stop actuation frame on the bus"));
        assert!(
            t_ss >= detect_us,
            "{what}: safe stop at {t_ss} before the fault was detectable at {detect_us} (other cause?)"
        );
        let reaction = t_ss - detect_us;
        let (t_st, st) = self
            .log
            .status_after(t_ss)
            .unwrap_or_else(|| panic!("{what}: no status frame after the safe stop"));
        let named = Faults(u32::from(st.fault_bits));
        report(&format!(
            "{what}: reaction {:.1} ms (detectable -> first safe-stop frame: throttle {}, brake {:.2}); status {:.1} ms later names {named}",
            reaction as f64 / 1e3,
            a.throttle,
            a.brake,
            (t_st - t_ss) as f64 / 1e3
        ));
        self.report_timing();
        assert!(
            reaction <= CONTRACT_US,
            "{what}: reaction {:.1} ms exceeds 2 control periods",
            reaction as f64 / 1e3
        );
        assert!(
            named.contains(fault),
            "{what}: status frame faults {named} lack {fault}"
        );
        assert_eq!(st.state, RuntimeState::SafeStop, "{what}: status state");
        reaction
    }
}

fn runtime_options(ticks: u64, telemetry: &Path) -> RunOptions {
    let mut cfg = RuntimeConfig::default();
    cfg.can.transport = "socketcan".into();
    cfg.perception.mode = "scripted".into();
    // The lockstep fault tests' setting: one bad frame is a fault.
    cfg.inputs.max_consecutive_errors = 1;
    cfg.validate().expect("test runtime config");
    RunOptions {
        params: cfg.control_params(),
        controller: neat_models::ControllerConfig::default(),
        // The configured priorities, but no core pinning: in a TCG guest the
        // host deschedules single vCPUs for up to hundreds of ms, and a
        // pinned thread cannot move to the other vCPU meanwhile.
        rt_control: neat_runtime::rt::RtPolicy {
            cpu: None,
            ..cfg.realtime.control
        },
        rt_perception: neat_runtime::rt::RtPolicy {
            cpu: None,
            ..cfg.realtime.perception
        },
        // The configured request (the guest's own power management).
        cpu_latency_max_us: cfg.cpu_latency_max_us(),
        // Scripted perception at the control rate (the model's rate on the
        // vehicle computer is lower; the age check covers that).
        perception_min_period_ns: 50_000_000,
        perception_watchdog_ns: cfg.perception_watchdog_ns(),
        inject_panic: None,
        exit_safe_stop_periods: cfg.control.exit_safe_stop_periods,
        max_ticks: Some(ticks),
        telemetry_path: Some(telemetry.to_path_buf()),
        log_path: None,
        recording: Default::default(),
    }
}

fn runtime_in_process(
    bus: &Bus,
    opts: &RunOptions,
    gnss: Option<realtime::GnssOptions>,
    perception: ScriptedPerception<impl FnMut(&EgoState) -> Perceived + Send + 'static>,
) -> RunSummary {
    match bus {
        Bus::Vcan(iface) => {
            let iface = iface.clone();
            realtime::run_with_gnss(
                opts,
                gnss,
                move || {
                    neat_can::socketcan_bus::open(
                        &neat_can::socketcan_bus::SocketCanConfig::for_node(
                            &iface,
                            neat_can::Node::Neat,
                        ),
                    )
                },
                perception,
            )
        }
        Bus::Virtual(b) => {
            let b = b.clone();
            realtime::run_with_gnss(opts, gnss, move || Ok(b.open(&[], true)), perception)
        }
    }
    .expect("realtime::run")
}

/// Runs a scenario: up to [`MAX_ATTEMPTS`] attempts, repeating only an
/// attempt whose precondition window (engagement to `quiet_until`, or the
/// whole run) shows a guest stall; each discarded attempt is reported with
/// its numbers. A script failure in an unspoiled attempt fails the test.
fn run_scenario(setup: Setup, script: impl Fn(&Ctl) + Sync) -> Outcome {
    let mut stalls = Vec::new();
    for attempt in 1..=MAX_ATTEMPTS {
        let (o, failure) = run_attempt(setup, &script);
        let until = setup
            .quiet_until
            .and_then(|m| o.marks.get(m).map(|x| x.1))
            .unwrap_or(o.log.span_us().1);
        let from = o.marks.get("engaged").map_or(o.log.span_us().0, |x| x.1);
        let stall = match o.largest_gap(setup.stall_ref_id, from, until) {
            Some((gap, at)) if gap > STALL_US => Some(format!(
                "frames {:#x} silent {:.1} ms at {:+.2} s after engaging",
                setup.stall_ref_id,
                gap as f64 / 1e3,
                (at as f64 - from as f64) * 1e-6
            )),
            _ => o
                .runtime_stall(setup.quiet_until)
                .or_else(|| o.bus_stall(setup.quiet_until)),
        };
        match stall {
            Some(stall) => {
                let what = format!(
                    "attempt {attempt}: guest stall, {stall}{}",
                    if failure.is_some() {
                        " (script failed)"
                    } else {
                        ""
                    }
                );
                report(&format!("{}: {what}; discarded", setup.name));
                o.report_timing();
                stalls.push(what);
            }
            _ => {
                if let Some(e) = failure {
                    std::panic::resume_unwind(e);
                }
                if attempt > 1 {
                    report(&format!(
                        "{}: attempt {attempt} used ({} discarded)",
                        setup.name,
                        attempt - 1
                    ));
                }
                return o;
            }
        }
    }
    panic!(
        "{}: the guest stalled in every attempt (it cannot hold the 20 ms input cycle; host overloaded?): {}",
        setup.name,
        stalls.join("; ")
    );
}

/// One attempt: recorder, vehicle, runtime, and `script` (the driver and the
/// fault injection) on its own thread. Returns the outcome and the script's
/// panic, if any.
fn run_attempt(
    setup: Setup,
    script: &(impl Fn(&Ctl) + Sync),
) -> (Outcome, Option<Box<dyn std::any::Any + Send>>) {
    count_panics();
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Counted per scenario (an earlier failing test panicked on purpose).
    PANICS.store(0, Ordering::SeqCst);
    let bus = Bus::from_env();
    let dir = tempfile::tempdir().expect("temp dir");
    let offset_us = clock_offset_us();
    let recorder = Recorder::start(&bus, dir.path());

    let route = Route::parse_spec(setup.route).expect("route spec");
    let light = setup
        .light
        .map(|l| TrafficLight::parse_spec(l).expect("light spec"));
    let mut plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        route,
        light,
    )
    .expect("plant");
    if setup.start_offset_m != 0.0 {
        // The route starts at the origin heading +y: +x is to the right.
        let mut st = *plant.state();
        st.position_m.x += setup.start_offset_m;
        plant.set_state(st);
    }
    let gnss = setup
        .gnss
        .then(|| GnssBench::start(dir.path(), plant.route()));
    let node = VehicleNode::new(plant, NodeConfig::default(), monotonic_ns() / 1000);

    let ctl = Ctl {
        bus: bus.clone(),
        controls: Arc::new(NodeControls::default()),
        snapshot: Arc::new(Mutex::new(Snapshot::default())),
        perception: Arc::new(PerceptionCtl::default()),
        marks: Mutex::new(HashMap::new()),
        done: AtomicBool::new(false),
        child_pid: AtomicU32::new(0),
        child_exit: Mutex::new(None),
        gnss_stop: AtomicBool::new(false),
        gnss_last_fix_us: AtomicU64::new(0),
    };
    if gnss.is_some() {
        // The route target comes from GNSS only.
        NodeControls::set(&ctl.controls.mute, MSG_ROUTE_TARGET, true);
    }
    let vstop = Arc::new(AtomicBool::new(false));
    let vehicle = {
        let (controls, snapshot, vstop, bus) = (
            ctl.controls.clone(),
            ctl.snapshot.clone(),
            vstop.clone(),
            bus.clone(),
        );
        std::thread::Builder::new()
            .name("hil-vehicle".into())
            .spawn(move || match bus {
                Bus::Vcan(iface) => drive_vehicle(
                    || {
                        neat_can::socketcan_bus::open(
                            &neat_can::socketcan_bus::SocketCanConfig::new(&iface)
                                .with_filters_for([&ACTUATION]),
                        )
                    },
                    node,
                    &controls,
                    &snapshot,
                    &vstop,
                ),
                Bus::Virtual(b) => drive_vehicle(
                    || Ok(b.open(&[IdFilter::standard_and_mixups(ACTUATION.id)], false)),
                    node,
                    &controls,
                    &snapshot,
                    &vstop,
                ),
            })
            .expect("spawn vehicle")
    };
    ctl.wait("first vehicle poll", Duration::from_secs(10), |s| {
        s.scripted.is_some()
    });

    let telemetry_path = dir.path().join("telemetry.bin");
    let mut child_output = String::new();
    let summary = std::thread::scope(|s| {
        let ctl = &ctl;
        if let Some(g) = &gnss {
            s.spawn(move || g.feed(ctl));
        }
        let script = s.spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| script(ctl)));
            // End an injected perception stall: the runtime joins its
            // perception thread before it returns.
            ctl.perception.mode.store(PERC_OK, Ordering::SeqCst);
            if let Err(e) = r {
                std::panic::resume_unwind(e);
            }
        });
        let summary = match setup.runtime {
            RuntimeMode::InProcess { ticks } => {
                let opts = runtime_options(ticks, &telemetry_path);
                let perception = scripted_perception(ctl.snapshot.clone(), ctl.perception.clone());
                let sum = runtime_in_process(
                    &bus,
                    &opts,
                    gnss.as_ref().map(GnssBench::options),
                    perception,
                );
                ctl.done.store(true, Ordering::SeqCst);
                ctl.perception.done.store(true, Ordering::SeqCst);
                Some(sum)
            }
            RuntimeMode::Child => {
                let Bus::Vcan(iface) = &bus else {
                    panic!(
                        "{}: needs vcan (a child process cannot join the in-process bus)",
                        setup.name
                    )
                };
                let cfg = dir.path().join("neat.toml");
                std::fs::write(
                    &cfg,
                    format!(
                        "[can]\ntransport = \"socketcan\"\ninterface = \"{iface}\"\n\n\
                         [perception]\nmode = \"scripted\"\nmin_period_ms = 50.0\nscripted_speed_mps = 4.0\n"
                    ),
                )
                .expect("write config");
                let out = dir.path().join("child.out");
                let mut cmd = Command::new(env!("CARGO_BIN_EXE_neat-rt"));
                if let Some((k, v)) = setup.child_env {
                    cmd.env(k, v);
                }
                let child = cmd
                    .args(["run", "--config"])
                    .arg(&cfg)
                    .stdout(Stdio::from(std::fs::File::create(&out).expect("child.out")))
                    .stderr(Stdio::from(
                        std::fs::File::create(dir.path().join("child.err")).expect("child.err"),
                    ))
                    .spawn()
                    .expect("start neat-rt run");
                ctl.child_pid.store(child.id(), Ordering::SeqCst);
                let mut child = child;
                // The script signals the child; wait for it to end (kill it
                // after a generous limit so a hang fails instead of blocking).
                let mut script_done_at: Option<Instant> = None;
                let status = loop {
                    if let Some(st) = child.try_wait().expect("wait neat-rt run") {
                        break st;
                    }
                    if script_done_at.is_none() && script.is_finished() {
                        script_done_at = Some(Instant::now());
                    }
                    if script_done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(20)) {
                        let _ = child.kill();
                        break child.wait().expect("wait killed child");
                    }
                    std::thread::sleep(Duration::from_millis(10));
                };
                *ctl.child_exit.lock().unwrap_or_else(|e| e.into_inner()) = Some(status);
                ctl.mark("child exited");
                ctl.done.store(true, Ordering::SeqCst);
                child_output = std::fs::read_to_string(&out).unwrap_or_default()
                    + &std::fs::read_to_string(dir.path().join("child.err")).unwrap_or_default();
                None
            }
        };
        (summary, script.join())
    });
    let (summary, script_result) = summary;
    vstop.store(true, Ordering::SeqCst);
    let vout = vehicle.join().expect("vehicle thread");
    drop(gnss);
    // Let the last frames reach the recorder.
    std::thread::sleep(Duration::from_millis(100));
    let log = recorder.finish();
    let telemetry = if summary.is_some() {
        neat_runtime::telemetry::read_file(&telemetry_path).expect("read telemetry")
    } else {
        Vec::new()
    };
    let marks = ctl.marks.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let child_exit = *ctl.child_exit.lock().unwrap_or_else(|e| e.into_inner());
    let o = Outcome {
        name: setup.name,
        log,
        summary,
        telemetry,
        samples: vout.samples,
        marks,
        offset_us,
        perc_last_good_capture_ns: ctl
            .perception
            .last_good_before_fault_ns
            .load(Ordering::SeqCst),
        perc_first_bad_ns: ctl.perception.first_bad_ns.load(Ordering::SeqCst),
        child_exit,
        child_output,
        vehicle_tx_errors: vout.tx_errors,
        vehicle_actuation_ok: vout.actuation_ok,
        gnss_last_fix_us: ctl.gnss_last_fix_us.load(Ordering::SeqCst),
    };
    let failure = script_result.err();
    if failure.is_some() {
        // The script failed (e.g. timed out waiting): show what the bus saw.
        o.report_timing();
    }
    (o, failure)
}

/// Ticks of a fault-injection run: engagement and speed-up take 3-6 s in an
/// emulated guest; the fault and 1.5 s of reaction must fit after that.
const FAULT_RUN_TICKS: u64 = 240;

/// Drives, then calls `inject` once the vehicle is engaged and moving; keeps
/// the fault for 1.5 s. Returns the injection's bus time via the mark `fault`.
fn fault_run(name: &'static str, stall_ref_id: u16, inject: impl Fn(&Ctl) + Sync) -> Outcome {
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
fn frames_stop(name: &'static str, msg: u8, id: u16, cycle_ms: u32, fault: Faults) {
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
    o.check_fault(name, last + timeout_us, fault);
}

/// Bad-frame faults: the first frame with `id` after the injection that
/// `is_bad` flags (given the previous frame of that id).
fn bad_frames(
    name: &'static str,
    id: u16,
    inject: impl Fn(&Ctl) + Sync,
    is_bad: impl Fn(&CanFrame, &CanFrame) -> bool,
    fault: Faults,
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
    o.check_fault(name, first_bad, fault);
}

// ------------------------------------------------------------------ fault tests

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_speed_frames_stop() {
    frames_stop(
        "speed frames stop",
        MSG_SPEED,
        VEHICLE_SPEED.id,
        VEHICLE_SPEED.cycle_ms,
        Faults::SPEED_TIMEOUT,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_route_target_stops() {
    frames_stop(
        "route target stops",
        MSG_ROUTE_TARGET,
        ROUTE_TARGET.id,
        ROUTE_TARGET.cycle_ms,
        Faults::ROUTE_TIMEOUT,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_heartbeat_stops() {
    frames_stop(
        "heartbeat stops",
        MSG_HEARTBEAT,
        DRIVER_HEARTBEAT.id,
        DRIVER_HEARTBEAT.cycle_ms,
        Faults::HEARTBEAT_TIMEOUT,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_speed_crc_corrupted() {
    bad_frames(
        "speed CRC corrupted",
        VEHICLE_SPEED.id,
        |c| NodeControls::set(&c.controls.corrupt_crc, MSG_SPEED, true),
        |_, f| {
            matches!(
                neat_can::decode::<neat_can::VehicleSpeed>(f),
                Err(CanError::CrcMismatch { .. })
            )
        },
        Faults::SPEED_INVALID,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_heartbeat_counter_frozen() {
    bad_frames(
        "heartbeat counter frozen",
        DRIVER_HEARTBEAT.id,
        |c| NodeControls::set(&c.controls.freeze_counter, MSG_HEARTBEAT, true),
        |prev, f| counter_of(prev) == counter_of(f),
        Faults::HEARTBEAT_INVALID,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_route_target_counter_jumps() {
    let max_delta = neat_can::E2eConfig::default().max_delta_counter;
    bad_frames(
        "route target counter jumps",
        ROUTE_TARGET.id,
        |c| NodeControls::set(&c.controls.jump_counter, MSG_ROUTE_TARGET, true),
        move |prev, f| (counter_of(f).wrapping_sub(counter_of(prev)) & 0x0F) > max_delta,
        Faults::ROUTE_INVALID,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_driver_brake_override() {
    let name = "driver brake override";
    let o = fault_run(name, VEHICLE_SPEED.id, |c| {
        c.controls.brake_override.store(true, Ordering::SeqCst)
    });
    let t_fault = o.mark_us("fault");
    o.assert_sane(t_fault);
    let t_flag = o
        .log
        .with_id(DRIVER_HEARTBEAT.id)
        .filter(|f| f.t_us >= t_fault)
        .find(|f| {
            neat_can::decode::<DriverHeartbeat>(&f.frame).is_ok_and(|(h, _)| h.brake_pedal_override)
        })
        .map(|f| f.t_us)
        .unwrap_or_else(|| panic!("{name}: no heartbeat with the override flag"));
    let acts = o.log.actuations();
    let (t_off, a) = acts
        .iter()
        .find(|(t, a)| *t >= t_flag && a.state != RuntimeState::Engaged)
        .copied()
        .unwrap_or_else(|| panic!("{name}: still engaged after the override"));
    let reaction = t_off - t_flag;
    report(&format!(
        "{name}: reaction {:.1} ms (first flagged heartbeat -> first actuation frame in {:?}, throttle {})",
        reaction as f64 / 1e3,
        a.state,
        a.throttle
    ));
    o.report_timing();
    assert_eq!(
        a.state,
        RuntimeState::Standby,
        "{name}: disengages to Standby"
    );
    assert_eq!(a.throttle, 0.0, "{name}: throttle");
    assert!(reaction <= CONTRACT_US, "{name}: reaction {reaction} us");
    // No engaged frame and no throttle afterwards, and the car slows down
    // (the pedal brakes it).
    assert!(
        acts.iter()
            .filter(|(t, _)| *t >= t_off)
            .all(|(_, a)| a.state == RuntimeState::Standby && a.throttle == 0.0),
        "{name}: re-engaged or throttle while the driver brakes"
    );
    let v_end = o.samples.last().map_or(0.0, |s| s.speed_mps);
    assert!(v_end < 1.0, "{name}: vehicle still at {v_end} m/s");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_perception_stalls() {
    let name = "perception stalls";
    let o = fault_run(name, VEHICLE_SPEED.id, |c| {
        c.perception.mode.store(PERC_STALL, Ordering::SeqCst)
    });
    let last_capture = o.perc_last_good_capture_ns;
    assert!(o.perc_first_bad_ns > 0, "{name}: the stall never began");
    let max_age_ns = RuntimeConfig::default()
        .control_params()
        .max_perception_age_ns;
    o.check_fault(
        name,
        o.to_bus_us(last_capture + max_age_ns),
        Faults::PERCEPTION_STALE,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_perception_nan() {
    let name = "perception NaN";
    let o = fault_run(name, VEHICLE_SPEED.id, |c| {
        c.perception.mode.store(PERC_NAN, Ordering::SeqCst)
    });
    assert!(o.perc_first_bad_ns > 0, "{name}: no NaN result produced");
    o.check_fault(
        name,
        o.to_bus_us(o.perc_first_bad_ns),
        Faults::PERCEPTION_NAN,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_interface_down_and_up() {
    let name = "interface down/up";
    let o = run_scenario(
        Setup {
            quiet_until: Some("down"),
            ..Setup::new(name, "straight:300", 400)
        },
        |c| {
            c.engage(3.0);
            c.hold(Duration::from_millis(300));
            c.mark("down");
            c.bus.set_up(false);
            c.hold(Duration::from_millis(500));
            c.bus.set_up(true);
            c.mark("up");
            // Frames flow again and the runtime shows its latched safe stop.
            c.wait(
                "SafeStop frames after up",
                Duration::from_secs(5),
                Ctl::state_is(RuntimeState::SafeStop),
            );
            c.hold(Duration::from_millis(500));
            // The driver releases the engage request: Standby once faults clear.
            c.controls.engage_request.store(false, Ordering::SeqCst);
            c.mark("release");
            c.wait(
                "Standby after the faults clear",
                Duration::from_secs(5),
                Ctl::state_is(RuntimeState::Standby),
            );
            c.hold(Duration::from_millis(300));
            c.controls.engage_request.store(true, Ordering::SeqCst);
            c.mark("press");
            c.wait(
                "re-engaged",
                Duration::from_secs(5),
                Ctl::state_is(RuntimeState::Engaged),
            );
            c.hold(Duration::from_millis(1000));
            assert!(
                !c.done.load(Ordering::SeqCst),
                "{name}: the run ended before 1 s of re-engaged driving (guest too slow?)"
            );
        },
    );
    let (t_down, t_up) = (o.mark_us("down"), o.mark_us("up"));
    o.assert_sane(t_down);
    let down_mono = o.marks["down"].0;
    // The decision, from telemetry (monotonic): first safe-stop tick after the
    // interface went down.
    let rec = o
        .telemetry
        .iter()
        .find(|r| {
            r.woke_ns >= down_mono
                && r.state == neat_runtime::State::SafeStop as u8
                && r.throttle == 0.0
                && r.brake > 0.0
        })
        .unwrap_or_else(|| panic!("{name}: no safe-stop tick after the interface went down"));
    let decided_us = (rec.woke_ns - down_mono) / 1000;
    // On the bus: nothing while down; the first actuation after up is a safe stop.
    let acts = o.log.actuations();
    let during = acts
        .iter()
        .filter(|(t, _)| *t > t_down + 5_000 && *t < t_up)
        .count();
    let (t_first, first) = acts
        .iter()
        .find(|(t, _)| *t >= t_up)
        .copied()
        .unwrap_or_else(|| panic!("{name}: no actuation frame after up"));
    let st_after = o
        .log
        .status_after(t_up)
        .unwrap_or_else(|| panic!("{name}: no status frame after up"));
    let t_release = o.mark_us("release");
    let t_press = o.mark_us("press");
    let standby = acts
        .iter()
        .find(|(t, a)| *t >= t_release && a.state == RuntimeState::Standby)
        .map(|(t, _)| *t);
    let reengaged = acts
        .iter()
        .find(|(t, a)| *t >= t_press && a.state == RuntimeState::Engaged && a.throttle > 0.0)
        .map(|(t, _)| *t);
    report(&format!(
        "{name}: safe stop decided {:.1} ms after `ip link set down` (telemetry, faults {}); {} actuation frames while down; first frame {:.1} ms after up: {:?} brake {:.2}; first status after up names {}; Standby {:.1} ms after release; re-engaged with throttle {:.1} ms after press; runtime tx errors {}, vehicle tx errors {}",
        decided_us as f64 / 1e3,
        rec.faults,
        during,
        (t_first - t_up) as f64 / 1e3,
        first.state,
        first.brake,
        Faults(u32::from(st_after.1.fault_bits)),
        standby.map_or(f64::NAN, |t| (t - t_release) as f64 / 1e3),
        reengaged.map_or(f64::NAN, |t| (t - t_press) as f64 / 1e3),
        o.summary.as_ref().map_or(0, |s| s.tx_errors),
        o.vehicle_tx_errors,
    ));
    o.report_timing();
    assert!(
        decided_us <= CONTRACT_US,
        "{name}: safe stop decided {decided_us} us after down"
    );
    assert!(
        rec.faults.contains(Faults::BUS_ERROR),
        "{name}: the deciding tick's faults {} lack bus_error",
        rec.faults
    );
    assert!(
        is_safe_stop(&first),
        "{name}: first actuation after up is {first:?}, not the latched safe stop"
    );
    assert!(
        !Faults(u32::from(st_after.1.fault_bits)).is_empty(),
        "{name}: first status after up shows no fault"
    );
    assert!(standby.is_some(), "{name}: no recovery to Standby");
    assert!(reengaged.is_some(), "{name}: re-engage did not work");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_sigterm_sends_safe_stop_then_exits_0() {
    let name = "SIGTERM";
    let o = run_scenario(
        Setup {
            runtime: RuntimeMode::Child,
            quiet_until: Some("sigterm"),
            ..Setup::new(name, "straight:300", 0)
        },
        |c| {
            // Process start-up in an emulated guest is slow: engage() waits.
            c.engage(2.0);
            c.hold(Duration::from_millis(500));
            let pid = c.child_pid.load(Ordering::SeqCst);
            assert!(pid > 0, "no child pid");
            c.mark("sigterm");
            let st = Command::new("kill")
                .args(["-TERM", &pid.to_string()])
                .status()
                .expect("run kill");
            assert!(st.success(), "kill -TERM {pid}: {st}");
            // Delivered by now (spawning `kill` takes a while in the guest).
            c.mark("sigterm sent");
        },
    );
    let t_sig = o.mark_us("sigterm");
    o.assert_sane(t_sig);
    let status = o.child_exit.expect("child status");
    let acts = o.log.actuations();
    let after: Vec<_> = acts.iter().filter(|(t, _)| *t >= t_sig).collect();
    let stops = after.iter().filter(|(_, a)| is_safe_stop(a)).count();
    let first = after
        .iter()
        .find(|(_, a)| is_safe_stop(a))
        .map(|(t, _)| *t)
        .unwrap_or_else(|| panic!("{name}: no safe-stop frame after the signal"));
    let shutdown_named =
        o.log.statuses().iter().any(|(t, s)| {
            *t >= t_sig && Faults(u32::from(s.fault_bits)).contains(Faults::SHUTDOWN)
        });
    let exit_after_last = o.mark_us("child exited") - after.last().map_or(t_sig, |(t, _)| *t);
    let t_sent = o.mark_us("sigterm sent");
    // Frames of ticks that began before the signal was delivered may still
    // show the old state; from the first safe-stop frame on, nothing else.
    let from_first: Vec<_> = after.iter().filter(|(t, _)| *t >= first).collect();
    report(&format!(
        "{name}: first safe-stop frame {:.1} ms after starting kill -TERM ({:.1} ms after it returned); {stops} safe-stop frames, {} actuation frames in all after the signal; status names shutdown: {shutdown_named}; exit {status} {:.1} ms after the last frame",
        (first - t_sig) as f64 / 1e3,
        (first as f64 - t_sent as f64) / 1e3,
        after.len(),
        exit_after_last as f64 / 1e3,
    ));
    assert!(
        status.success(),
        "{name}: neat-rt run exited with {status}; output:\n{}",
        o.child_output
    );
    assert!(
        first - t_sig <= CONTRACT_US,
        "{name}: first safe stop {} us after the signal",
        first - t_sig
    );
    assert!(stops >= 3, "{name}: {stops} safe-stop periods (< 3)");
    assert!(
        from_first.iter().all(|(_, a)| is_safe_stop(a)),
        "{name}: a non-safe-stop actuation frame after the first safe-stop one"
    );
    assert!(
        after.iter().filter(|(t, _)| *t >= t_sent).count() <= from_first.len() + 1,
        "{name}: more than one control period of old frames after the signal was delivered"
    );
    assert!(shutdown_named, "{name}: no status frame names shutdown");
    assert!(
        o.child_output.contains("ticks"),
        "{name}: no run summary printed:\n{}",
        o.child_output
    );
}

/// A control task that panics while the vehicle drives: the CAN I/O task
/// seals the safe-stop periods itself (E2E counters continuing the dead
/// task's), the status frame names `task_failed`, and `neat-rt run` exits 7.
/// The panic is the HIL fault-injection hook (`NEAT_RT_INJECT_PANIC=control`,
/// fired by SIGUSR1); the reaction is timed from the `kill -USR1` (start).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_task_panic_control_sends_safe_stop_then_exits_7() {
    let name = "control task panic";
    let o = run_scenario(
        Setup {
            runtime: RuntimeMode::Child,
            quiet_until: Some("panic"),
            child_env: Some(("NEAT_RT_INJECT_PANIC", "control")),
            ..Setup::new(name, "straight:300", 0)
        },
        |c| {
            c.engage(2.0);
            c.hold(Duration::from_millis(500));
            let pid = c.child_pid.load(Ordering::SeqCst);
            assert!(pid > 0, "no child pid");
            c.mark("panic");
            let st = Command::new("kill")
                .args(["-USR1", &pid.to_string()])
                .status()
                .expect("run kill");
            assert!(st.success(), "kill -USR1 {pid}: {st}");
        },
    );
    let t_panic = o.mark_us("panic");
    o.assert_sane(t_panic);
    let status = o.child_exit.expect("child status");
    let acts = o.log.actuations();
    let after: Vec<_> = acts.iter().filter(|(t, _)| *t >= t_panic).collect();
    let first = after
        .iter()
        .find(|(_, a)| is_safe_stop(a))
        .map(|(t, _)| *t)
        .unwrap_or_else(|| panic!("{name}: no safe-stop frame after the panic"));
    // The injection fires at the control task's first tick after the signal,
    // so the fault happens one period after its last actuation frame: the
    // reaction is timed from there (and never from before the signal).
    let last_normal = acts
        .iter()
        .filter(|(t, a)| *t < first && !is_safe_stop(a))
        .map(|(t, _)| *t)
        .next_back()
        .unwrap_or(t_panic);
    let t_fault = (last_normal + PERIOD_US).max(t_panic);
    let from_first: Vec<_> = after.iter().filter(|(t, _)| *t >= first).collect();
    let raw: Vec<_> = o.log.with_id(ACTUATION.id).collect();
    let counter_breaks = raw
        .windows(2)
        .filter(|w| counter_of(&w[1].frame) != (counter_of(&w[0].frame) + 1) & 0x0F)
        .count();
    let task_failed_named = o.log.statuses().iter().any(|(t, s)| {
        *t >= t_panic && Faults(u32::from(s.fault_bits)).contains(Faults::TASK_FAILED)
    });
    report(&format!(
        "{name}: first safe-stop frame {:.1} ms after the panicking tick ({:.1} ms after starting kill -USR1); {} safe-stop frames after it; E2E counter breaks {counter_breaks}; status names task_failed: {task_failed_named}; exit {status}",
        (first - t_fault) as f64 / 1e3,
        (first - t_panic) as f64 / 1e3,
        from_first.len(),
    ));
    assert_eq!(
        status.code(),
        Some(7),
        "{name}: neat-rt run exited with {status}; output:\n{}",
        o.child_output
    );
    assert!(
        first - t_fault <= CONTRACT_US,
        "{name}: first safe stop {} us after the panicking tick",
        first - t_fault
    );
    assert!(
        from_first.len() >= 3,
        "{name}: {} safe-stop periods (< 3)",
        from_first.len()
    );
    assert!(
        from_first.iter().all(|(_, a)| is_safe_stop(a)),
        "{name}: a non-safe-stop actuation frame after the first safe-stop one"
    );
    assert_eq!(counter_breaks, 0, "{name}: actuation E2E counter broken");
    assert!(
        task_failed_named,
        "{name}: no status frame names task_failed"
    );
    assert!(
        o.child_output.contains("the control task panicked"),
        "{name}: the error does not name the task:\n{}",
        o.child_output
    );
}

// ------------------------------------------------------------------ closed loop

/// Largest |lateral error| of the samples after `from_s` seconds of
/// engagement, its RMS, and the number of samples.
fn lateral_stats(o: &Outcome, from_s: f64, until_progress_m: f64) -> (f64, f64, usize) {
    let t0 = o.marks["engaged"].0;
    let sel: Vec<f64> = o
        .samples
        .iter()
        .filter(|s| s.t_ns >= t0 + (from_s * 1e9) as u64 && s.progress_m < until_progress_m)
        .map(|s| s.lateral_m)
        .collect();
    let max = sel.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let rms = (sel.iter().map(|v| v * v).sum::<f64>() / sel.len().max(1) as f64).sqrt();
    (max, rms, sel.len())
}

/// With `NEAT_HIL_TRACE=1`, prints the plant trace every 0.25 s.
fn trace(o: &Outcome) {
    if std::env::var("NEAT_HIL_TRACE").as_deref() != Ok("1") {
        return;
    }
    let mut next = 0u64;
    for s in &o.samples {
        if s.t_ns >= next {
            report(&format!(
                "{} trace: t {:.2} s progress {:.1} m lateral {:+.3} m speed {:.2} m/s line {:?} light {:?}",
                o.name,
                (s.t_ns - o.samples[0].t_ns) as f64 * 1e-9,
                s.progress_m,
                s.lateral_m,
                s.speed_mps,
                s.to_stop_line_m,
                s.light
            ));
            next = s.t_ns + 250_000_000;
        }
    }
}

fn closed_loop(name: &'static str, route: &'static str, offset_m: f64, ticks: u64) -> Outcome {
    closed_loop_on(name, route, offset_m, ticks, false)
}

fn closed_loop_on(
    name: &'static str,
    route: &'static str,
    offset_m: f64,
    ticks: u64,
    gnss: bool,
) -> Outcome {
    run_scenario(
        Setup {
            start_offset_m: offset_m,
            quiet_until: None,
            gnss,
            ..Setup::new(name, route, ticks)
        },
        |c| {
            c.engage(0.0);
        },
    )
}

// Geometry shared by the tracking bounds. The scripted waypoints lie on
// the route, 3 m apart (`PlantConfig` cruise 6 m/s x 0.5 s); the NEAT law
// aims at the waypoint whose segment midpoint is nearest 4 m, i.e. the
// first one, 3 m ahead along the route. Its steer is a PID on the aim
// angle (units of 90 deg) with kp 0.75, ki 0.75 on the mean of the last 40
// angles (2 s), kd 0.3; the plant turns steer 1 into 0.61 rad of wheel
// angle (wheelbase 2.9 m) through a 0.1 s lag.

/// Straight route, starting 0.5 m right of it.
///
/// Bounds: with P only the law is a pursuit of the 3 m aim point, which
/// closes an offset e at a heading of atan(e / 3 m) and never crosses the
/// route. The integral term (a 2 s moving average of the aim angle) keeps
/// steering towards the route for about one window after the offset is
/// gone, so the vehicle overshoots and the error rings down with a period
/// of about 6 s (host run on the virtual bus: overshoot 0.24 m, i.e. 48 % of
/// the start offset; 0.12 m 10 s after engaging). Asserted: |lateral| never
/// beyond the start offset (+0.05 m for the integration step), overshoot on
/// the far side <= 0.35 m (70 %: room for the guest's extra control and
/// perception latency, which adds phase lag), and <= 0.2 m from 10 s after
/// engaging (two ring-down periods later).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_closed_loop_straight_route() {
    let name = "closed loop straight";
    let start_m = 0.5;
    let o = closed_loop(name, "straight:200", start_m, 320);
    check_straight_tracking(name, start_m, &o);
}

/// The straight-route bounds of [`vcan_closed_loop_straight_route`].
fn check_straight_tracking(name: &str, start_m: f64, o: &Outcome) {
    let (max_all, rms_all, n_all) = lateral_stats(o, 0.0, 190.0);
    let (max_late, rms_late, n_late) = lateral_stats(o, 10.0, 190.0);
    let overshoot = o.samples.iter().fold(0.0f64, |m, s| m.max(-s.lateral_m));
    let end = o.samples.last().copied().expect("samples");
    report(&format!(
        "{name}: start offset {start_m} m; |lateral| max {max_all:.3} m rms {rms_all:.3} m ({n_all} samples); overshoot {overshoot:.3} m; from 10 s after engaging max {max_late:.3} m rms {rms_late:.3} m ({n_late}); progress {:.1} m, end speed {:.2} m/s",
        end.progress_m, end.speed_mps
    ));
    o.report_timing();
    trace(o);
    o.assert_sane(o.mark_us("engaged"));
    assert!(
        n_late >= 200,
        "{name}: under 1 s of samples after 10 s ({n_late})"
    );
    assert!(
        max_all <= start_m + 0.05,
        "{name}: max |lateral| {max_all} m"
    );
    assert!(overshoot <= 0.35, "{name}: overshoot {overshoot} m");
    assert!(max_late <= 0.2, "{name}: |lateral| after 10 s {max_late} m");
    assert!(
        end.progress_m > 40.0,
        "{name}: progress {} m",
        end.progress_m
    );
}

/// The GNSS status frames of a run: (bus time, message).
fn gnss_statuses(o: &Outcome) -> Vec<(u64, neat_can::GnssStatus)> {
    o.log
        .with_id(neat_can::spec::GNSS_STATUS.id)
        .filter_map(|f| {
            Some((
                f.t_us,
                neat_can::decode::<neat_can::GnssStatus>(&f.frame).ok()?.0,
            ))
        })
        .collect()
}

/// The straight closed loop with the route target planned from GNSS (the
/// vehicle's NMEA through gpsd; `NEAT_RouteTarget` muted): the same bounds
/// as the CAN-target run, no route fault while driving (any fault after
/// engaging discards the attempt as a guest stall, and a runtime that
/// faults every attempt fails), and GNSS status frames with a healthy fix.
#[test]
#[ignore = "needs vcan and gpsd: tests/vm/run.sh"]
fn gnss_closed_loop_straight_route() {
    let name = "gnss closed loop straight";
    let start_m = 0.5;
    let o = closed_loop_on(name, "straight:200", start_m, 320, true);
    check_straight_tracking(name, start_m, &o);
    let t0 = o.mark_us("engaged");
    let st = gnss_statuses(&o);
    let driving: Vec<_> = st.iter().filter(|(t, _)| *t >= t0).collect();
    let worst_age = driving.iter().map(|(_, s)| s.fix_age_ms).max().unwrap_or(0);
    let worst_dist = driving
        .iter()
        .fold(0.0f32, |m, (_, s)| m.max(s.dist_to_route_m));
    let g = o.summary.as_ref().and_then(|s| s.gnss).expect("gnss stats");
    report(&format!(
        "{name}: {} GNSS status frames after engaging, fix age max {worst_age} ms, distance to route max {worst_dist:.2} m; {} fixes of {} TPV, {} bad lines, {} disconnects",
        driving.len(), g.fixes, g.tpv, g.bad_lines, g.disconnects
    ));
    assert!(
        driving.len() >= 50,
        "{name}: {} GNSS status frames",
        driving.len()
    );
    assert!(
        driving
            .iter()
            .all(|(_, s)| !s.no_fix && !s.fix_stale && !s.off_route && s.fix_mode >= 2),
        "{name}: a GNSS fault while driving"
    );
    assert!(
        o.log.with_id(ROUTE_TARGET.id).next().is_none(),
        "{name}: route target frames on the bus"
    );
}

/// The NMEA feed stops while driving: the last fix goes stale after
/// `route.max_fix_age_ms` (1000 ms), a `route_timeout` safe stop. Detectable
/// at the last fix's UTC time plus that age.
#[test]
#[ignore = "needs vcan and gpsd: tests/vm/run.sh"]
fn gnss_fault_lost_fix_stops() {
    let name = "gnss lost fix";
    let o = run_scenario(
        Setup {
            gnss: true,
            ..Setup::new(name, "straight:300", FAULT_RUN_TICKS + 40)
        },
        |c| {
            c.engage(3.0);
            c.hold(Duration::from_millis(300));
            c.mark("fault");
            c.gnss_stop.store(true, Ordering::SeqCst);
            c.hold(Duration::from_millis(2500));
            assert!(
                !c.done.load(Ordering::SeqCst),
                "{name}: the run ended less than 2.5 s after the feed stopped (guest too slow?)"
            );
        },
    );
    let last_fix_us = o.gnss_last_fix_us;
    assert!(last_fix_us > 0, "{name}: no fix was fed");
    let age_us = neat_route::RouteConfig::default().max_fix_age_ms * 1000;
    let detect = last_fix_us + age_us;
    o.check_fault(name, detect, Faults::ROUTE_TIMEOUT);
    let stale = gnss_statuses(&o)
        .into_iter()
        .find(|(t, s)| *t >= detect && s.fix_stale)
        .expect("a GNSS status frame naming the stale fix");
    report(&format!(
        "{name}: GNSS status names the stale fix {:.1} ms after detectable (fix age {} ms)",
        (stale.0 - detect) as f64 / 1e3,
        stale.1.fix_age_ms
    ));
}

/// Arc length of the curved route's turn: from 10 m to 10 + 25 pi / 2 m.
const TURN_START_M: f64 = 10.0;
const TURN_END_M: f64 = 10.0 + 39.27;

/// A 90 deg left turn of radius 25 m between straights.
///
/// Bound: on the arc the wheel angle needed is atan(2.9 / 25) = 0.116 rad,
/// steer 0.19. Entering it, the integral window (2 s) still holds the
/// straight's zero angles, so for the first seconds P alone (0.75) must
/// produce it: aim angle 0.19 / 0.75 x 90 deg = 22.7 deg. A vehicle d
/// outside the arc, tangent to it, sees the 3 m aim point at
/// atan((d + R (1 - cos(3 / R))) / 3 m), so d = 3 tan(22.7 deg) - 0.18 =
/// 1.07 m outside (to the right); as the window fills, P + I (1.5) need only
/// 11.3 deg (d = 0.42 m). Leaving the arc is the mirror image: the window
/// still holds the arc's angles, whose I share P alone must cancel on the
/// straight; at most the entry's P-only level, so at most the same 1.07 m,
/// now inside (host run: 0.74 m). Both sides are bounded by 1.07 m plus
/// 0.25 m for the actuator lag and the guest's extra latency (0.3 s at
/// 6 m/s is 1.8 m of travel while the heading turns at 0.24 rad/s): 1.3 m.
/// After the turn the error rings down like the straight test (half-period
/// ratio <= 0.7): 5 s after the exit (about one period) it is asserted
/// <= 0.8 m (0.7 x 1.07 m + margin; host run: 0.52 m).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_closed_loop_curved_route() {
    let name = "closed loop curved";
    let o = closed_loop(name, "straight:10,left:25:90,straight:100", 0.0, 360);
    let outside = o.samples.iter().fold(0.0f64, |m, s| m.max(s.lateral_m));
    let inside = o.samples.iter().fold(0.0f64, |m, s| m.max(-s.lateral_m));
    let on_arc: Vec<f64> = o
        .samples
        .iter()
        .filter(|s| s.progress_m > TURN_START_M && s.progress_m < TURN_END_M)
        .map(|s| s.lateral_m)
        .collect();
    let rms_arc = (on_arc.iter().map(|v| v * v).sum::<f64>() / on_arc.len().max(1) as f64).sqrt();
    let t_exit = o
        .samples
        .iter()
        .find(|s| s.progress_m >= TURN_END_M)
        .map(|s| s.t_ns);
    let after: Vec<f64> = o
        .samples
        .iter()
        .filter(|s| t_exit.is_some_and(|t| s.t_ns >= t + 5_000_000_000))
        .map(|s| s.lateral_m.abs())
        .collect();
    let max_after = after.iter().fold(0.0f64, |m, v| m.max(*v));
    let end = o.samples.last().copied().expect("samples");
    report(&format!(
        "{name}: left turn r 25 m: max outside {outside:.3} m, max inside {inside:.3} m, rms on the arc {rms_arc:.3} m ({} samples); 5 s after the turn max |lateral| {max_after:.3} m ({} samples); progress {:.1} m, end speed {:.2} m/s",
        on_arc.len(),
        after.len(),
        end.progress_m,
        end.speed_mps
    ));
    o.report_timing();
    trace(&o);
    o.assert_sane(o.mark_us("engaged"));
    assert!(
        after.len() >= 200,
        "{name}: under 1 s of samples 5 s after the turn ({}; progress {} m)",
        after.len(),
        end.progress_m
    );
    assert!(outside <= 1.3, "{name}: {outside} m outside the turn");
    assert!(outside >= 0.3, "{name}: only {outside} m outside: the P-only transient of the law is missing (steer scale?)");
    assert!(inside <= 1.3, "{name}: {inside} m inside the turn");
    assert!(max_after <= 0.8, "{name}: {max_after} m 5 s after the turn");
}

/// Red light at 30 m for the first 14 s of plant time: the vehicle stops
/// before the line (front bumper short of it) and starts again on green.
///
/// Bound: scripted perception raises the red-light flag once the line is
/// within `light_detect_range_m` (15 m) of the front bumper; the law then
/// scales the desired speed by `red_light_mult` and brakes fully. From
/// ~6.5 m/s, one control period (0.05 s), the 0.1 s perception period and
/// the 0.15 s brake lag cost ~2 m, braking at up to 8 m/s^2 another ~2.6 m:
/// the vehicle stops ~10 m before the line (host run: 11.2 m), so 0 < gap
/// < 15 m is asserted (the line is never crossed on red, and the stop is
/// caused by the light, not by something earlier).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_closed_loop_red_light() {
    let name = "closed loop red light";
    let o = run_scenario(
        Setup {
            light: Some("30@red:14,green:1000"),
            quiet_until: None,
            ..Setup::new(name, "straight:150", 400)
        },
        |c| {
            c.engage(0.0);
        },
    );
    o.report_timing();
    trace(&o);
    o.assert_sane(o.mark_us("engaged"));
    let red: Vec<&Sample> = o
        .samples
        .iter()
        .filter(|s| s.light == Some(LightPhase::Red))
        .collect();
    let min_gap = red
        .iter()
        .filter_map(|s| s.to_stop_line_m)
        .fold(f64::INFINITY, f64::min);
    let stopped_at = red
        .iter()
        .find(|s| s.speed_mps < 0.05 && s.progress_m > 10.0)
        .map(|s| (s.progress_m, s.to_stop_line_m.unwrap_or(f64::NAN)));
    let green_from = o
        .samples
        .iter()
        .find(|s| s.light == Some(LightPhase::Green))
        .map(|s| s.t_ns);
    let end = o.samples.last().copied().expect("samples");
    let restart = green_from.and_then(|g| {
        o.samples
            .iter()
            .find(|s| s.t_ns >= g && s.speed_mps > 1.0)
            .map(|s| (s.t_ns - g) as f64 * 1e-9)
    });
    report(&format!(
        "{name}: stopped at {:?} (progress m, front bumper to line m); closest to the line while red {min_gap:.2} m; restarted (> 1 m/s) {:?} s after green; end progress {:.1} m speed {:.2} m/s",
        stopped_at, restart, end.progress_m, end.speed_mps
    ));
    let (_, gap) = stopped_at.unwrap_or_else(|| panic!("{name}: never stopped at the red light"));
    assert!(
        min_gap >= 0.0,
        "{name}: crossed the line on red ({min_gap} m)"
    );
    assert!(
        gap < 15.0,
        "{name}: stopped {gap} m before the line (too early)"
    );
    assert!(restart.is_some(), "{name}: did not start again on green");
    assert!(
        end.progress_m > 30.0,
        "{name}: did not pass the line after green (progress {} m)",
        end.progress_m
    );
}

// ------------------------------------------------------------------ transport contract

/// The SocketCAN receive half's contract as the runtime's CAN I/O task uses
/// it: `recv()` inside a `select!` with a 1 ms transmit tick (so each
/// `recv()` future is dropped within 1 ms). After `ip link set down` the
/// half must report `InterfaceDown` and, once the interface is up again,
/// deliver frames again ("reopens the socket with back-off"). Checked for a
/// 1 ms tick (the runtime's), a 20 ms one, and a 2 s one (longer than the
/// largest back-off, so a `recv()` future lives through a whole reconnect);
/// frames come from a `SocketCanTx` on another thread every 5 ms.
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_socketcan_rx_recovers_after_down_up_under_select() {
    let Bus::Vcan(iface) = Bus::from_env() else {
        panic!("needs vcan (NEAT_HIL_TRANSPORT=virtual has no interface to take down)")
    };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let bus = Bus::Vcan(iface.clone());
    let mut failures = Vec::new();
    for tick_ms in [1u64, 20, 2000] {
        let stop = Arc::new(AtomicBool::new(false));
        let up_at = Arc::new(AtomicU64::new(0));
        let sent_after_up = Arc::new(AtomicU64::new(0));
        let sender = {
            let (iface, stop, up_at, bus, sent_after_up) = (
                iface.clone(),
                stop.clone(),
                up_at.clone(),
                bus.clone(),
                sent_after_up.clone(),
            );
            std::thread::spawn(move || {
                // Inside a runtime: the transmit half reopens its (tokio)
                // socket after the interface comes back.
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .unwrap();
                rt.block_on(async {
                    let (mut tx, _rx) = neat_can::socketcan_bus::open(
                        &neat_can::socketcan_bus::SocketCanConfig::new(&iface),
                    )
                    .expect("open sender");
                    let f = CanFrame::new(neat_can::CanId::Standard(0x7A0), &[1, 2]).unwrap();
                    let t0 = Instant::now();
                    let (mut downed, mut upped) = (false, false);
                    while !stop.load(Ordering::SeqCst) {
                        if tx.try_send(&f).is_ok() && upped {
                            sent_after_up.fetch_add(1, Ordering::SeqCst);
                        }
                        if !downed && t0.elapsed() > Duration::from_millis(500) {
                            bus.set_up(false);
                            downed = true;
                        }
                        if !upped && t0.elapsed() > Duration::from_millis(1000) {
                            bus.set_up(true);
                            up_at.store(monotonic_ns(), Ordering::SeqCst);
                            upped = true;
                        }
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                })
            })
        };
        let (before, downs, after, first_after_ms) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(async {
                let cfg = neat_can::socketcan_bus::SocketCanConfig::new(&iface);
                let (_tx, mut rx) = neat_can::socketcan_bus::open(&cfg).expect("open receiver");
                let mut tick = tokio::time::interval(Duration::from_millis(tick_ms));
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                let t0 = Instant::now();
                let (mut before, mut downs, mut after) = (0u32, 0u32, 0u32);
                let mut first_after_ms = None;
                while t0.elapsed() < Duration::from_millis(3500) {
                    tokio::select! {
                        biased;
                        _ = tick.tick() => {}
                        ev = rx.recv() => match ev {
                            Ok(RxEvent::Frame(_)) => {
                                let up = up_at.load(Ordering::SeqCst);
                                if up == 0 {
                                    before += 1;
                                } else {
                                    after += 1;
                                    first_after_ms.get_or_insert((monotonic_ns() - up) as f64 / 1e6);
                                }
                            }
                            Err(CanError::InterfaceDown) => downs += 1,
                            _ => {}
                        }
                    }
                }
                (before, downs, after, first_after_ms)
            });
        stop.store(true, Ordering::SeqCst);
        sender.join().expect("sender");
        // Leave the interface up for the next test whatever happened.
        bus.set_up(true);
        report(&format!(
            "SocketCAN rx under a {tick_ms} ms select tick: {before} frames before down, {downs} InterfaceDown reports, {after} frames received in the 2.5 s after up (first {first_after_ms:?} ms after up) of {} sent after up",
            sent_after_up.load(Ordering::SeqCst)
        ));
        if before == 0 || downs == 0 || after == 0 {
            failures.push(format!(
                "{tick_ms} ms tick: before {before}, down reports {downs}, after up {after}"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "SocketCanRx does not recover after down/up when recv() futures are dropped by a select tick: {}",
        failures.join("; ")
    );
}
