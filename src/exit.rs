//! Process exit codes of `neat-rt`: how a run or a tool ended, for scripts,
//! systemd (`Restart=on-failure`, `SuccessExitStatus=`) and HIL benches.
//! Errors are mapped by type, walking the error's chain from the outside in;
//! the first type with a code wins, anything else is [`INPUT`].

use neat_runtime::config::RuntimeConfigError;
use neat_runtime::{RuntimeError, StartupError};

/// Clean stop (a requested shutdown or `--ticks` end from a healthy state), or success.
pub const OK: u8 = 0;
/// Input refused, or another error.
pub const INPUT: u8 = 1;
/// Command-line usage (clap's own code).
pub const USAGE: u8 = 2;
/// Configuration error (runtime config, NEAT config, controller constants).
pub const CONFIG: u8 = 3;
/// Model error: load, integrity, contract.
pub const MODEL: u8 = 4;
/// CAN bus error.
pub const BUS: u8 = 5;
/// The run ended after a fault: the vehicle was in a safe stop for a fault
/// other than the requested shutdown when the run's end began.
pub const FAULT_STOP: u8 = 6;
/// A runtime task died (panic or unexpected exit); safe-stop frames were sent.
pub const TASK_DIED: u8 = 7;
/// Real-time scheduling refused while `realtime.require = true`.
pub const REALTIME_REFUSED: u8 = 8;

/// The table for `neat-rt --help`.
pub const HELP: &str = "\
Exit status:
  0  clean stop (shutdown signal or --ticks from a healthy state), or success
  1  input refused, or another error
  2  command-line usage
  3  configuration error
  4  model error (load, integrity, contract)
  5  CAN bus error
  6  `run` ended after a fault (the vehicle was in a fault safe stop)
  7  a runtime task died (panic or unexpected exit); safe-stop frames were sent
  8  real-time scheduling refused while realtime.require = true

SIGINT, SIGTERM, SIGHUP and SIGQUIT end `run` with safe-stop frames and flushed logs.";

/// An error that names its exit code itself (refusals without a typed source).
#[derive(Debug)]
pub struct Coded {
    /// The exit code.
    pub code: u8,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for Coded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Coded {}

/// An error with exit code `code` and `message`.
pub fn coded(code: u8, message: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(Coded {
        code,
        message: message.to_string(),
    })
}

/// The error as one line, "what: why: cause", from the outermost layer in.
/// A cause whose text the line already ends with is left out: the library
/// errors that name their cause in their own message also expose it as
/// their `source`, and the line would say it twice.
pub fn message_of(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.ends_with(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

/// The exit code of an error.
pub fn code_of(e: &anyhow::Error) -> u8 {
    e.chain().find_map(code_of_cause).unwrap_or(INPUT)
}

fn code_of_cause(cause: &(dyn std::error::Error + 'static)) -> Option<u8> {
    if let Some(c) = cause.downcast_ref::<Coded>() {
        return Some(c.code);
    }
    if let Some(s) = cause.downcast_ref::<StartupError>() {
        return code_of_startup(s);
    }
    if let Some(r) = cause.downcast_ref::<RuntimeError>() {
        return Some(code_of_run(r));
    }
    if cause.is::<neat_runtime::rt::RealtimeRefused>() {
        return Some(REALTIME_REFUSED);
    }
    if cause.is::<RuntimeConfigError>() {
        return Some(CONFIG);
    }
    if cause.is::<neat_models::ManifestError>() {
        return Some(MODEL);
    }
    if let Some(p) = cause.downcast_ref::<neat_perception::PerceptionError>() {
        // Camera frames, recorded drives and their values are input; the
        // rest is told by the error itself.
        return p.is_model_error().then_some(MODEL);
    }
    if cause.is::<neat_can::CanError>() {
        return Some(BUS);
    }
    None
}

fn code_of_run(r: &RuntimeError) -> u8 {
    match r {
        RuntimeError::Bus(_) => BUS,
        RuntimeError::TaskPanicked { .. } | RuntimeError::TaskExited { .. } => TASK_DIED,
        RuntimeError::RealtimeRefused { .. } => REALTIME_REFUSED,
        RuntimeError::Spawn { .. } => INPUT,
    }
}

/// A start-up refusal's code; `None` where its source tells (the
/// perception error of a model load, an OS error).
fn code_of_startup(s: &StartupError) -> Option<u8> {
    use StartupError as S;
    match s {
        S::Config(e) => code_of_cause(e),
        S::RealtimeRefused(_) => Some(REALTIME_REFUSED),
        S::Run(r) => Some(code_of_run(r)),
        S::Signals(_) | S::InjectionTrigger(_) | S::Notify(_) => None,
        S::Model { .. } | S::WarmUp(_) | S::Bus { .. } => None,
        S::RouteFile(_)
        | S::RoutePlanner { .. }
        | S::NeatConfig { .. }
        | S::Controller(_)
        | S::NoModel { .. }
        | S::PerceptionAge { .. }
        | S::Cameras(_)
        | S::Replay { .. } => Some(CONFIG),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn errors_map_to_their_codes_through_context() {
        let cfg =
            neat_runtime::config::RuntimeConfig::from_toml_str("[control]\nperiod_ms = 0.0\n", "t")
                .unwrap_err();
        let e = anyhow::Error::new(cfg).context("loading");
        assert_eq!(code_of(&e), CONFIG);
        let e = anyhow::Error::new(RuntimeError::TaskPanicked {
            task: neat_runtime::Task::Control,
            message: "boom".into(),
        })
        .context("can.interface vcan0");
        assert_eq!(code_of(&e), TASK_DIED);
        let e: anyhow::Error = Err::<(), _>(neat_can::CanError::InterfaceDown)
            .context("opening")
            .unwrap_err();
        assert_eq!(code_of(&e), BUS);
        let e = anyhow::Error::new(RuntimeError::Bus(neat_can::CanError::InterfaceDown));
        assert_eq!(code_of(&e), BUS);
        let e = anyhow::Error::new(neat_perception::PerceptionError::Contract {
            file: "encoder.onnx".into(),
            message: "shape".into(),
        });
        assert_eq!(code_of(&e), MODEL);
        let e = anyhow::Error::new(neat_perception::PerceptionError::Dataset {
            path: "x".into(),
            message: "missing".into(),
        });
        assert_eq!(code_of(&e), INPUT);
        // The outermost coded layer wins over a typed source inside it.
        let e = coded(FAULT_STOP, "stopped").context("run");
        assert_eq!(code_of(&e), FAULT_STOP);
        assert_eq!(code_of(&anyhow::anyhow!("other")), INPUT);
    }

    #[test]
    fn a_cause_is_printed_once_and_every_context_layer_kept() {
        // `ConfigError::Io` names its cause in its message and as its source.
        let dir = tempfile::tempdir().unwrap();
        let read = neat_models::NeatConfig::from_file(dir.path()).unwrap_err();
        let cause = match &read {
            neat_models::ConfigError::Io { source, .. } => source.to_string(),
            other => panic!("expected an I/O error, got {other:?}"),
        };
        let e = anyhow::Error::new(read).context("loading the model");
        let line = message_of(&e);
        assert_eq!(line.matches(cause.as_str()).count(), 1, "{line}");
        assert!(
            line.starts_with("loading the model: cannot read config "),
            "{line}"
        );
        assert!(line.ends_with(&cause), "{line}");
        // Layers that do not repeat each other are all there, in order.
        let e = anyhow::anyhow!("inner").context("middle").context("outer");
        assert_eq!(message_of(&e), "outer: middle: inner");
        assert_eq!(message_of(&anyhow::anyhow!("alone")), "alone");
    }

    #[test]
    fn start_up_errors_map_to_the_codes_of_what_they_refuse() {
        let code = |e: StartupError| code_of(&anyhow::Error::new(e).context("run"));
        let age = StartupError::PerceptionAge {
            limit_ms: 250.0,
            fastest_ms: 412.0,
        };
        assert_eq!(code(age), CONFIG);
        let model = StartupError::Model {
            dir: "m".into(),
            source: neat_perception::PerceptionError::Contract {
                file: "encoder.onnx".into(),
                message: "shape".into(),
            },
        };
        assert_eq!(code(model), MODEL);
        let bus = StartupError::Bus {
            interface: "vcan0".into(),
            source: RuntimeError::Bus(neat_can::CanError::InterfaceDown),
        };
        assert_eq!(code(bus), BUS);
        let died = StartupError::Run(RuntimeError::TaskExited {
            task: neat_runtime::Task::Logger,
        });
        assert_eq!(code(died), TASK_DIED);
        let refused = neat_runtime::rt::RealtimeRefused { refused: vec![] };
        assert_eq!(code(refused.into()), REALTIME_REFUSED);
        let cfg =
            neat_runtime::config::RuntimeConfig::from_toml_str("[control]\nperiod_ms = 0.0\n", "t")
                .unwrap_err();
        assert_eq!(code(cfg.into()), CONFIG);
        let io = std::io::Error::from_raw_os_error(libc::EINVAL);
        assert_eq!(code(StartupError::Signals(io)), INPUT);
    }
}
