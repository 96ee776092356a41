//! `NEAT_GnssStatus`: the GNSS route planner's health, next to
//! `NEAT_RuntimeStatus` (whose fault bits are full).

use crate::codec::{Field, Message};
use crate::spec::gnss_status::{DIST_TO_ROUTE, FIX_AGE, FIX_MODE, FIX_STALE, NO_FIX, OFF_ROUTE};
use crate::spec::{MessageSpec, GNSS_STATUS};
use crate::CanError;

/// `NEAT_GnssStatus`: last fix and its named faults, at 10 Hz.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GnssStatus {
    /// gpsd fix mode (0 unknown, 1 no fix, 2 2D, 3 3D); larger values are sent as 3.
    pub fix_mode: u8,
    /// Age of the last fix, ms (saturates at 65535).
    pub fix_age_ms: u32,
    /// Distance from the fix to the route, m (saturates at 655.35; NaN is sent as the maximum).
    pub dist_to_route_m: f32,
    /// No usable fix.
    pub no_fix: bool,
    /// The fix is older than its limit.
    pub fix_stale: bool,
    /// The fix is off the route.
    pub off_route: bool,
}

impl Message for GnssStatus {
    const SPEC: &'static MessageSpec = &GNSS_STATUS;
    /// Mode, age and distance saturate at their field maximum instead of failing.
    fn write_signals(&self, w: u64) -> Result<u64, CanError> {
        let dist = f64::from(self.dist_to_route_m);
        let dist = if dist.is_nan() {
            DIST_TO_ROUTE.max
        } else {
            dist.clamp(DIST_TO_ROUTE.min, DIST_TO_ROUTE.max)
        };
        let w = self.fix_mode.write(&FIX_MODE, w)?;
        let w = self.fix_age_ms.write(&FIX_AGE, w)?;
        let w = DIST_TO_ROUTE.put(w, dist)?;
        let w = self.no_fix.write(&NO_FIX, w)?;
        let w = self.fix_stale.write(&FIX_STALE, w)?;
        self.off_route.write(&OFF_ROUTE, w)
    }
    fn read_signals(w: u64) -> Result<Self, CanError> {
        Ok(Self {
            fix_mode: Field::read(&FIX_MODE, w)?,
            fix_age_ms: Field::read(&FIX_AGE, w)?,
            dist_to_route_m: Field::read(&DIST_TO_ROUTE, w)?,
            no_fix: Field::read(&NO_FIX, w)?,
            fix_stale: Field::read(&FIX_STALE, w)?,
            off_route: Field::read(&OFF_ROUTE, w)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{decode, decode_any, encode, AnyMessage};

    #[test]
    fn round_trip_and_saturation() {
        let m = GnssStatus {
            fix_mode: 3,
            fix_age_ms: 420,
            dist_to_route_m: 1.25,
            no_fix: false,
            fix_stale: true,
            off_route: false,
        };
        let f = encode(&m, 5).unwrap();
        assert_eq!(f.id().raw(), 0x330);
        let (d, c) = decode::<GnssStatus>(&f).unwrap();
        assert_eq!((d, c), (m, 5));
        let big = GnssStatus {
            fix_mode: 9,
            fix_age_ms: u32::MAX,
            dist_to_route_m: f32::NAN,
            no_fix: true,
            ..Default::default()
        };
        let (d, _) = decode::<GnssStatus>(&encode(&big, 0).unwrap()).unwrap();
        assert_eq!((d.fix_mode, d.fix_age_ms, d.no_fix), (3, 65535, true));
        assert!((d.dist_to_route_m - 655.35).abs() < 1e-3);
        let (any, _) = decode_any(&encode(&m, 1).unwrap()).unwrap();
        assert_eq!(any, AnyMessage::GnssStatus(m));
    }

    #[test]
    fn not_missing_before_its_first_frame_then_supervised() {
        use crate::e2e::{E2eConfig, E2eReceiver, Health};
        let mut r = E2eReceiver::new(&GNSS_STATUS, E2eConfig::default(), 0);
        // Sent only while GNSS is in use: a bus without it is no timeout.
        assert_eq!(r.poll(10_000_000).unwrap(), Health::Init);
        let f = encode(&GnssStatus::default(), 0).unwrap();
        r.receive::<GnssStatus>(&f, 10_000_000).unwrap();
        // Once seen, its silence is a timeout (3 x 100 ms).
        assert!(r.poll(10_200_000).is_ok());
        assert!(r.poll(10_400_000).is_err());
    }
}
