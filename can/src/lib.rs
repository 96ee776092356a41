//! The NEAT CAN bus: the contract and its transports.
//!
//! The contract (`can/neat.dbc` mirrored as constant tables, codec, E2E
//! protection, CRC, frame types, input limits) is the I/O-free, `no_std`
//! crate `neat-can-contract`, re-exported here module by module, so
//! `neat_can::spec`, `neat_can::codec`, `neat_can::e2e` and the rest name
//! the same items. Its constant tables are checked against the DBC by
//! `tests/dbc_contract.rs`; the message table is on the contract crate's
//! front page.
//!
//! This crate adds the transports: [`bus::VirtualBus`] (in-process),
//! [`socketcan_bus`] (Linux SocketCAN on tokio), and candump logs
//! ([`candump`]).
//!
//! ```
//! use neat_can::codec::{decode, encode, VehicleSpeed};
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

#![warn(missing_docs)]

pub mod bus;
pub mod candump;
pub mod socketcan_bus;

pub use neat_can_contract::{camera_status, codec, crc, e2e, error, frame, spec};

pub use bus::{CanRx, CanTx, VirtualBus, VirtualRx, VirtualTx};
pub use neat_can_contract::{
    decode, decode_any, encode, Actuation, AnyMessage, BusErrorFrame, CameraStatus, CanError,
    CanFrame, CanId, CheckStatus, DriverHeartbeat, E2eConfig, E2eCounters, E2eReceiver, E2eSender,
    FaultCause, GnssStatus, Health, IdFilter, Inbox, Message, MessageKind, MessageSpec, Node,
    RouteTarget, RuntimeState, RuntimeStatus, RxEvent, SignalSpec, SignalValues, VehicleSpeed,
    MESSAGES,
};
