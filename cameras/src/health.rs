//! Per-camera faults, their counts, and the recovery rule of the set: after
//! any fault, `ok_to_recover` good frame sets in a row before a set is used.
//! The status the CAN message reports is published through atomics
//! ([`SharedStatus`]), so the control task reads it without a lock.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

/// One camera's fault bits (one byte each in `NEAT_CameraStatus`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CamFaults(pub u8);

impl CamFaults {
    /// The device could not be opened at start (or not yet reopened).
    pub const MISSING: CamFaults = CamFaults(1 << 0);
    /// No frame for `cameras.timeout_ms`.
    pub const STALLED: CamFaults = CamFaults(1 << 1);
    /// This camera's exposure time lay farthest from the others beyond
    /// `cameras.max_skew_ms`.
    pub const SKEW: CamFaults = CamFaults(1 << 2);
    /// A frame no longer matched the negotiated format (or was undecodable).
    pub const FORMAT: CamFaults = CamFaults(1 << 3);
    /// The device went away while streaming.
    pub const GONE: CamFaults = CamFaults(1 << 4);
    /// The camera had a fault and the set has not yet recovered.
    pub const RECOVERING: CamFaults = CamFaults(1 << 5);
    /// Names of the bits, index = bit number.
    pub const NAMES: [&'static str; 6] =
        ["missing", "stalled", "skew", "format", "gone", "recovering"];

    /// True if every bit of `other` is set.
    pub const fn contains(self, other: CamFaults) -> bool {
        self.0 & other.0 == other.0
    }

    /// True if no bit is set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl std::ops::BitOr for CamFaults {
    type Output = CamFaults;
    fn bitor(self, rhs: CamFaults) -> CamFaults {
        CamFaults(self.0 | rhs.0)
    }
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
        f.0 |= kind.0 | CamFaults::RECOVERING.0;
        for bit in 0..FAULT_KINDS {
            if kind.0 & (1 << bit) != 0 {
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
            f.0 &= !kind.0;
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
        let v = f[0].0 as u32 | (f[1].0 as u32) << 8 | (f[2].0 as u32) << 16;
        self.faults.store(v, Ordering::Relaxed);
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
        let f = self.faults.load(Ordering::Relaxed);
        StatusSnapshot {
            faults: [
                CamFaults(f as u8),
                CamFaults((f >> 8) as u8),
                CamFaults((f >> 16) as u8),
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
        assert_eq!(
            h.faults()[1],
            CamFaults(CamFaults::STALLED.0 | CamFaults::RECOVERING.0)
        );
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
    fn shared_status_round_trips() {
        let s = SharedStatus::default();
        s.set_faults([CamFaults::MISSING, CamFaults(0), CamFaults::GONE]);
        s.set_skew_ns(12_345_678);
        s.add_dropped(3);
        s.add_set();
        let r = s.snapshot();
        assert_eq!(
            r.faults,
            [CamFaults::MISSING, CamFaults(0), CamFaults::GONE]
        );
        assert_eq!((r.skew_01ms, r.dropped, r.sets), (123, 3, 1));
        s.set_skew_ns(u64::MAX);
        assert_eq!(s.snapshot().skew_01ms, u16::MAX);
    }
}
