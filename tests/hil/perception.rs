//! Scripted perception with fault injection (NaN results, stalls).

use super::*;

// ------------------------------------------------------------------ perception

/// Perception fault modes.
pub const PERC_OK: u8 = 0;
pub const PERC_NAN: u8 = 1;
pub const PERC_STALL: u8 = 2;

/// Fault injection into the scripted perception closure.
#[derive(Default)]
pub struct PerceptionCtl {
    pub mode: AtomicU8,
    /// Capture time (monotonic ns) of the latest good result.
    pub last_good_capture_ns: AtomicU64,
    /// Monotonic ns when the first faulty result was produced / the stall began.
    pub first_bad_ns: AtomicU64,
    /// Capture time of the last good result before the first fault.
    pub last_good_before_fault_ns: AtomicU64,
    /// The run is over: end any stall.
    pub done: AtomicBool,
    /// Failures of a watched source count from here on (the injection);
    /// see [`super::cameras::CameraScript`].
    pub armed: AtomicBool,
    /// Good results stamped with a camera exposure time.
    pub exposures: AtomicU64,
    /// (result sequence number, exposure time ns) of each such result.
    pub exposure_log: Mutex<Vec<(u64, u64)>>,
}

impl PerceptionCtl {
    /// On the first faulty call: remembers when, and the last good capture
    /// before it (calls are sequential on the perception thread).
    pub fn note_first_bad(&self) {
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

pub fn scripted_perception(
    snapshot: Arc<Mutex<Snapshot>>,
    ctl: Arc<PerceptionCtl>,
) -> ScriptedPerception<impl FnMut(&EgoState) -> Perceived + Send> {
    ScriptedPerception::new(scripted_results(snapshot, ctl))
}

/// The script behind [`scripted_perception`]: waypoints and red light from
/// the plant's route geometry, with the injected fault modes.
pub fn scripted_results(
    snapshot: Arc<Mutex<Snapshot>>,
    ctl: Arc<PerceptionCtl>,
) -> impl FnMut(&EgoState) -> Perceived + Send {
    move |ego: &EgoState| {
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
    }
}
