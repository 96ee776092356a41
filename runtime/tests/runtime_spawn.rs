//! A task that cannot start is a start error of that task, never a bus
//! error: with no file descriptor left for the CAN I/O task's reactor the
//! run returns `RuntimeError::Spawn` naming the CAN I/O task, and the bus
//! is never tried. One test in its own binary: it lowers the process's
//! descriptor limit while it runs.

use neat_runtime::realtime::{self, RunOptions, RuntimeError};
use neat_runtime::{ControlParams, Perceived, ScriptedPerception, Task};
use std::sync::atomic::{AtomicBool, Ordering};

fn options() -> RunOptions {
    RunOptions {
        perception_min_period_ns: 20_000_000,
        max_ticks: Some(10),
        ..RunOptions::unprivileged(ControlParams {
            period_ns: 20_000_000,
            ..Default::default()
        })
    }
}

/// The lowest descriptor number not in use: a limit at it refuses any new one.
fn next_free_fd() -> libc::rlim_t {
    // SAFETY: dup of stdin's descriptor number; the copy is closed at once.
    let fd = unsafe { libc::dup(0) };
    assert!(fd >= 0, "dup: {}", std::io::Error::last_os_error());
    // SAFETY: `fd` was just opened here.
    unsafe { libc::close(fd) };
    fd as libc::rlim_t
}

fn set_nofile(soft: libc::rlim_t, hard: libc::rlim_t) {
    let lim = libc::rlimit {
        rlim_cur: soft,
        rlim_max: hard,
    };
    // SAFETY: a valid rlimit struct for this process.
    let rc = unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &lim) };
    assert_eq!(rc, 0, "setrlimit: {}", std::io::Error::last_os_error());
}

#[test]
fn a_can_io_task_that_cannot_start_is_a_spawn_error_not_a_bus_error() {
    let mut old = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `old` is a valid rlimit struct to fill.
    assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut old) }, 0);
    let bus_tried = AtomicBool::new(false);
    let opts = options();
    let perception = ScriptedPerception::new(|_: &neat_runtime::EgoState| Perceived::Failed);
    set_nofile(next_free_fd(), old.rlim_max);
    let result = realtime::run(
        &opts,
        || {
            bus_tried.store(true, Ordering::SeqCst);
            Ok(neat_can::VirtualBus::new(16).open(&[], true))
        },
        perception,
    );
    set_nofile(old.rlim_cur, old.rlim_max);
    match result {
        Err(RuntimeError::Spawn { task, source }) => {
            assert_eq!(task, Task::CanIo, "{source}");
            assert_eq!(source.raw_os_error(), Some(libc::EMFILE), "{source}");
        }
        other => panic!("expected RuntimeError::Spawn of the CAN I/O task, got {other:?}"),
    }
    assert!(!bus_tried.load(Ordering::SeqCst), "the bus was tried");
}
