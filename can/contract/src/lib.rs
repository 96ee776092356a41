//! The NEAT CAN bus contract, without I/O.
//!
//! `can/neat.dbc` is the single source of truth; [`spec`] holds its message
//! and signal tables, generated from it (`neat-can`'s `tests/dbc_codegen.rs`
//! regenerates and compares them, `tests/dbc_contract.rs` checks them against
//! an independent parse of the DBC).
//!
//! | ID | message | sender | cycle | content |
//! |---|---|---|---|---|
//! | 0x0A0 | `NEAT_DriverHeartbeat` | VEHICLE | 20 ms | engage request, brake/steering/accelerator override |
//! | 0x0B0 | `NEAT_VehicleSpeed` | VEHICLE | 20 ms | speed m/s, yaw rate rad/s |
//! | 0x120 | `NEAT_Actuation` | NEAT | 50 ms | steer, throttle, brake, runtime state |
//! | 0x200 | `NEAT_RouteTarget` | VEHICLE | 100 ms | target point x, y m (NEAT ego frame) |
//! | 0x310 | `NEAT_RuntimeStatus` | NEAT | 100 ms | state, fault bits, deadline misses, log degraded, perception age/latency |
//! | 0x320 | `NEAT_CameraStatus` | NEAT | 100 ms | per-camera fault bits, frame-set skew, dropped buffers (V4L2 cameras only) |
//! | 0x330 | `NEAT_GnssStatus` | NEAT | 100 ms (only with `route.source = "gnss"`) | fix mode, fix age ms, distance to route m, no fix / stale / off route |
//!
//! Every message carries an E2E CRC (byte 0) and a 4-bit alive counter
//! (byte 1, low nibble): [`e2e`]. Encoding, decoding and E2E checks
//! ([`codec`], [`e2e`]) are allocation-free and never format, for the control
//! tick. [`limits`] holds the plausibility limits of the physical inputs
//! (the DBC ranges of speed, yaw rate and route target).
//!
//! The crate is `no_std` and uses no heap (CI builds it for
//! `thumbv7em-none-eabihf` without default features). The default feature
//! `std` adds the tooling paths: message and signal look-ups by name and the
//! error variants of transports and log files. The transports (SocketCAN,
//! the in-process virtual bus, candump logs) are in `neat-can`, which
//! re-exports this crate.
//!
//! ```
//! use neat_can_contract::codec::{decode, encode, VehicleSpeed};
//! let msg = VehicleSpeed { speed_mps: 4.2, yaw_rate_radps: 0.0 };
//! let frame = encode(&msg, 3).expect("in range");
//! let (back, counter) = decode::<VehicleSpeed>(&frame).expect("valid frame");
//! assert_eq!(counter, 3);
//! assert!((back.speed_mps - 4.2).abs() < 0.01);
//! // A flipped bit is caught by the E2E CRC.
//! let mut bad = frame;
//! bad.payload_mut()[2] ^= 1;
//! assert!(decode::<VehicleSpeed>(&bad).is_err());
//! ```

#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod camera_status;
pub mod codec;
pub mod crc;
pub mod e2e;
pub mod error;
pub mod frame;
// Written by `neat-can`'s `tests/dbc_codegen.rs`, not by rustfmt.
#[rustfmt::skip]
mod generated;
mod gnss_status;
pub mod limits;
pub mod spec;
mod table;

pub use camera_status::CameraStatus;
pub use codec::{
    decode, decode_any, encode, Actuation, AnyMessage, DriverHeartbeat, GnssStatus, Message,
    RouteTarget, RuntimeState, RuntimeStatus, SignalValues, VehicleSpeed,
};
pub use e2e::{
    CheckStatus, E2eConfig, E2eCounters, E2eReceiver, E2eSender, FaultCause, Health, Inbox,
};
pub use error::CanError;
pub use frame::{BusErrorFrame, CanFrame, CanId, IdFilter, RxEvent};
pub use limits::LimitError;
pub use spec::{MessageKind, MessageSpec, Node, SignalSpec, MESSAGES};
