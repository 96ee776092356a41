//! Per-camera faults, their counts, and the recovery rule of the set: after
//! any fault, `ok_to_recover` good frame sets in a row before a set is used.
//! The status the CAN message reports is published through atomics
//! ([`SharedStatus`]), so the control task reads it without a lock.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

bitflags::bitflags! {
    /// One camera's fault bits (one byte each in `NEAT_CameraStatus`).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub struct CamFaults: u8 {
        /// The device could not be opened at start (or not yet reopened).
        const MISSING = 1 << 0;
        /// No frame for `cameras.timeout_ms`.
        const STALLED = 1 << 1;
        /// This camera's exposure time lay farthest from the others beyond
        /// `cameras.max_skew_ms`.
        const SKEW = 1 << 2;
        /// A frame no longer matched the negotiated format (or was undecodable).
        const FORMAT = 1 << 3;
        /// The device went away while streaming.
        const GONE = 1 << 4;
        /// The camera had a fault and the set has not yet recovered.
        const RECOVERING = 1 << 5;
    }
}

impl std::fmt::Display for CamFaults {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write_flag_names(self, f)
    }
}

/// Writes the names of the flags set in `flags`, lower case, joined by `|`
/// (`none` for the empty set; bits without a name are not shown): the text
/// of a fault set in logs, reports and test output, for the camera and the
/// runtime fault sets alike.
pub fn write_flag_names<F: bitflags::Flags>(
    flags: &F,
    f: &mut std::fmt::Formatter<'_>,
) -> std::fmt::Result {
    use std::fmt::Write;
    if flags.is_empty() {
        return f.write_str("none");
    }
    for (i, (name, _)) in flags.iter_names().enumerate() {
        if i > 0 {
            f.write_char('|')?;
        }
        for c in name.chars() {
            f.write_char(c.to_ascii_lowercase())?;
        }
    }
    Ok(())
}

/// Fault kinds with a counter per camera (bit order of [`CamFaults`]).
pub const FAULT_KINDS: usize = 5;

/// The faults and counts of the three cameras and the set's recovery.
#[derive(Debug, Clone, PartialEq)]
pub struct Health {
    ok_to_recover: u32,
    faults: [CamFaults; 3],
    counts: [[u64; FAULT_KINDS]; 3],
    good_sets: u32,
    recovering: bool,
}

impl Health {
    /// A healthy set that needs `ok_to_recover` good sets after a fault.
    pub fn new(ok_to_recover: u32) -> Self {
        Self {
            ok_to_recover: ok_to_recover.max(1),
            faults: [CamFaults::default(); 3],
            counts: [[0; FAULT_KINDS]; 3],
            good_sets: 0,
            recovering: false,
        }
    }

    /// Records a fault of `camera` (0 front, 1 left, 2 right): counted, its
    /// bit set, and the set starts recovering from zero good sets.
    pub fn fault(&mut self, camera: usize, kind: CamFaults) {
        let Some(f) = self.faults.get_mut(camera) else {
            return;
        };
        f.insert(kind | CamFaults::RECOVERING);
        for bit in 0..FAULT_KINDS {
            if kind.bits() & (1 << bit) != 0 {
                self.counts[camera][bit] += 1;
            }
        }
        self.good_sets = 0;
        self.recovering = true;
    }

    /// Clears a condition that has ended (a reopened device is no longer
    /// missing or gone); the camera stays `RECOVERING` until the set has
    /// recovered.
    pub fn clear(&mut self, camera: usize, kind: CamFaults) {
        if let Some(f) = self.faults.get_mut(camera) {
            f.remove(kind);
        }
    }

    /// Records a good frame set; true when the set may be used (healthy, or
    /// just reached `ok_to_recover` good sets in a row, which clears every bit).
    pub fn good_set(&mut self) -> bool {
        if !self.recovering {
            return true;
        }
        self.good_sets += 1;
        if self.good_sets >= self.ok_to_recover {
            self.recovering = false;
            self.good_sets = 0;
            self.faults = [CamFaults::default(); 3];
            return true;
        }
        false
    }

    /// Good sets since the last fault, and the number needed.
    pub fn recovery(&self) -> (u32, u32) {
        (self.good_sets, self.ok_to_recover)
    }

    /// True while the set is not yet usable after a fault.
    pub fn is_recovering(&self) -> bool {
        self.recovering
    }

    /// The fault bits of each camera.
    pub fn faults(&self) -> [CamFaults; 3] {
        self.faults
    }

    /// How often each fault kind happened, per camera (bit order of
    /// [`CamFaults`], without `RECOVERING`).
    pub fn counts(&self) -> &[[u64; FAULT_KINDS]; 3] {
        &self.counts
    }
}

/// What the camera source shares with the control task (CAN status) and
/// the `monitor` command: plain atomics, written by the perception thread.
#[derive(Debug, Default)]
pub struct SharedStatus {
    /// Fault bytes: front | left << 8 | right << 16.
    faults: AtomicU32,
    /// Every fault byte set since the last [`SharedStatus::take_report`]
    /// (same layout), so that a fault shorter than the status period is
    /// still reported once.
    since_report: AtomicU32,
    /// Skew of the last frame set, 0.1 ms units (saturating at `u16::MAX`).
    skew_01ms: AtomicU32,
    /// Stale buffers dropped, all cameras.
    dropped: AtomicU64,
    /// Frame sets delivered.
    sets: AtomicU64,
}

/// One reading of [`SharedStatus`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StatusSnapshot {
    /// Fault bits of front, left, right.
    pub faults: [CamFaults; 3],
    /// Skew of the last frame set, 0.1 ms.
    pub skew_01ms: u16,
    /// Stale buffers dropped, all cameras.
    pub dropped: u64,
    /// Frame sets delivered.
    pub sets: u64,
}

impl SharedStatus {
    /// Publishes the fault bits.
    pub fn set_faults(&self, f: [CamFaults; 3]) {
        let v = u32::from(f[0].bits()) | u32::from(f[1].bits()) << 8 | u32::from(f[2].bits()) << 16;
        self.faults.store(v, Ordering::Relaxed);
        self.since_report.fetch_or(v, Ordering::Relaxed);
    }

    /// Publishes the skew of the last set, ns.
    pub fn set_skew_ns(&self, skew_ns: u64) {
        let v = (skew_ns / 100_000).min(u16::MAX as u64) as u32;
        self.skew_01ms.store(v, Ordering::Relaxed);
    }

    /// Adds dropped stale buffers.
    pub fn add_dropped(&self, n: u64) {
        self.dropped.fetch_add(n, Ordering::Relaxed);
    }

    /// Counts a delivered set.
    pub fn add_set(&self) {
        self.sets.fetch_add(1, Ordering::Relaxed);
    }

    /// Reads everything (each field atomically; allocation-free).
    pub fn snapshot(&self) -> StatusSnapshot {
        self.snapshot_with(self.faults.load(Ordering::Relaxed))
    }

    /// What the status message reports: [`SharedStatus::snapshot`] with
    /// each camera's fault bits the union of its current bits and every bit
    /// set since the previous report (a camera that failed and recovered
    /// between two reports is reported once). Allocation-free.
    pub fn take_report(&self) -> StatusSnapshot {
        let seen = self.since_report.swap(0, Ordering::Relaxed);
        self.snapshot_with(seen | self.faults.load(Ordering::Relaxed))
    }

    fn snapshot_with(&self, f: u32) -> StatusSnapshot {
        StatusSnapshot {
            faults: [
                CamFaults::from_bits_retain(f as u8),
                CamFaults::from_bits_retain((f >> 8) as u8),
                CamFaults::from_bits_retain((f >> 16) as u8),
            ],
            skew_01ms: self.skew_01ms.load(Ordering::Relaxed) as u16,
            dropped: self.dropped.load(Ordering::Relaxed),
            sets: self.sets.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_needs_ok_to_recover_good_sets_in_a_row() {
        let mut h = Health::new(3);
        assert!(h.good_set());
        h.fault(1, CamFaults::STALLED);
        assert_eq!(h.faults()[1], CamFaults::STALLED | CamFaults::RECOVERING);
        assert!(!h.good_set() && !h.good_set());
        // A second fault starts the count over.
        h.fault(2, CamFaults::SKEW);
        assert_eq!(h.recovery(), (0, 3));
        assert!(!h.good_set() && !h.good_set());
        assert!(h.is_recovering());
        assert!(h.good_set());
        assert!(!h.is_recovering() && h.faults().iter().all(|f| f.is_empty()));
        assert_eq!(h.counts()[1][1], 1);
        assert_eq!(h.counts()[2][2], 1);
    }

    #[test]
    fn a_reopened_device_stays_recovering() {
        let mut h = Health::new(2);
        h.fault(0, CamFaults::GONE);
        h.clear(0, CamFaults::GONE);
        assert_eq!(h.faults()[0], CamFaults::RECOVERING);
        assert!(!h.good_set());
        assert!(h.good_set());
        h.fault(9, CamFaults::GONE);
        assert!(!h.is_recovering());
    }

    #[test]
    fn a_fault_between_two_reports_is_reported_once() {
        let s = SharedStatus::default();
        let none = [CamFaults::empty(); 3];
        let gone = [
            CamFaults::GONE | CamFaults::RECOVERING,
            CamFaults::empty(),
            CamFaults::empty(),
        ];
        s.set_faults(gone);
        s.set_faults(none);
        assert_eq!(s.snapshot().faults, none);
        assert_eq!(s.take_report().faults, gone);
        assert_eq!(s.take_report().faults, none);
        // A fault that lasts is reported while it lasts.
        s.set_faults(gone);
        assert_eq!(s.take_report().faults, gone);
        assert_eq!(s.take_report().faults, gone);
    }

    #[test]
    fn names_are_the_lower_case_bits() {
        assert_eq!(
            (CamFaults::GONE | CamFaults::RECOVERING).to_string(),
            "gone|recovering"
        );
        assert_eq!(CamFaults::empty().to_string(), "none");
        assert_eq!(CamFaults::all().iter().count(), FAULT_KINDS + 1);
    }

    #[test]
    fn shared_status_round_trips() {
        let s = SharedStatus::default();
        s.set_faults([CamFaults::MISSING, CamFaults::empty(), CamFaults::GONE]);
        s.set_skew_ns(12_345_678);
        s.add_dropped(3);
        s.add_set();
        let r = s.snapshot();
        assert_eq!(
            r.faults,
            [CamFaults::MISSING, CamFaults::empty(), CamFaults::GONE]
        );
        assert_eq!((r.skew_01ms, r.dropped, r.sets), (123, 3, 1));
        s.set_skew_ns(u64::MAX);
        assert_eq!(s.snapshot().skew_01ms, u16::MAX);
    }
}
