//! The run options of a config.

use crate::config::RuntimeConfig;
use crate::realtime::RunOptions;
use crate::recorder::RecordingOptions;
use crate::supervise::PanicInjection;
use neat_models::ControllerConfig;

/// Run options from a config: `controller` (from
/// [`super::perception_from_config`]), at most `ticks` control ticks, and
/// the HIL injection armed (`None` in a normal run).
pub fn options_from_config(
    cfg: &RuntimeConfig,
    controller: ControllerConfig,
    ticks: Option<u64>,
    inject_panic: Option<PanicInjection>,
) -> RunOptions {
    RunOptions {
        params: cfg.control_params(),
        controller,
        rt_control: cfg.realtime.control,
        rt_perception: cfg.realtime.perception,
        cpu_latency_max_us: cfg.cpu_latency_max_us(),
        perception_min_period_ns: (cfg.perception.min_period_ms * 1e6) as u64,
        perception_watchdog_ns: cfg.perception_watchdog_ns(),
        inject_panic,
        exit_safe_stop_periods: cfg.control.exit_safe_stop_periods,
        max_ticks: ticks,
        telemetry_path: cfg.logging.telemetry.clone(),
        log_path: cfg.logging.log.clone(),
        recording: recording_options(cfg),
    }
}

/// The recorder's options. The CAN log names the configured interface, or
/// `virtual` for the in-process bus, which echoes a node's own frames.
pub fn recording_options(cfg: &RuntimeConfig) -> RecordingOptions {
    let virtual_bus = cfg.can.transport == "virtual";
    let iface = if virtual_bus {
        "virtual"
    } else {
        cfg.can.interface.as_str()
    };
    RecordingOptions::from_config(&cfg.logging, iface, virtual_bus)
}
