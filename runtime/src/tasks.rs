//! The task set as data: one row per thread of a run, in start order, with
//! its name, scheduling and CPU. [`crate::realtime`] starts its threads
//! from this table and nothing else; the bodies it runs are bound to the
//! rows there.
//!
//! | task | thread | scheduling | CPU |
//! |---|---|---|---|
//! | CAN I/O | `neat-can-io` | SCHED_FIFO control - 10 when control has FIFO ([`can_io_policy`]) | unpinned |
//! | perception | `neat-perception` | `rt_perception` (normal by default) | `rt_perception.cpu` |
//! | GNSS (with `route.source = "gnss"`, unsupervised) | `neat-gnss` | normal | unpinned |
//! | logger | `neat-logger` | SCHED_FIFO [`LOGGER_FIFO_PRIORITY`] when control has FIFO, else nice [`LOGGER_NICE`] ([`logger_scheduling`]) | unpinned |
//! | control | `neat-control` | `rt_control` (SCHED_FIFO 80, mlockall) | `rt_control.cpu` |
//!
//! The CAN I/O task opens the bus: the tasks after it start only once the
//! bus is open, so that a missing interface is an error before anything
//! else runs. Control starts last, when every channel has its other end.

use crate::control_task::ControlStats;
use crate::recorder::RecorderOut;
use crate::rt::{apply_realtime, RtGranted, RtPolicy};
use crate::supervise::{Supervision, Task};

/// The logger's nice value when the set runs without SCHED_FIFO: the lowest
/// priority of the set.
pub const LOGGER_NICE: i32 = 10;

/// The logger's static priority when control runs SCHED_FIFO: the lowest
/// real-time priority, below every other real-time task of the set but above
/// all normal load, so that a crash loses at most one drain of the rings
/// however busy the machine is.
pub const LOGGER_FIFO_PRIORITY: u8 = 1;

/// How a task's thread is scheduled, applied by the thread itself first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheduling {
    /// [`apply_realtime`] with this policy (SCHED_FIFO priority, CPU pin,
    /// mlockall; a refusal is a warning naming the task).
    Realtime(RtPolicy),
    /// Normal scheduling at this nice value.
    Nice(i32),
    /// Normal scheduling as inherited.
    Normal,
}

impl Scheduling {
    /// Applies the scheduling to the calling thread; `what` names the task
    /// in the warnings. What was granted (nothing for normal scheduling).
    pub fn apply(&self, what: &str) -> RtGranted {
        match self {
            Scheduling::Realtime(policy) => apply_realtime(policy, what),
            Scheduling::Nice(nice) => {
                // SAFETY: plain syscall; changes this thread's priority only.
                unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, *nice) };
                RtGranted::default()
            }
            Scheduling::Normal => RtGranted::default(),
        }
    }

    /// The CPU the thread is pinned to (`None`: unpinned).
    pub fn cpu(&self) -> Option<usize> {
        match self {
            Scheduling::Realtime(p) => p.cpu,
            _ => None,
        }
    }
}

/// One row of the task set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskSpec {
    /// The supervised task (`None`: unsupervised; its death is no task
    /// failure, and a thread that cannot start is logged, not an error).
    pub task: Option<Task>,
    /// The thread's name.
    pub thread: &'static str,
    /// What scheduling warnings call the task.
    pub what: &'static str,
    /// Its scheduling.
    pub scheduling: Scheduling,
    /// The tasks after it start only once it has opened the bus.
    pub opens_bus: bool,
}

/// Rows of a task set (at most one per thread kind).
pub type TaskSet = heapless::Vec<TaskSpec, 5>;

/// The task set of a run with control scheduled by `control` and
/// perception by `perception`, the GNSS task only with `gnss`; in start
/// order.
pub fn task_set(control: &RtPolicy, perception: &RtPolicy, gnss: bool) -> TaskSet {
    use Scheduling::{Normal, Realtime};
    #[rustfmt::skip]
    let rows = [
        // task                  thread             warnings name  scheduling                           opens the bus
        (Some(Task::CanIo),      "neat-can-io",     "CAN I/O",     Realtime(can_io_policy(control)),    true),
        (Some(Task::Perception), "neat-perception", "perception",  Realtime(*perception),               false),
        (None,                   "neat-gnss",       "GNSS",        Normal,                              false),
        (Some(Task::Logger),     "neat-logger",     "logger",      logger_scheduling(control),          false),
        (Some(Task::Control),    "neat-control",    "control",     Realtime(*control),                  false),
    ];
    rows.into_iter()
        // The GNSS task, the one unsupervised row, runs only with `gnss`.
        .filter(|(task, ..)| task.is_some() || gnss)
        .map(|(task, thread, what, scheduling, opens_bus)| TaskSpec {
            task,
            thread,
            what,
            scheduling,
            opens_bus,
        })
        .collect()
}

/// What a task's body hands back.
pub(crate) enum TaskOut {
    /// Nothing to report (CAN I/O, GNSS: their counts are shared atomics).
    Done,
    /// Perception results published, and how many were failures.
    Perception((u64, u64)),
    /// The recorder's statistics (boxed: the histograms are large).
    Logger(Box<RecorderOut>),
    /// The control task's statistics.
    Control(ControlStats),
}

/// A task's body: given what its scheduling obtained, runs the task.
pub(crate) type Body<'s> = Box<dyn FnOnce(RtGranted) -> TaskOut + Send + 's>;

/// Starts the thread of `spec` in `s`: named, its scheduling applied by
/// the thread first, its body run supervised as `spec.task` (`None` from
/// the join: it panicked).
pub(crate) fn start<'s>(
    s: &'s std::thread::Scope<'s, '_>,
    spec: TaskSpec,
    sup: &'s Supervision,
    body: Body<'s>,
) -> std::io::Result<std::thread::ScopedJoinHandle<'s, Option<TaskOut>>> {
    std::thread::Builder::new()
        .name(spec.thread.into())
        .spawn_scoped(s, move || {
            let run = move || body(spec.scheduling.apply(spec.what));
            match spec.task {
                Some(task) => sup.supervise(task, run),
                None => Some(run()),
            }
        })
}

/// The CAN I/O task's scheduling: static priority just below the control
/// task (SCHED_FIFO control - 10) when control runs SCHED_FIFO, so that input
/// frames reach the control task and its frames reach the bus on a busy
/// machine; unpinned, normal scheduling otherwise. It sleeps in epoll between
/// events, so it never starves lower tasks.
pub fn can_io_policy(control: &RtPolicy) -> RtPolicy {
    RtPolicy {
        fifo_priority: if control.fifo_priority > 10 {
            control.fifo_priority - 10
        } else {
            control.fifo_priority.min(1)
        },
        cpu: None,
        mlockall: false,
    }
}

/// The logger's scheduling: SCHED_FIFO [`LOGGER_FIFO_PRIORITY`] (unpinned, no
/// mlockall) when control runs SCHED_FIFO, nice [`LOGGER_NICE`] otherwise. It
/// sleeps between drains (20 ms) and in the kernel for its writes and syncs,
/// so it never starves normal tasks for long.
pub fn logger_scheduling(control: &RtPolicy) -> Scheduling {
    if control.fifo_priority > 0 {
        Scheduling::Realtime(RtPolicy {
            fifo_priority: LOGGER_FIFO_PRIORITY,
            cpu: None,
            mlockall: false,
        })
    } else {
        Scheduling::Nice(LOGGER_NICE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_task_set_starts_can_io_first_and_control_last_with_their_policies() {
        let control = RtPolicy {
            fifo_priority: 80,
            cpu: Some(0),
            mlockall: true,
        };
        let perception = RtPolicy {
            fifo_priority: 0,
            cpu: Some(1),
            mlockall: false,
        };
        let set = task_set(&control, &perception, true);
        let names: Vec<_> = set.iter().map(|t| t.thread).collect();
        assert_eq!(
            names,
            [
                "neat-can-io",
                "neat-perception",
                "neat-gnss",
                "neat-logger",
                "neat-control"
            ]
        );
        let io = &set[0];
        assert!(io.opens_bus && set[1..].iter().all(|t| !t.opens_bus));
        assert_eq!(
            io.scheduling,
            Scheduling::Realtime(RtPolicy {
                fifo_priority: 70,
                cpu: None,
                mlockall: false
            })
        );
        assert_eq!(set[1].scheduling.cpu(), Some(1));
        assert_eq!(set[2].task, None);
        assert_eq!(
            set[3].scheduling,
            Scheduling::Realtime(RtPolicy {
                fifo_priority: 1,
                cpu: None,
                mlockall: false
            })
        );
        assert_eq!(set[4].scheduling, Scheduling::Realtime(control));
        let without_gnss = task_set(&control, &perception, false);
        assert!(without_gnss.iter().all(|t| t.thread != "neat-gnss"));
        assert_eq!(without_gnss.len(), 4);
        let normal = RtPolicy {
            fifo_priority: 0,
            cpu: None,
            mlockall: false,
        };
        let unprivileged = task_set(&normal, &normal, false);
        assert_eq!(unprivileged[2].scheduling, Scheduling::Nice(10));
    }

    #[test]
    fn can_io_runs_ten_below_a_fifo_control_task_and_normal_otherwise() {
        let at = |p| {
            can_io_policy(&RtPolicy {
                fifo_priority: p,
                cpu: Some(3),
                mlockall: true,
            })
        };
        assert_eq!(at(80).fifo_priority, 70);
        assert_eq!(at(5).fifo_priority, 1);
        assert_eq!(at(0).fifo_priority, 0);
        assert_eq!((at(80).cpu, at(80).mlockall), (None, false));
    }
}
