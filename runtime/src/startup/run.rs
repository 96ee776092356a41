//! A whole run from a config, as `neat-rt run` does it: the shutdown
//! signals and the HIL injection armed, the real-time and recorder gates,
//! the route planner and perception built, the systemd notification, the
//! bus of `[can]`, and the task set run to its end.

use super::StartupError;
use crate::config::RuntimeConfig;
use crate::realtime::{self, RunSummary};
use crate::supervise::{PanicInjection, RuntimeError};

/// Starts and runs the task set of `cfg` for at most `ticks` control ticks
/// (`None`: until a shutdown signal), with `inject_panic` armed (`None` in
/// a normal run). The shutdown handlers are installed first, so that a
/// signal during the model load still ends in the safe-stop periods.
pub fn run_from_config(
    cfg: &RuntimeConfig,
    ticks: Option<u64>,
    inject_panic: Option<PanicInjection>,
) -> Result<RunSummary, StartupError> {
    realtime::install_signal_handlers().map_err(StartupError::Signals)?;
    if let Some(i) = &inject_panic {
        crate::supervise::install_injection_trigger().map_err(StartupError::InjectionTrigger)?;
        tracing::warn!(
            task = %i.task,
            at_tick = ?i.at_tick,
            "HIL fault injection armed ({}): the task panics at that tick or on SIGUSR1",
            PanicInjection::ENV
        );
    }
    cfg.check_realtime_required()?;
    crate::recorder::preflight(&cfg.logging)?;
    let gnss = super::gnss_from_config(cfg)?;
    let (src, controller) = super::perception_from_config(cfg)?;
    let opts = super::options_from_config(cfg, controller, ticks, inject_panic);
    // READY=1 and watchdog keep-alives while the control task ticks (under systemd).
    let _service = crate::notify::ServiceNotify::start_from_env()?;
    let result = if cfg.can.transport == "virtual" {
        let bus = neat_can::VirtualBus::new(1024);
        realtime::run_with_gnss(&opts, gnss, move || Ok(bus.open(&[], true)), src)
    } else {
        let iface = cfg.can.interface.clone();
        realtime::run_with_gnss(
            &opts,
            gnss,
            move || {
                neat_can::socketcan_bus::open(&neat_can::socketcan_bus::SocketCanConfig::for_node(
                    &iface,
                    neat_can::Node::Neat,
                ))
            },
            src,
        )
    };
    result.map_err(|e| match e {
        RuntimeError::Bus(_) => StartupError::Bus {
            interface: cfg.can.interface.clone(),
            source: e,
        },
        e => StartupError::Run(e),
    })
}
