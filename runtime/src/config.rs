//! `neat.toml`: every rate, limit, timeout, interface and path of a runtime,
//! validated with errors that name the field. The NEAT network configuration
//! is not repeated here: it comes from the model directory's manifest
//! (`neat_models::Manifest`), optionally overridden by a `neat_config` TOML
//! file (`neat_models::NeatConfig`).

use crate::control::ControlParams;
use crate::rt::RtPolicy;
use crate::supervisor::SupervisorConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors of the runtime configuration: the file, its TOML, a field's
/// value, as for the model's configuration.
pub use neat_models::ConfigError as RuntimeConfigError;

/// `[control]`: the control task.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlSection {
    /// Control period, ms (official 20 Hz = 50).
    pub period_ms: f64,
    /// Oldest usable perception result, ms.
    pub max_perception_age_ms: f64,
    /// Consecutive overruns that trigger a safe stop.
    pub overrun_limit: u32,
    /// Compensate waypoints for ego motion since capture.
    pub ego_motion_compensation: bool,
    /// Status frame period, ms (multiple of the control period; DBC: 100).
    pub status_period_ms: f64,
    /// Safe-stop periods sent on SIGINT/SIGTERM before exiting (>= 3).
    pub exit_safe_stop_periods: u32,
    /// Farthest waypoint from the ego the controller accepts, m. The BEV
    /// field NEAT sees is 256 px / 5.5 px/m = 46.5 m across; farther
    /// waypoints are a perception fault (`perception_implausible`).
    pub max_waypoint_range_m: f64,
}

impl Default for ControlSection {
    fn default() -> Self {
        Self {
            period_ms: 50.0,
            max_perception_age_ms: 250.0,
            overrun_limit: 3,
            ego_motion_compensation: true,
            status_period_ms: 100.0,
            exit_safe_stop_periods: 3,
            max_waypoint_range_m: neat_models::limits::MAX_WAYPOINT_RANGE_M,
        }
    }
}

/// `[inputs]`: supervision of received messages (E2E receivers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputsSection {
    /// Largest accepted alive-counter increment (1..=14).
    pub max_delta_counter: u8,
    /// Invalid frames in a row before a message is faulty (>= 1).
    pub max_consecutive_errors: u8,
    /// Timeout as a multiple of the DBC cycle time (>= 1).
    pub timeout_cycles: u32,
    /// Valid frames in a row to recover (0 = latched).
    pub ok_to_recover: u8,
    /// How long a severe error frame (bus-off, error-passive, no ACK, ...) holds the bus fault, ms.
    pub bus_error_hold_ms: f64,
}

impl Default for InputsSection {
    fn default() -> Self {
        let e = neat_can::E2eConfig::default();
        Self {
            max_delta_counter: e.max_delta_counter,
            max_consecutive_errors: e.max_consecutive_errors,
            timeout_cycles: e.timeout_cycles,
            ok_to_recover: e.ok_to_recover,
            bus_error_hold_ms: 200.0,
        }
    }
}

/// `[can]`: the vehicle bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanSection {
    /// `socketcan` (a Linux interface) or `virtual` (in-process bus).
    pub transport: String,
    /// Interface name for `socketcan`.
    pub interface: String,
}

impl Default for CanSection {
    fn default() -> Self {
        Self {
            transport: "socketcan".into(),
            interface: "vcan0".into(),
        }
    }
}

/// `[perception]`: what produces waypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerceptionSection {
    /// `model` (NEAT on tract) or `scripted` (straight-road waypoints; with
    /// `source = "v4l2"` the cameras are still read and supervised).
    pub mode: String,
    /// Exported model directory (encoder.onnx, field.onnx, manifest.json).
    pub model_dir: PathBuf,
    /// Optional NEAT config TOML overriding the manifest's controller constants.
    pub neat_config: Option<PathBuf>,
    /// Frame source: `synthetic`, `v4l2` (the cameras of `[cameras]`) or a
    /// recorded route directory (NEAT layout).
    pub source: String,
    /// Intra-op threads of the inference engine (>= 1).
    pub threads: usize,
    /// Shortest time between two frames, ms (1..=10000; default 50, the
    /// control period: a result newer than the last tick's is never used).
    /// A source that returns at once (a script, a failing recording) runs
    /// at this rate, not as fast as the CPU allows.
    pub min_period_ms: f64,
    /// Watchdog, ms: no result published for this long while the perception
    /// task runs is `task_failed` (a hung thread), on top of the staleness
    /// that `control.max_perception_age_ms` already catches
    /// (`max_perception_age_ms..=600000`; default 10000).
    pub watchdog_ms: f64,
    /// Scripted mode: cruise speed, m/s.
    #[serde(serialize_with = "f32_shortest")]
    pub scripted_speed_mps: f32,
    /// Scripted mode: red light from this time, s (after start), if set.
    pub scripted_red_from_s: Option<f64>,
    /// Scripted mode: red light until this time, s.
    pub scripted_red_to_s: Option<f64>,
}

impl Default for PerceptionSection {
    fn default() -> Self {
        Self {
            mode: "model".into(),
            model_dir: PathBuf::from("model"),
            neat_config: None,
            source: "synthetic".into(),
            threads: 1,
            min_period_ms: 50.0,
            watchdog_ms: 10_000.0,
            scripted_speed_mps: 4.0,
            scripted_red_from_s: None,
            scripted_red_to_s: None,
        }
    }
}

/// `[realtime]`: scheduling of the control and perception threads.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeSection {
    /// Control thread.
    pub control: RtPolicy,
    /// Perception thread.
    pub perception: RtPolicy,
    /// Hold a PM QoS CPU wake-up latency request for the run (as cyclictest
    /// does), so the control thread's timer wake-ups skip deep C-state exits.
    pub cpu_latency_request: bool,
    /// The bound of that request, us (0: the shallowest idle state only).
    pub cpu_latency_max_us: u32,
    /// Refuse to start when any of the above is not granted (SCHED_FIFO,
    /// mlockall, pinning, the latency request) instead of running degraded.
    pub require: bool,
}

impl Default for RealtimeSection {
    fn default() -> Self {
        Self {
            control: RtPolicy {
                fifo_priority: 80,
                cpu: Some(0),
                mlockall: true,
            },
            perception: RtPolicy {
                fifo_priority: 0,
                cpu: Some(1),
                mlockall: false,
            },
            cpu_latency_request: true,
            cpu_latency_max_us: 0,
            require: false,
        }
    }
}

/// `[logging]`: the flight recorder's files and limits
/// ([`crate::recorder`]). Each path names a symbolic link to the newest
/// file of its stream; every run writes new files next to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoggingSection {
    /// Per-tick telemetry (for `neat-rt report`, `neat-rt log export`).
    pub telemetry: Option<PathBuf>,
    /// Binary real-time log (for `neat-rt log decode`, `neat-rt log export`).
    pub log: Option<PathBuf>,
    /// `fdatasync` period of the files, ms (a power cut loses at most this).
    pub sync_period_ms: u64,
    /// A file is rotated before it grows past this many bytes.
    pub max_bytes: u64,
    /// Files kept per stream; the oldest are removed first.
    pub keep_files: u32,
    /// A candump log of every frame received and sent, `can.log` next to the
    /// telemetry (next to the log where no telemetry is recorded).
    pub can: bool,
}

impl Default for LoggingSection {
    fn default() -> Self {
        let r = crate::recorder::RecordingOptions::default();
        Self {
            telemetry: None,
            log: None,
            sync_period_ms: r.sync_period_ms,
            max_bytes: r.max_bytes,
            keep_files: r.keep_files,
            can: false,
        }
    }
}

impl LoggingSection {
    /// The CAN log's configured path (`None` unless `logging.can`).
    pub fn can_log_path(&self) -> Option<PathBuf> {
        let next_to = self.telemetry.as_ref().or(self.log.as_ref())?;
        let dir = match next_to.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        self.can.then(|| dir.join(crate::canlog::CAN_LOG_NAME))
    }

    /// Checks the limits, and that telemetry and log are different paths
    /// (the files themselves are checked by [`crate::recorder::preflight`]).
    pub fn validate(&self) -> Result<(), RuntimeConfigError> {
        in_bounds(
            "logging.sync_period_ms",
            self.sync_period_ms,
            10..=60_000,
            "must be in [10, 60000] ms",
        )?;
        in_bounds(
            "logging.max_bytes",
            self.max_bytes,
            4096..=1 << 40,
            "must be in [4096, 2^40] bytes",
        )?;
        in_bounds(
            "logging.keep_files",
            self.keep_files,
            1..=100_000,
            "must be in 1..=100000",
        )?;
        if self.can && self.telemetry.is_none() && self.log.is_none() {
            return Err(invalid(
                "logging.can",
                true,
                "needs logging.telemetry or logging.log (the CAN log is written next to it)",
            ));
        }
        if let (Some(t), Some(l)) = (&self.telemetry, &self.log) {
            if t == l {
                return Err(invalid(
                    "logging.log",
                    l.display(),
                    "must differ from logging.telemetry (both files would be undecodable)",
                ));
            }
        }
        Ok(())
    }
}

/// The whole `neat.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Control task.
    pub control: ControlSection,
    /// Supervisor limits.
    pub supervisor: SupervisorConfig,
    /// Input supervision.
    pub inputs: InputsSection,
    /// CAN bus.
    pub can: CanSection,
    /// Perception.
    pub perception: PerceptionSection,
    /// V4L2 cameras, used when `perception.source = "v4l2"`.
    pub cameras: neat_cameras::CamerasConfig,
    /// Scheduling.
    pub realtime: RealtimeSection,
    /// Outputs.
    pub logging: LoggingSection,
    /// Route target source (CAN or GNSS planning).
    pub route: neat_route::RouteConfig,
}

/// Serializes an `f32` as the `f64` nearest its shortest decimal form, so
/// that a TOML or JSON writer (which widens `f32` to `f64`) prints `0.1`, not
/// `0.10000000149011612`; reading it back gives the same `f32`.
pub(crate) fn f32_shortest<S: serde::Serializer>(v: &f32, s: S) -> Result<S::Ok, S::Error> {
    let widened = f64::from(*v);
    s.serialize_f64(v.to_string().parse().unwrap_or(widened))
}

/// Latest end of the scripted red-light window, s after start (30 days).
const MAX_SCRIPTED_TIME_S: f64 = 30.0 * 24.0 * 3600.0;

fn invalid(field: &str, value: impl ToString, reason: &'static str) -> RuntimeConfigError {
    RuntimeConfigError::Invalid {
        field: field.to_string(),
        value: value.to_string(),
        reason,
    }
}

/// `v` in `range`, else the field named with `reason`.
fn in_bounds<T: PartialOrd + std::fmt::Display>(
    field: &str,
    v: T,
    range: std::ops::RangeInclusive<T>,
    reason: &'static str,
) -> Result<(), RuntimeConfigError> {
    if range.contains(&v) {
        Ok(())
    } else {
        Err(invalid(field, v, reason))
    }
}

/// `v` finite and in `[lo, hi]`, else the field named with `reason`.
fn in_range(
    field: &str,
    v: f64,
    lo: f64,
    hi: f64,
    reason: &'static str,
) -> Result<(), RuntimeConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, reason))
    }
}

impl RuntimeConfig {
    /// Parses and validates TOML text (`origin` names it in errors).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, RuntimeConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| RuntimeConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and validates a file.
    pub fn from_file(path: &Path) -> Result<Self, RuntimeConfigError> {
        let text =
            neat_models::config::read_text_bounded(path, neat_models::config::MAX_CONFIG_BYTES)
                .map_err(|source| RuntimeConfigError::Io {
                    path: path.display().to_string(),
                    source,
                })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), RuntimeConfigError> {
        let c = &self.control;
        in_range(
            "control.period_ms",
            c.period_ms,
            1.0,
            1000.0,
            "must be in [1, 1000] ms",
        )?;
        in_range(
            "control.max_perception_age_ms",
            c.max_perception_age_ms,
            c.period_ms,
            10_000.0,
            "must be in [period_ms, 10000] ms",
        )?;
        in_bounds(
            "control.overrun_limit",
            c.overrun_limit,
            1..=100,
            "must be in 1..=100",
        )?;
        in_range(
            "control.max_waypoint_range_m",
            c.max_waypoint_range_m,
            10.0,
            1000.0,
            "must be in [10, 1000] m",
        )?;
        in_range(
            "control.status_period_ms",
            c.status_period_ms,
            c.period_ms,
            10_000.0,
            "must be in [period_ms, 10000] ms",
        )?;
        let ratio = c.status_period_ms / c.period_ms;
        if (ratio - ratio.round()).abs() > 1e-9 {
            return Err(invalid(
                "control.status_period_ms",
                c.status_period_ms,
                "must be a whole multiple of control.period_ms",
            ));
        }
        in_bounds(
            "control.exit_safe_stop_periods",
            c.exit_safe_stop_periods,
            3..=1000,
            "must be in 3..=1000",
        )?;
        self.supervisor
            .validate()
            .map_err(|e| RuntimeConfigError::Invalid {
                field: format!("supervisor.{}", e.field),
                value: e.value.to_string(),
                reason: e.reason,
            })?;
        self.route
            .validate()
            .map_err(|e| RuntimeConfigError::Invalid {
                field: format!("route.{}", e.field),
                value: e.value,
                reason: e.reason,
            })?;
        let i = &self.inputs;
        in_bounds(
            "inputs.max_delta_counter",
            i.max_delta_counter,
            1..=14,
            "must be in 1..=14",
        )?;
        if i.max_consecutive_errors == 0 {
            return Err(invalid(
                "inputs.max_consecutive_errors",
                i.max_consecutive_errors,
                "must be >= 1",
            ));
        }
        in_bounds(
            "inputs.timeout_cycles",
            i.timeout_cycles,
            1..=100,
            "must be in 1..=100",
        )?;
        in_range(
            "inputs.bus_error_hold_ms",
            i.bus_error_hold_ms,
            0.0,
            10_000.0,
            "must be in [0, 10000] ms",
        )?;
        match self.can.transport.as_str() {
            "socketcan" => {
                let n = &self.can.interface;
                if n.is_empty()
                    || n.len() > 15
                    || n.contains('/')
                    || n.contains(char::is_whitespace)
                {
                    return Err(invalid(
                        "can.interface",
                        format!("{n:?}"),
                        "must be a Linux interface name (1-15 chars, no '/' or spaces)",
                    ));
                }
            }
            "virtual" => {}
            t => {
                return Err(invalid(
                    "can.transport",
                    format!("{t:?}"),
                    "must be \"socketcan\" or \"virtual\"",
                ))
            }
        }
        self.cameras.validate().map_err(|e| match e {
            neat_cameras::CameraError::Config {
                field,
                value,
                reason,
            } => RuntimeConfigError::Invalid {
                field,
                value,
                reason,
            },
            // `validate` returns only `Config`; any other is still named.
            e => RuntimeConfigError::Invalid {
                field: "cameras".into(),
                value: e.to_string(),
                reason: "is refused",
            },
        })?;
        let p = &self.perception;
        match p.mode.as_str() {
            "model" => {
                if p.model_dir.as_os_str().is_empty() {
                    return Err(invalid(
                        "perception.model_dir",
                        "\"\"",
                        "must name the exported model directory",
                    ));
                }
                if p.source.is_empty() {
                    return Err(invalid(
                        "perception.source",
                        "\"\"",
                        "must be \"synthetic\", \"v4l2\" or a route directory",
                    ));
                }
            }
            "scripted" => {}
            m => {
                return Err(invalid(
                    "perception.mode",
                    format!("{m:?}"),
                    "must be \"model\" or \"scripted\"",
                ))
            }
        }
        in_bounds("perception.threads", p.threads, 1..=64, "must be in 1..=64")?;
        in_range(
            "perception.min_period_ms",
            p.min_period_ms,
            1.0,
            10_000.0,
            "must be in [1, 10000] ms (0 would let a fast source spin a core and flood the log)",
        )?;
        in_range(
            "perception.watchdog_ms",
            p.watchdog_ms,
            self.control.max_perception_age_ms,
            600_000.0,
            "must be in [control.max_perception_age_ms, 600000] ms",
        )?;
        if !(p.scripted_speed_mps.is_finite()
            && p.scripted_speed_mps >= 0.0
            && p.scripted_speed_mps <= 30.0)
        {
            return Err(invalid(
                "perception.scripted_speed_mps",
                p.scripted_speed_mps,
                "must be in [0, 30] m/s",
            ));
        }
        // The scripted red window: both ends or neither, each a time after
        // start, the end not before the start.
        let window_reason = "must be in [0, 2592000] s (30 days after start)";
        match (p.scripted_red_from_s, p.scripted_red_to_s) {
            (None, None) => {}
            (Some(from), Some(to)) => {
                in_range(
                    "perception.scripted_red_from_s",
                    from,
                    0.0,
                    MAX_SCRIPTED_TIME_S,
                    window_reason,
                )?;
                in_range(
                    "perception.scripted_red_to_s",
                    to,
                    0.0,
                    MAX_SCRIPTED_TIME_S,
                    window_reason,
                )?;
                if to < from {
                    return Err(invalid(
                        "perception.scripted_red_to_s",
                        to,
                        "must be >= scripted_red_from_s",
                    ));
                }
            }
            (Some(_), None) => {
                return Err(invalid(
                    "perception.scripted_red_to_s",
                    "(unset)",
                    "must be set with scripted_red_from_s",
                ))
            }
            (None, Some(_)) => {
                return Err(invalid(
                    "perception.scripted_red_from_s",
                    "(unset)",
                    "must be set with scripted_red_to_s",
                ))
            }
        }
        for (field, pol) in [
            ("realtime.control", &self.realtime.control),
            ("realtime.perception", &self.realtime.perception),
        ] {
            if pol.fifo_priority > 99 {
                return Err(invalid(
                    &format!("{field}.fifo_priority"),
                    pol.fifo_priority,
                    "must be in 0..=99",
                ));
            }
            if pol.cpu.is_some_and(|c| c >= 1024) {
                return Err(invalid(
                    &format!("{field}.cpu"),
                    pol.cpu.unwrap_or(0),
                    "must be < 1024",
                ));
            }
        }
        let lat = self.realtime.cpu_latency_max_us;
        if lat > crate::rt::CpuLatencyRequest::MAX_US {
            return Err(invalid(
                "realtime.cpu_latency_max_us",
                lat,
                "must fit the kernel's signed 32-bit request (<= 2147483647)",
            ));
        }
        self.logging.validate()?;
        Ok(())
    }

    /// The perception watchdog, ns.
    pub fn perception_watchdog_ns(&self) -> u64 {
        (self.perception.watchdog_ms * 1e6).round() as u64
    }

    /// The CPU wake-up latency bound to hold during a run, us (`None`: no request).
    pub fn cpu_latency_max_us(&self) -> Option<u32> {
        let r = &self.realtime;
        r.cpu_latency_request.then_some(r.cpu_latency_max_us)
    }

    /// With `realtime.require = true`, checks that this process is granted
    /// every request of the `[realtime]` table (see [`crate::rt::require_realtime`]);
    /// without it, always `Ok` (refusals are warnings during the run).
    pub fn check_realtime_required(&self) -> Result<(), crate::rt::RealtimeRefused> {
        let r = &self.realtime;
        if !r.require {
            return Ok(());
        }
        crate::rt::require_realtime(
            &r.control,
            &r.perception,
            self.cpu_latency_max_us(),
            std::path::Path::new(crate::rt::CPU_DMA_LATENCY),
        )
    }

    /// The control task parameters this config describes.
    pub fn control_params(&self) -> ControlParams {
        let c = &self.control;
        let ms = |v: f64| (v * 1e6).round() as u64;
        ControlParams {
            period_ns: ms(c.period_ms),
            max_perception_age_ns: ms(c.max_perception_age_ms),
            overrun_limit: c.overrun_limit,
            ego_motion_compensation: c.ego_motion_compensation,
            max_waypoint_range_m: c.max_waypoint_range_m as f32,
            status_every: (c.status_period_ms / c.period_ms).round().max(1.0) as u32,
            e2e: neat_can::E2eConfig {
                max_delta_counter: self.inputs.max_delta_counter,
                max_consecutive_errors: self.inputs.max_consecutive_errors,
                timeout_cycles: self.inputs.timeout_cycles,
                ok_to_recover: self.inputs.ok_to_recover,
            },
            bus_error_hold_ns: ms(self.inputs.bus_error_hold_ms),
            supervisor: self.supervisor,
        }
    }

    /// This configuration as TOML (numbers in shortest decimal form).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// The example `neat.toml`: every field at its default, without comments
    /// (the commented file is `deploy/neat.toml`).
    pub fn example_toml() -> String {
        Self::default().to_toml()
    }
}

#[cfg(test)]
#[path = "config_tests.rs"]
mod tests;
