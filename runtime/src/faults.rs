//! Fault codes of the runtime: one bit each, so a whole set fits the status
//! frame and the telemetry record without allocation.

/// A set of active faults (bit set). `0` means healthy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Faults(pub u32);

impl Faults {
    /// No fault.
    pub const NONE: Faults = Faults(0);
    /// Vehicle speed frames missing for longer than their timeout.
    pub const SPEED_TIMEOUT: Faults = Faults(1 << 0);
    /// Vehicle speed frames fail E2E checks (CRC, counter) or range.
    pub const SPEED_INVALID: Faults = Faults(1 << 1);
    /// Route target frames missing for longer than their timeout.
    pub const ROUTE_TIMEOUT: Faults = Faults(1 << 2);
    /// Route target frames fail E2E checks or range.
    pub const ROUTE_INVALID: Faults = Faults(1 << 3);
    /// Driver/vehicle heartbeat missing for longer than its timeout.
    pub const HEARTBEAT_TIMEOUT: Faults = Faults(1 << 4);
    /// Heartbeat frames fail E2E checks.
    pub const HEARTBEAT_INVALID: Faults = Faults(1 << 5);
    /// No perception result younger than `max_perception_age`.
    pub const PERCEPTION_STALE: Faults = Faults(1 << 6);
    /// The model produced NaN or infinity.
    pub const PERCEPTION_NAN: Faults = Faults(1 << 7);
    /// Perception reported an error (frame source, inference).
    pub const PERCEPTION_ERROR: Faults = Faults(1 << 8);
    /// `k` consecutive control deadline overruns.
    pub const OVERRUN: Faults = Faults(1 << 9);
    /// The controller refused its input or produced a non-finite command.
    pub const CONTROL_ERROR: Faults = Faults(1 << 10);
    /// The CAN interface is down or reports severe error frames
    /// ([`neat_can::BusErrorFrame::is_severe`]).
    pub const BUS_ERROR: Faults = Faults(1 << 11);
    /// Shutdown requested (SIGINT/SIGTERM): safe stop, then exit.
    pub const SHUTDOWN: Faults = Faults(1 << 12);
    /// Transmit queue full: a command frame could not be sent.
    pub const TX_OVERFLOW: Faults = Faults(1 << 13);
    /// The model's waypoints are finite but farther from the ego than
    /// `control.max_waypoint_range_m`: outside anything it can see.
    pub const PERCEPTION_IMPLAUSIBLE: Faults = Faults(1 << 14);
    /// A runtime task died (panic or unexpected exit), or the perception
    /// task published nothing for `perception.watchdog_ms` while alive. The
    /// watchdog shares the bit: the status frame's 16 fault bits are full,
    /// and to the vehicle a perception thread that publishes nothing is a
    /// failed task; the log tells them apart (`task failed`, `how`).
    pub const TASK_FAILED: Faults = Faults(1 << 15);

    /// Names of the bits, index = bit number (for logs and reports).
    pub const NAMES: [&'static str; 16] = [
        "speed_timeout",
        "speed_invalid",
        "route_timeout",
        "route_invalid",
        "heartbeat_timeout",
        "heartbeat_invalid",
        "perception_stale",
        "perception_nan",
        "perception_error",
        "overrun",
        "control_error",
        "bus_error",
        "shutdown",
        "tx_overflow",
        "perception_implausible",
        "task_failed",
    ];

    /// True if no fault is set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// True if every bit of `other` is set in `self`.
    pub const fn contains(self, other: Faults) -> bool {
        self.0 & other.0 == other.0
    }

    /// Sets the bits of `other`.
    pub fn insert(&mut self, other: Faults) {
        self.0 |= other.0;
    }

    /// Sets the bits of `other` if `cond`.
    pub fn set_if(&mut self, cond: bool, other: Faults) {
        if cond {
            self.0 |= other.0;
        }
    }

    /// Iterates over the names of the set bits.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        (0..Self::NAMES.len())
            .filter(move |i| self.0 & (1 << i) != 0)
            .map(|i| Self::NAMES[i])
    }
}

impl std::ops::BitOr for Faults {
    type Output = Faults;
    fn bitor(self, rhs: Faults) -> Faults {
        Faults(self.0 | rhs.0)
    }
}

impl std::fmt::Display for Faults {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_empty() {
            return f.write_str("none");
        }
        let mut first = true;
        for n in self.names() {
            if !first {
                f.write_str("|")?;
            }
            f.write_str(n)?;
            first = false;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_display() {
        let f = Faults::SPEED_TIMEOUT | Faults::OVERRUN;
        assert!(f.contains(Faults::OVERRUN) && !f.contains(Faults::SHUTDOWN));
        assert_eq!(f.to_string(), "speed_timeout|overrun");
        assert_eq!(Faults::NONE.to_string(), "none");
        assert_eq!(Faults::TASK_FAILED.0, 1 << (Faults::NAMES.len() - 1));
        assert_eq!(Faults::TASK_FAILED.to_string(), "task_failed");
        // Every bit fits the status frame's 16 fault bits.
        assert!(Faults::NAMES.len() <= 16);
    }
}
