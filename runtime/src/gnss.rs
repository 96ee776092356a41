//! GNSS route targets: what the GNSS task publishes ([`GnssFix`]) and how
//! the control tick judges it ([`GnssGate`]).
//!
//! With `route.source = "gnss"` the target point of the network and the
//! controller is the planner's, not `NEAT_RouteTarget`'s. A missing fix, a
//! fix older than `route.max_fix_age_ms` or one farther than
//! `route.max_off_route_m` from the route is a fault on the route-target
//! bits (`route_timeout` for no or stale fix, `route_invalid` off route),
//! so it stops the vehicle the way a lost or corrupt route frame does; the
//! named cause is in `NEAT_GnssStatus` and the log.

use crate::faults::Faults;

/// A fix turned into a route target by the GNSS task (latest-value cell).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GnssFix {
    /// Fixes published so far (0: none yet).
    pub seq: u64,
    /// When the fix was taken, CLOCK_MONOTONIC ns (from its UTC time when
    /// the report has one, else when it was read).
    pub fix_ns: u64,
    /// gpsd mode: 0 unknown, 1 no fix, 2 2D, 3 3D.
    pub mode: u8,
    /// The fix has a position and a heading, and `target_m` is planned.
    pub usable: bool,
    /// Target point in the NEAT ego frame, m (x right, y forward negative).
    pub target_m: [f32; 2],
    /// Distance from the fix to the route ahead, m.
    pub off_route_m: f32,
}

/// Limits on fixes (from `[route]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssLimits {
    /// Oldest usable fix, ns.
    pub max_fix_age_ns: u64,
    /// Farthest usable distance from the route, m.
    pub max_off_route_m: f32,
}

/// Named GNSS faults (`GNS_*` flags of `NEAT_GnssStatus`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GnssFlags {
    /// No usable fix yet, or the last one has no position or heading.
    pub no_fix: bool,
    /// The fix is older than `route.max_fix_age_ms`.
    pub stale: bool,
    /// The fix is farther than `route.max_off_route_m` from the route.
    pub off_route: bool,
}

impl GnssFlags {
    /// The runtime fault bits these flags set.
    pub fn faults(self) -> Faults {
        let mut f = Faults::NONE;
        f.set_if(self.no_fix || self.stale, Faults::ROUTE_TIMEOUT);
        f.set_if(self.off_route, Faults::ROUTE_INVALID);
        f
    }
}

/// What the gate says about the latest fix at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GnssVerdict {
    /// Target point to use (the fix's; zero without a usable fix).
    pub target_m: [f32; 2],
    /// Named faults.
    pub flags: GnssFlags,
    /// gpsd mode of the fix.
    pub mode: u8,
    /// Age of the fix, ms (0 without one).
    pub fix_age_ms: u32,
    /// Distance to the route, m (0 without a usable fix).
    pub off_route_m: f32,
}

/// Per-tick judgement of GNSS fixes (allocation-free).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssGate {
    limits: GnssLimits,
    fix: GnssFix,
}

impl GnssGate {
    /// A gate with no fix yet.
    pub fn new(limits: GnssLimits) -> Self {
        Self {
            limits,
            fix: GnssFix::default(),
        }
    }

    /// Takes the latest fix from the GNSS task.
    pub fn set_fix(&mut self, fix: GnssFix) {
        self.fix = fix;
    }

    /// Judges the latest fix at `now_ns`.
    pub fn verdict(&self, now_ns: u64) -> GnssVerdict {
        let f = &self.fix;
        if f.seq == 0 || !f.usable || f.mode < 2 {
            return GnssVerdict {
                flags: GnssFlags {
                    no_fix: true,
                    ..Default::default()
                },
                mode: f.mode,
                ..Default::default()
            };
        }
        let age_ns = now_ns.saturating_sub(f.fix_ns);
        GnssVerdict {
            target_m: f.target_m,
            flags: GnssFlags {
                no_fix: false,
                stale: age_ns > self.limits.max_fix_age_ns,
                off_route: f.off_route_m.is_nan() || f.off_route_m > self.limits.max_off_route_m,
            },
            mode: f.mode,
            fix_age_ms: (age_ns / 1_000_000).min(u64::from(u32::MAX)) as u32,
            off_route_m: f.off_route_m,
        }
    }
}

/// GNSS route planning for a run ([`crate::realtime::run_with_gnss`]): the target point
/// comes from this planner on gpsd's fixes instead of `NEAT_RouteTarget`.
#[derive(Debug, Clone)]
pub struct GnssOptions {
    /// gpsd address, `host:port`.
    pub gpsd: String,
    /// The route.
    pub planner: neat_route::RoutePlanner,
    /// Fix age and off-route limits.
    pub limits: GnssLimits,
}

/// What the GNSS task saw during a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GnssStats {
    /// TPV reports read.
    pub tpv: u64,
    /// Fixes with a planned target.
    pub fixes: u64,
    /// Lines that were not valid reports, or over the length bound.
    pub bad_lines: u64,
    /// Failed connection attempts and lost connections.
    pub disconnects: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn gate() -> GnssGate {
        GnssGate::new(GnssLimits {
            max_fix_age_ns: 500 * MS,
            max_off_route_m: 10.0,
        })
    }

    fn fix(fix_ns: u64, off_route_m: f32) -> GnssFix {
        GnssFix {
            seq: 1,
            fix_ns,
            mode: 3,
            usable: true,
            target_m: [1.0, -9.0],
            off_route_m,
        }
    }

    #[test]
    fn no_fix_stale_and_off_route_are_route_faults() {
        let mut g = gate();
        let v = g.verdict(0);
        assert!(v.flags.no_fix);
        assert_eq!(v.flags.faults(), Faults::ROUTE_TIMEOUT);
        g.set_fix(fix(100 * MS, 2.0));
        let v = g.verdict(300 * MS);
        assert_eq!(v.flags, GnssFlags::default());
        assert_eq!((v.target_m, v.fix_age_ms), ([1.0, -9.0], 200));
        assert_eq!(v.flags.faults(), Faults::NONE);
        let v = g.verdict(601 * MS);
        assert!(v.flags.stale);
        assert_eq!(v.flags.faults(), Faults::ROUTE_TIMEOUT);
        g.set_fix(fix(600 * MS, 10.5));
        let v = g.verdict(601 * MS);
        assert!(v.flags.off_route && !v.flags.stale);
        assert_eq!(v.flags.faults(), Faults::ROUTE_INVALID);
        g.set_fix(fix(600 * MS, f32::NAN));
        assert!(g.verdict(601 * MS).flags.off_route);
        // A 2D fix is usable, mode 1 (no fix) is not.
        g.set_fix(GnssFix {
            mode: 1,
            ..fix(600 * MS, 1.0)
        });
        assert!(g.verdict(601 * MS).flags.no_fix);
    }
}
