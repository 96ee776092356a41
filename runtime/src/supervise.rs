//! Supervision of the real-time task set: which task ended and how, the
//! error a run returns, the safe-stop frames the CAN I/O task seals itself
//! when the control task has died, and the panic injection of HIL benches.
//!
//! Every task runs inside [`Supervision::supervise`], which catches a panic
//! (the build must keep `panic = "unwind"`), records it and logs it. The
//! control task reads [`Supervision::failed`] (one atomic load) every tick:
//! a dead task sets `task_failed`, which safe-stops an engaged vehicle, and
//! the run ends after `exit_safe_stop_periods` periods with
//! [`RuntimeError::TaskPanicked`] or [`RuntimeError::TaskExited`].

use crate::faults::Faults;
use crate::supervisor::SupervisorConfig;
use neat_can::codec::{Actuation, RuntimeState, RuntimeStatus};
use neat_can::spec::{ACTUATION, RUNTIME_STATUS};
use neat_can::{CanError, CanFrame};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Mutex;

/// A task of the real-time task set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Task {
    /// The control loop (`neat-control`).
    Control = 0,
    /// The CAN I/O task (`neat-can-io`).
    CanIo = 1,
    /// The perception task (`neat-perception`).
    Perception = 2,
    /// The logger (`neat-logger`).
    Logger = 3,
}

impl Task {
    /// Every task, index = discriminant.
    pub const ALL: [Task; 4] = [Task::Control, Task::CanIo, Task::Perception, Task::Logger];

    /// Name as used by the fault-injection variable and the logs.
    pub fn name(self) -> &'static str {
        match self {
            Task::Control => "control",
            Task::CanIo => "can_io",
            Task::Perception => "perception",
            Task::Logger => "logger",
        }
    }

    /// The task called `name` ([`Task::name`]).
    pub fn from_name(name: &str) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.name() == name)
    }
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How a task ended (or that it still runs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TaskEnd {
    /// Still running.
    Running,
    /// Returned where it should (end of the run; an exhausted recording).
    Finished,
    /// Panicked.
    Panicked,
    /// Returned while the run still needed it.
    Exited,
}

impl TaskEnd {
    /// Every end in discriminant order: the encoding in the supervisor's atomics.
    const ALL: [TaskEnd; 4] = [
        TaskEnd::Running,
        TaskEnd::Finished,
        TaskEnd::Panicked,
        TaskEnd::Exited,
    ];

    fn from_u8(v: u8) -> TaskEnd {
        Self::ALL
            .get(usize::from(v))
            .copied()
            .unwrap_or(TaskEnd::Running)
    }

    /// A panic or an unexpected exit.
    pub fn is_failure(self) -> bool {
        matches!(self, TaskEnd::Panicked | TaskEnd::Exited)
    }
}

/// Errors of a real-time run ([`crate::realtime::run`]).
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// A task's thread (or the CAN I/O task's reactor) could not be started.
    #[error("cannot start the {task} task: {source}")]
    Spawn {
        /// The task.
        task: Task,
        /// The OS error.
        source: std::io::Error,
    },
    /// The CAN bus could not be opened.
    #[error("CAN bus: {0}")]
    Bus(#[from] CanError),
    /// A task panicked; the run ended in safe-stop periods.
    #[error("the {task} task panicked: {message}; the run ended with safe-stop frames")]
    TaskPanicked {
        /// The first task that failed.
        task: Task,
        /// The panic message.
        message: String,
    },
    /// A task returned while the run still needed it.
    #[error("the {task} task ended unexpectedly; the run ended with safe-stop frames")]
    TaskExited {
        /// The first task that failed.
        task: Task,
    },
    /// Real-time scheduling (SCHED_FIFO, mlockall, pinning, CPU latency
    /// request) was refused where the configuration requires it.
    #[error("real-time scheduling refused: {what}")]
    RealtimeRefused {
        /// What was refused, and why.
        what: String,
    },
}

/// Liveness of the task set, shared by every task. The control task reads
/// it every tick through atomics only; the mutex holds the first failure's
/// message and is locked only by a dying task and after the run.
pub struct Supervision {
    ends: [AtomicU8; 4],
    failed: AtomicBool,
    ticks: AtomicU64,
    first_failure: Mutex<Option<(Task, TaskEnd, String)>>,
}

impl Default for Supervision {
    fn default() -> Self {
        Self::new()
    }
}

impl Supervision {
    /// Every task running, none failed.
    pub fn new() -> Self {
        Self {
            ends: std::array::from_fn(|_| AtomicU8::new(TaskEnd::Running as u8)),
            failed: AtomicBool::new(false),
            ticks: AtomicU64::new(0),
            first_failure: Mutex::new(None),
        }
    }

    /// How `task` ended so far.
    pub fn end(&self, task: Task) -> TaskEnd {
        TaskEnd::from_u8(self.ends[task as usize].load(Ordering::SeqCst))
    }

    /// True once any task failed (real-time safe: one atomic load).
    #[inline]
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::SeqCst)
    }

    /// A failed task and how it ended (the lowest-numbered one; for logs).
    pub fn first_failed(&self) -> Option<(Task, TaskEnd)> {
        Task::ALL
            .into_iter()
            .map(|t| (t, self.end(t)))
            .find(|(_, e)| e.is_failure())
    }

    /// Control ticks run so far (written by the control task).
    pub fn ticks(&self) -> u64 {
        self.ticks.load(Ordering::Relaxed)
    }

    /// Publishes the control task's tick count (real-time safe).
    #[inline]
    pub fn set_ticks(&self, ticks: u64) {
        self.ticks.store(ticks, Ordering::Relaxed);
    }

    /// Records how `task` ended (`detail`: the panic message, or why it
    /// exited); the first record of a task stands.
    pub fn mark(&self, task: Task, end: TaskEnd, detail: &str) {
        let slot = &self.ends[task as usize];
        if slot
            .compare_exchange(
                TaskEnd::Running as u8,
                end as u8,
                Ordering::SeqCst,
                Ordering::SeqCst,
            )
            .is_err()
        {
            return;
        }
        if end.is_failure() {
            let mut first = self.first_failure.lock().unwrap_or_else(|e| e.into_inner());
            if first.is_none() {
                *first = Some((task, end, detail.to_string()));
            }
            drop(first);
            self.failed.store(true, Ordering::SeqCst);
            let how = if end == TaskEnd::Panicked {
                "panicked"
            } else {
                "ended unexpectedly"
            };
            tracing::error!(
                "the {task} task {how} ({detail}); ending the run with safe-stop frames"
            );
        }
    }

    /// Runs `f` as `task`: a panic is caught, recorded and logged (`None`);
    /// a return is recorded as [`TaskEnd::Finished`] unless the task
    /// recorded another end itself. The panic is recorded from the panic
    /// hook, before the default hook prints (a backtrace can take hundreds
    /// of ms), so the other tasks react at once.
    pub fn supervise<T>(&self, task: Task, f: impl FnOnce() -> T) -> Option<T> {
        install_panic_hook();
        let outer = CURRENT.with(|c| c.replace((self as *const Supervision, task)));
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
        CURRENT.with(|c| c.set(outer));
        match r {
            Ok(v) => {
                self.mark(task, TaskEnd::Finished, "");
                Some(v)
            }
            Err(payload) => {
                self.mark(
                    task,
                    TaskEnd::Panicked,
                    panic_message::panic_message(&payload),
                );
                None
            }
        }
    }

    /// The error for the first failure, if any task failed.
    pub fn error(&self) -> Option<RuntimeError> {
        let first = self
            .first_failure
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        let (task, end, message) = first?;
        Some(match end {
            TaskEnd::Panicked => RuntimeError::TaskPanicked { task, message },
            _ => RuntimeError::TaskExited { task },
        })
    }
}

thread_local! {
    /// The supervision and task a `supervise` call on this thread runs (null: none).
    static CURRENT: std::cell::Cell<(*const Supervision, Task)> =
        const { std::cell::Cell::new((std::ptr::null(), Task::Control)) };
}

/// Installs (once per process) a panic hook that records the panic of a
/// supervised task, then calls the hook that was there before.
fn install_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let (sup, task) = CURRENT.with(|c| c.get());
            if !sup.is_null() {
                // SAFETY: `supervise` sets the pointer to itself for the
                // duration of its call on this thread, and a panic hook runs
                // on the panicking thread before unwinding leaves that call.
                let sup = unsafe { &*sup };
                sup.mark(
                    task,
                    TaskEnd::Panicked,
                    info.payload_as_str().unwrap_or("(non-text panic payload)"),
                );
            }
            previous(info);
        }));
    });
}

/// HIL fault injection: makes one task panic on purpose, to prove on a bench
/// that a dying task ends in safe-stop frames and exit code 7. Compiled into
/// every build but armed only when `neat-rt run` finds the environment
/// variable [`PanicInjection::ENV`] (`task` or `task@tick`, task one of
/// `control`, `can_io`, `perception`, `logger`). The armed task panics once
/// the control task has run `tick` ticks, or when the process receives
/// SIGUSR1 ([`install_injection_trigger`]), whichever comes first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PanicInjection {
    /// The task that panics.
    pub task: Task,
    /// Panic once this many control ticks have run (`None`: on SIGUSR1 only).
    pub at_tick: Option<u64>,
}

/// Set by SIGUSR1 while a panic injection is armed.
static INJECTION_TRIGGERED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigusr1(_sig: libc::c_int) {
    INJECTION_TRIGGERED.store(true, Ordering::SeqCst);
}

/// Makes SIGUSR1 fire an armed [`PanicInjection`] (call only when armed:
/// unarmed, SIGUSR1 keeps its default action).
pub fn install_injection_trigger() -> std::io::Result<()> {
    // SAFETY: the handler performs one atomic store; the struct is zeroed,
    // then filled.
    let rc = unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_sigusr1 as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGUSR1, &sa, std::ptr::null_mut())
    };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

impl PanicInjection {
    /// The environment variable that arms the injection.
    pub const ENV: &'static str = "NEAT_RT_INJECT_PANIC";

    /// Parses `task` or `task@tick`.
    pub fn parse(spec: &str) -> Result<Self, String> {
        let (name, tick) = match spec.split_once('@') {
            Some((n, t)) => (n, Some(t)),
            None => (spec, None),
        };
        let task = Task::from_name(name).ok_or_else(|| {
            format!(
                "{}={spec:?}: unknown task {name:?} (control, can_io, perception or logger)",
                Self::ENV
            )
        })?;
        let at_tick = tick
            .map(|t| {
                t.parse::<u64>()
                    .map_err(|_| format!("{}={spec:?}: {t:?} is not a tick count", Self::ENV))
            })
            .transpose()?;
        Ok(Self { task, at_tick })
    }

    /// The injection armed by the environment (`None`: the variable is unset).
    pub fn from_env() -> Result<Option<Self>, String> {
        match std::env::var(Self::ENV) {
            Ok(v) => Self::parse(&v).map(Some),
            Err(std::env::VarError::NotPresent) => Ok(None),
            Err(e) => Err(format!("{}: {e}", Self::ENV)),
        }
    }

    /// True when `task` is the armed one and its trigger has come.
    #[inline]
    pub fn fires(&self, task: Task, ticks: u64) -> bool {
        self.task == task
            && (self.at_tick.is_some_and(|t| ticks >= t)
                || INJECTION_TRIGGERED.load(Ordering::Relaxed))
    }
}

/// Panics as the injection `inj` asks, if it is armed for `task` and due.
#[inline]
pub fn inject(inj: Option<&PanicInjection>, task: Task, ticks: u64) {
    if inj.is_some_and(|i| i.fires(task, ticks)) {
        panic!(
            "injected panic in the {task} task at tick {ticks} ({})",
            PanicInjection::ENV
        );
    }
}

/// The safe-stop frames of a dead control task, sealed by the CAN I/O task.
///
/// Design: when the control thread panics, its state (controller,
/// supervisor, E2E senders) is not trusted any more, so it does not go on;
/// the CAN I/O task, which put every control frame on the bus and so knows
/// the last actuation and status frames the vehicle accepted, seals the
/// following frames itself: E2E counters continue from those frames, the
/// actuation ramps as the supervisor's safe stop does (throttle 0, brake up
/// to `safe_stop_brake` by `safe_stop_brake_ramp_per_tick`, steer towards 0
/// by `safe_stop_steer_delta_per_tick`) when the vehicle was engaged or
/// already stopping, and stays a zero command of the last state otherwise;
/// status frames add `task_failed`. When the CAN I/O task is dead too, no
/// frame can be sent and the vehicle's own actuation timeout applies.
#[derive(Debug, Clone)]
pub struct Fallback {
    cfg: SupervisorConfig,
    status_every: u32,
    last_actuation: Option<CanFrame>,
    last_status: Option<CanFrame>,
}

/// The frames of one fallback period (an actuation, maybe a status frame).
pub type FallbackFrames = heapless::Vec<CanFrame, 2>;

impl Fallback {
    /// Fallback frames ramped by `cfg`, a status frame every `status_every` periods.
    pub fn new(cfg: SupervisorConfig, status_every: u32) -> Self {
        Self {
            cfg,
            status_every: status_every.max(1),
            last_actuation: None,
            last_status: None,
        }
    }

    /// Notes a frame that reached the transport.
    #[inline]
    pub fn sent(&mut self, f: &CanFrame) {
        let id = f.id().raw();
        if id == u32::from(ACTUATION.id) {
            self.last_actuation = Some(*f);
        } else if id == u32::from(RUNTIME_STATUS.id) {
            self.last_status = Some(*f);
        }
    }

    /// Seals the frames of fallback period `k` (0 = the first) and notes them as sent.
    pub fn period(&mut self, k: u32) -> Result<FallbackFrames, CanError> {
        let mut out = FallbackFrames::new();
        let (last, counter) = match self.last_actuation {
            Some(f) => {
                let (a, c) = neat_can::decode::<Actuation>(&f)?;
                (a, (c + 1) & 0x0F)
            }
            None => (Actuation::default(), 0),
        };
        let next = match last.state {
            RuntimeState::Engaged | RuntimeState::SafeStop => {
                let c = &self.cfg;
                let d = c.safe_stop_steer_delta_per_tick;
                let steer = if last.steer > 0.0 {
                    (last.steer - d).max(0.0)
                } else {
                    (last.steer + d).min(0.0)
                };
                Actuation {
                    steer,
                    throttle: 0.0,
                    brake: if last.brake >= c.safe_stop_brake {
                        c.safe_stop_brake
                    } else {
                        (last.brake + c.safe_stop_brake_ramp_per_tick).min(c.safe_stop_brake)
                    },
                    state: RuntimeState::SafeStop,
                }
            }
            state => Actuation {
                state,
                ..Actuation::default()
            },
        };
        let act = neat_can::encode(&next, counter)?;
        self.last_actuation = Some(act);
        let _ = out.push(act);
        if k.is_multiple_of(self.status_every) {
            let (st, counter) = match self.last_status {
                Some(f) => {
                    let (s, c) = neat_can::decode::<RuntimeStatus>(&f)?;
                    (s, (c + 1) & 0x0F)
                }
                None => (
                    RuntimeStatus {
                        state: next.state,
                        fault_bits: 0,
                        deadline_misses: 0,
                        perception_age_ms: 0,
                        perception_latency_ms: 0,
                        log_degraded: false,
                    },
                    0,
                ),
            };
            let status = RuntimeStatus {
                state: next.state,
                fault_bits: st.fault_bits | (Faults::TASK_FAILED.0 & 0xFFFF) as u16,
                ..st
            };
            let f = neat_can::encode(&status, counter)?;
            self.last_status = Some(f);
            let _ = out.push(f);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_ends_survive_their_atomic_encoding() {
        for end in TaskEnd::ALL {
            assert_eq!(TaskEnd::from_u8(end as u8), end);
        }
        assert_eq!(TaskEnd::from_u8(200), TaskEnd::Running);
    }

    #[test]
    fn injection_specs_parse_and_name_what_is_wrong() {
        assert_eq!(
            PanicInjection::parse("control@40").unwrap(),
            PanicInjection {
                task: Task::Control,
                at_tick: Some(40)
            }
        );
        assert_eq!(PanicInjection::parse("can_io").unwrap().at_tick, None);
        let e = PanicInjection::parse("brakes").unwrap_err();
        assert!(
            e.contains("NEAT_RT_INJECT_PANIC") && e.contains("brakes"),
            "{e}"
        );
        let e = PanicInjection::parse("logger@soon").unwrap_err();
        assert!(e.contains("soon"), "{e}");
        let i = PanicInjection::parse("logger@3").unwrap();
        assert!(!i.fires(Task::Logger, 2) && i.fires(Task::Logger, 3));
        assert!(!i.fires(Task::Control, 3));
    }

    #[test]
    fn the_first_failure_is_the_error_and_later_marks_do_not_overwrite() {
        let s = Supervision::new();
        assert!(!s.failed() && s.error().is_none());
        assert_eq!(s.supervise(Task::Logger, || 5), Some(5));
        assert_eq!(s.end(Task::Logger), TaskEnd::Finished);
        assert!(!s.failed());
        let r: Option<()> = s.supervise(Task::Perception, || panic!("frame {}", 7));
        assert!(r.is_none());
        s.mark(Task::CanIo, TaskEnd::Exited, "gone");
        s.mark(Task::Perception, TaskEnd::Finished, "");
        assert!(s.failed());
        assert_eq!(s.end(Task::Perception), TaskEnd::Panicked);
        assert_eq!(s.first_failed(), Some((Task::CanIo, TaskEnd::Exited)));
        match s.error() {
            Some(RuntimeError::TaskPanicked { task, message }) => {
                assert_eq!(task, Task::Perception);
                assert_eq!(message, "frame 7");
            }
            e => panic!("{e:?}"),
        }
    }

    #[test]
    fn fallback_frames_continue_the_counters_and_ramp_the_safe_stop() {
        let cfg = SupervisorConfig::default();
        let mut fb = Fallback::new(cfg, 2);
        let engaged = Actuation {
            steer: 0.12,
            throttle: 0.3,
            brake: 0.0,
            state: RuntimeState::Engaged,
        };
        fb.sent(&neat_can::encode(&engaged, 14).unwrap());
        let st = RuntimeStatus {
            state: RuntimeState::Engaged,
            fault_bits: Faults::OVERRUN.0 as u16,
            deadline_misses: 9,
            perception_age_ms: 40,
            perception_latency_ms: 30,
            log_degraded: false,
        };
        fb.sent(&neat_can::encode(&st, 3).unwrap());
        let mut brake = 0.0;
        let mut steer = 0.12;
        for k in 0..6u32 {
            let frames = fb.period(k).unwrap();
            let (a, c) = neat_can::decode::<Actuation>(&frames[0]).unwrap();
            assert_eq!(c, (15 + k as u8) & 0x0F, "actuation counter, period {k}");
            assert_eq!(a.state, RuntimeState::SafeStop);
            assert_eq!(a.throttle, 0.0);
            // Ramps as the supervisor does (values within the codec's resolution).
            assert!(a.brake > 0.0 && a.brake >= brake - 1e-3, "{a:?}");
            assert!(a.brake <= cfg.safe_stop_brake + 1e-3, "{a:?}");
            assert!(a.steer <= steer + 1e-3 && a.steer >= -1e-3, "{a:?}");
            brake = a.brake;
            steer = a.steer;
            if k % 2 == 0 {
                let (s, c) = neat_can::decode::<RuntimeStatus>(&frames[1]).unwrap();
                assert_eq!(c, 4 + (k / 2) as u8);
                assert_eq!(s.state, RuntimeState::SafeStop);
                let f = Faults(u32::from(s.fault_bits));
                assert!(f.contains(Faults::TASK_FAILED | Faults::OVERRUN), "{f}");
                assert_eq!(s.deadline_misses, 9);
            } else {
                assert_eq!(frames.len(), 1);
            }
        }
        assert!((brake - cfg.safe_stop_brake).abs() < 1e-2, "{brake}");
        assert!(steer.abs() < 1e-2, "{steer}");
    }

    #[test]
    fn fallback_of_an_idle_runtime_keeps_its_state_with_zero_commands() {
        let mut fb = Fallback::new(SupervisorConfig::default(), 1);
        let frames = fb.period(0).unwrap();
        let (a, c) = neat_can::decode::<Actuation>(&frames[0]).unwrap();
        assert_eq!(
            (a.state, a.throttle, a.brake, c),
            (RuntimeState::Init, 0.0, 0.0, 0)
        );
        let standby = Actuation {
            state: RuntimeState::Standby,
            ..Actuation::default()
        };
        fb.sent(&neat_can::encode(&standby, 5).unwrap());
        let (a, c) = neat_can::decode::<Actuation>(&fb.period(1).unwrap()[0]).unwrap();
        assert_eq!((a.state, a.brake, c), (RuntimeState::Standby, 0.0, 6));
    }
}
