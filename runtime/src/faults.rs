//! Fault codes of the runtime: one bit each, so a whole set fits the status
//! frame and the telemetry record without allocation.
//!
//! [`Faults`] is a `bitflags` set over a public `u32` (the raw bits travel in
//! telemetry, logs and `STS_FaultBits`). A fault's name in logs, reports and
//! exports is its flag's name in lower case (`SPEED_TIMEOUT` ->
//! `speed_timeout`); [`Faults`]' `Display` joins the names with `|`.

/// A set of active faults (bit set). `0` means healthy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Faults(pub u32);

bitflags::bitflags! {
    impl Faults: u32 {
        /// Vehicle speed frames missing for longer than their timeout.
        const SPEED_TIMEOUT = 1 << 0;
        /// Vehicle speed frames fail E2E checks (CRC, counter) or range.
        const SPEED_INVALID = 1 << 1;
        /// Route target frames missing for longer than their timeout.
        const ROUTE_TIMEOUT = 1 << 2;
        /// Route target frames fail E2E checks or range.
        const ROUTE_INVALID = 1 << 3;
        /// Driver/vehicle heartbeat missing for longer than its timeout.
        const HEARTBEAT_TIMEOUT = 1 << 4;
        /// Heartbeat frames fail E2E checks.
        const HEARTBEAT_INVALID = 1 << 5;
        /// No perception result younger than `max_perception_age`.
        const PERCEPTION_STALE = 1 << 6;
        /// The model produced NaN or infinity.
        const PERCEPTION_NAN = 1 << 7;
        /// Perception reported an error (frame source, inference).
        const PERCEPTION_ERROR = 1 << 8;
        /// `k` consecutive control deadline overruns.
        const OVERRUN = 1 << 9;
        /// The controller refused its input or produced a non-finite command.
        const CONTROL_ERROR = 1 << 10;
        /// The CAN interface is down or reports severe error frames
        /// ([`neat_can::BusErrorFrame::is_severe`]).
        const BUS_ERROR = 1 << 11;
        /// Shutdown requested (SIGINT/SIGTERM): safe stop, then exit.
        const SHUTDOWN = 1 << 12;
        /// Transmit queue full: a command frame could not be sent.
        const TX_OVERFLOW = 1 << 13;
        /// The model's waypoints are finite but farther from the ego than
        /// `control.max_waypoint_range_m`: outside anything it can see.
        const PERCEPTION_IMPLAUSIBLE = 1 << 14;
        /// A runtime task died (panic or unexpected exit), or the perception
        /// task published nothing for `perception.watchdog_ms` while alive. The
        /// watchdog shares the bit: the status frame's 16 fault bits are full,
        /// and to the vehicle a perception thread that publishes nothing is a
        /// failed task; the log tells them apart (`task failed`, `how`).
        const TASK_FAILED = 1 << 15;
    }
}

impl Faults {
    /// No fault.
    pub const NONE: Faults = Faults(0);

    /// Sets the bits of `other` if `cond`.
    pub fn set_if(&mut self, cond: bool, other: Faults) {
        if cond {
            self.insert(other);
        }
    }
}

impl core::fmt::Display for Faults {
    /// The names of the set faults, lower case, joined by `|`; `none` for
    /// the empty set. Bits without a name are not shown.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        neat_cameras::health::write_flag_names(self, f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names of bits 0..=15 as logs, telemetry reports and exports have
    /// always spelled them (an external interface: tools parse them).
    const WIRE_NAMES: [&str; 16] = [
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

    #[test]
    fn names_and_display() {
        let f = Faults::SPEED_TIMEOUT | Faults::OVERRUN;
        assert!(f.contains(Faults::OVERRUN) && !f.contains(Faults::SHUTDOWN));
        assert_eq!(f.to_string(), "speed_timeout|overrun");
        assert_eq!(Faults::NONE.to_string(), "none");
        assert_eq!(Faults::default(), Faults::NONE);
        assert_eq!(Faults::TASK_FAILED.to_string(), "task_failed");
        // Every bit fits the status frame's 16 fault bits.
        assert_eq!(Faults::all().0, 0xFFFF);
        // Bits beyond the named ones are kept but not named.
        let unnamed = Faults(1 << 20 | Faults::SHUTDOWN.0);
        assert_eq!(unnamed.0, 1 << 20 | 1 << 12);
        assert_eq!(unnamed.to_string(), "shutdown");
    }

    #[test]
    fn every_bit_keeps_its_number_and_name() {
        for (bit, want) in WIRE_NAMES.iter().enumerate() {
            let f = Faults(1 << bit);
            assert_eq!(f.to_string(), *want, "bit {bit}");
        }
        let flags: Vec<(&str, u32)> = Faults::all().iter_names().map(|(n, f)| (n, f.0)).collect();
        assert_eq!(flags.len(), WIRE_NAMES.len());
        for (bit, (name, bits)) in flags.iter().enumerate() {
            assert_eq!(*bits, 1 << bit, "{name}");
        }
        let mut set = Faults::NONE;
        set.set_if(false, Faults::OVERRUN);
        assert!(set.is_empty());
        set.set_if(true, Faults::OVERRUN);
        set.insert(Faults::BUS_ERROR);
        assert_eq!(set.to_string(), "overrun|bus_error");
    }
}
