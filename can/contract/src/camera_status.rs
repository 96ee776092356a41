//! `NEAT_CameraStatus` (0x320): the V4L2 cameras' health at 10 Hz, sent
//! only when the runtime reads cameras.

use crate::codec::Message;
use crate::spec::camera_status::{
    DROPPED_FRAMES, FRONT_FORMAT, FRONT_GONE, FRONT_MISSING, FRONT_RECOVERING, FRONT_SKEW,
    FRONT_STALLED, LEFT_FORMAT, LEFT_GONE, LEFT_MISSING, LEFT_RECOVERING, LEFT_SKEW, LEFT_STALLED,
    RIGHT_FORMAT, RIGHT_GONE, RIGHT_MISSING, RIGHT_RECOVERING, RIGHT_SKEW, RIGHT_STALLED, SKEW_MS,
};
use crate::spec::{MessageSpec, SignalSpec, CAMERA_STATUS};
use crate::CanError;

/// Fault bits of one camera on the wire (bit order of the signals).
pub const CAMERA_FAULT_BITS: usize = 6;

/// `NEAT_CameraStatus`: per-camera fault bits, the frame set's skew, drops.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CameraStatus {
    /// Fault bits of front, left and right (bit 0 missing, 1 stalled,
    /// 2 skew, 3 format, 4 gone, 5 recovering; higher bits are not sent).
    pub faults: [u8; 3],
    /// Exposure skew of the last frame set, 0.1 ms (saturates at 6553.5 ms).
    pub skew_01ms: u16,
    /// Stale buffers dropped since start, modulo 256.
    pub dropped_frames: u8,
}

/// The fault signals of front, left and right, in bit order.
const FAULT_SIGNALS: [[SignalSpec; CAMERA_FAULT_BITS]; 3] = [
    [
        FRONT_MISSING,
        FRONT_STALLED,
        FRONT_SKEW,
        FRONT_FORMAT,
        FRONT_GONE,
        FRONT_RECOVERING,
    ],
    [
        LEFT_MISSING,
        LEFT_STALLED,
        LEFT_SKEW,
        LEFT_FORMAT,
        LEFT_GONE,
        LEFT_RECOVERING,
    ],
    [
        RIGHT_MISSING,
        RIGHT_STALLED,
        RIGHT_SKEW,
        RIGHT_FORMAT,
        RIGHT_GONE,
        RIGHT_RECOVERING,
    ],
];

impl Message for CameraStatus {
    const SPEC: &'static MessageSpec = &CAMERA_STATUS;
    fn write_signals(&self, mut w: u64) -> Result<u64, CanError> {
        for (bits, signals) in self.faults.iter().zip(&FAULT_SIGNALS) {
            for (b, s) in signals.iter().enumerate() {
                w = s.put(w, f64::from((bits >> b) & 1))?;
            }
        }
        w = SKEW_MS.put(w, f64::from(self.skew_01ms) * 0.1)?;
        DROPPED_FRAMES.put(w, f64::from(self.dropped_frames))
    }
    fn read_signals(w: u64) -> Result<Self, CanError> {
        let mut faults = [0u8; 3];
        for (bits, signals) in faults.iter_mut().zip(&FAULT_SIGNALS) {
            for (b, s) in signals.iter().enumerate() {
                if s.decode(w)? != 0.0 {
                    *bits |= 1 << b;
                }
            }
        }
        Ok(Self {
            faults,
            skew_01ms: libm::round(SKEW_MS.decode(w)? * 10.0) as u16,
            dropped_frames: DROPPED_FRAMES.decode(w)? as u8,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, decode_any, encode, AnyMessage};

    #[test]
    fn round_trips_every_bit_and_the_skew() {
        for cam in 0..3 {
            for b in 0..CAMERA_FAULT_BITS {
                let mut m = CameraStatus::default();
                m.faults[cam] = 1 << b;
                let f = encode(&m, 3).unwrap();
                // Each camera's bits sit in its own byte (2, 3, 4).
                assert_eq!(f.data()[2 + cam], 1 << b, "camera {cam} bit {b}");
                assert_eq!(decode::<CameraStatus>(&f).unwrap().0, m);
            }
        }
        let m = CameraStatus {
            faults: [0x3F, 0x01, 0x20],
            skew_01ms: 65535,
            dropped_frames: 200,
        };
        let f = encode(&m, 15).unwrap();
        assert_eq!(u16::from_le_bytes([f.data()[5], f.data()[6]]), 65535);
        match decode_any(&f).unwrap() {
            (AnyMessage::CameraStatus(d), 15) => assert_eq!(d, m),
            other => panic!("{other:?}"),
        }
    }
}
