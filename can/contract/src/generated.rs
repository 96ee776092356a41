//! Message and signal tables of `can/neat.dbc`, generated from it by
//! `can/tests/dbc_codegen.rs`; do not edit by hand. That test fails
//! while this file differs from what the DBC gives, and
//! `NEAT_DBC_REGENERATE=1 cargo test --workspace --test dbc_codegen`
//! rewrites it.

use crate::spec::MessageSpec;
use crate::table::message;

/// A node of the DBC (`BU_`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Node {
    /// `NEAT`: The NEAT driving runtime: reads vehicle speed, route target and driver heartbeat, sends actuation and status.
    Neat,
    /// `VEHICLE`: Vehicle gateway (or the HIL plant model): executes actuation, reports speed, route target and driver inputs.
    Vehicle,
}

impl Node {
    /// The node's name in the DBC.
    pub const fn name(self) -> &'static str {
        match self {
            Node::Neat => "NEAT",
            Node::Vehicle => "VEHICLE",
        }
    }
}

/// One message of the contract: what the identifier dispatch matches on,
/// so that a message added to the DBC is a compile error until handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageKind {
    /// `NEAT_DriverHeartbeat` (0x0A0).
    DriverHeartbeat,
    /// `NEAT_VehicleSpeed` (0x0B0).
    VehicleSpeed,
    /// `NEAT_Actuation` (0x120).
    Actuation,
    /// `NEAT_RouteTarget` (0x200).
    RouteTarget,
    /// `NEAT_RuntimeStatus` (0x310).
    RuntimeStatus,
    /// `NEAT_CameraStatus` (0x320).
    CameraStatus,
    /// `NEAT_GnssStatus` (0x330).
    GnssStatus,
}

impl MessageKind {
    /// The message's row of the tables.
    pub const fn spec(self) -> &'static MessageSpec {
        match self {
            MessageKind::DriverHeartbeat => &DRIVER_HEARTBEAT,
            MessageKind::VehicleSpeed => &VEHICLE_SPEED,
            MessageKind::Actuation => &ACTUATION,
            MessageKind::RouteTarget => &ROUTE_TARGET,
            MessageKind::RuntimeStatus => &RUNTIME_STATUS,
            MessageKind::CameraStatus => &CAMERA_STATUS,
            MessageKind::GnssStatus => &GNSS_STATUS,
        }
    }
}

/// Every message of the contract, ordered by identifier.
pub const MESSAGES: [&MessageSpec; 7] = [&DRIVER_HEARTBEAT, &VEHICLE_SPEED, &ACTUATION, &ROUTE_TARGET, &RUNTIME_STATUS, &CAMERA_STATUS, &GNSS_STATUS];

message! {
    /// `NEAT_DriverHeartbeat` (0x0A0, VEHICLE -> NEAT): Driver/vehicle heartbeat. Cyclic 20 ms. Engagement is only allowed while EngageRequest is 1 and no override is active; any override or a timeout disengages the runtime.
    DRIVER_HEARTBEAT = "NEAT_DriverHeartbeat", id 0x0A0, dlc 8, from Vehicle, every 20 ms, Cyclic, data_id 0x4E41, DriverHeartbeat;
    /// The signals of `NEAT_DriverHeartbeat`.
    mod driver_heartbeat, e2e "DHB_CRC", "DHB_Counter";
    /// `DHB_EngageRequest`: 1 while the driver requests autonomous driving.
    ENGAGE_REQUEST = "DHB_EngageRequest", bits 16 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `DHB_BrakePedalOverride`: 1 while the driver presses the brake pedal.
    BRAKE_PEDAL_OVERRIDE = "DHB_BrakePedalOverride", bits 17 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `DHB_SteeringOverride`: 1 while the driver applies steering torque above the override threshold.
    STEERING_OVERRIDE = "DHB_SteeringOverride", bits 18 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `DHB_AcceleratorOverride`: 1 while the driver presses the accelerator pedal.
    ACCELERATOR_OVERRIDE = "DHB_AcceleratorOverride", bits 19 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
}

message! {
    /// `NEAT_VehicleSpeed` (0x0B0, VEHICLE -> NEAT): Vehicle speed and yaw rate. Cyclic 20 ms (50 Hz; 10 ms / 100 Hz is also accepted by the receiver).
    VEHICLE_SPEED = "NEAT_VehicleSpeed", id 0x0B0, dlc 8, from Vehicle, every 20 ms, Cyclic, data_id 0x4E42, VehicleSpeed;
    /// The signals of `NEAT_VehicleSpeed`.
    mod vehicle_speed, e2e "VSP_CRC", "VSP_Counter";
    /// `VSP_Speed`: Longitudinal speed over ground, m/s, forward positive.
    SPEED = "VSP_Speed", bits 16 + 16, signed false, scale 0.01, offset 0.0, range 0.0 ..= 100.0, unit "m/s", values {};
    /// `VSP_YawRate`: Yaw rate, rad/s, counter-clockwise (left turn) positive.
    YAW_RATE = "VSP_YawRate", bits 32 + 16, signed true, scale 0.0001, offset 0.0, range -3.0 ..= 3.0, unit "rad/s", values {};
}

message! {
    /// `NEAT_Actuation` (0x120, NEAT -> VEHICLE): Actuation command from the runtime. Cyclic every control tick, 50 ms (20 Hz).
    ACTUATION = "NEAT_Actuation", id 0x120, dlc 8, from Neat, every 50 ms, Cyclic, data_id 0x4E43, Actuation;
    /// The signals of `NEAT_Actuation`.
    mod actuation, e2e "ACT_CRC", "ACT_Counter";
    /// `ACT_RuntimeState`: Runtime state when the command was computed.
    RUNTIME_STATE = "ACT_RuntimeState", bits 12 + 4, signed false, scale 1.0, offset 0.0, range 0.0 ..= 4.0, unit "", values {0 => "Init", 1 => "Standby", 2 => "Engaged", 3 => "SafeStop", 4 => "Fault"};
    /// `ACT_Steer`: Normalised steering command, -1 full left .. +1 full right (NEAT/CARLA convention).
    STEER = "ACT_Steer", bits 16 + 16, signed true, scale 0.0001, offset 0.0, range -1.0 ..= 1.0, unit "", values {};
    /// `ACT_Throttle`: Normalised throttle command, 0 .. 1.
    THROTTLE = "ACT_Throttle", bits 32 + 16, signed false, scale 0.0001, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `ACT_Brake`: Normalised brake command, 0 .. 1.
    BRAKE = "ACT_Brake", bits 48 + 16, signed false, scale 0.0001, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
}

message! {
    /// `NEAT_RouteTarget` (0x200, VEHICLE -> NEAT): Route target point (next route waypoint) in the NEAT ego frame. Cyclic 100 ms.
    ROUTE_TARGET = "NEAT_RouteTarget", id 0x200, dlc 8, from Vehicle, every 100 ms, Cyclic, data_id 0x4E44, RouteTarget;
    /// The signals of `NEAT_RouteTarget`.
    mod route_target, e2e "RTG_CRC", "RTG_Counter";
    /// `RTG_TargetX`: Target point x in the NEAT ego frame, metres, positive to the right of the vehicle.
    TARGET_X = "RTG_TargetX", bits 16 + 16, signed true, scale 0.01, offset 0.0, range -300.0 ..= 300.0, unit "m", values {};
    /// `RTG_TargetY`: Target point y in the NEAT ego frame, metres, forward NEGATIVE (as the official NEAT agent feeds the network).
    TARGET_Y = "RTG_TargetY", bits 32 + 16, signed true, scale 0.01, offset 0.0, range -300.0 ..= 300.0, unit "m", values {};
}

message! {
    /// `NEAT_RuntimeStatus` (0x310, NEAT -> VEHICLE): Runtime status and health. Cyclic 100 ms (10 Hz).
    RUNTIME_STATUS = "NEAT_RuntimeStatus", id 0x310, dlc 8, from Neat, every 100 ms, Cyclic, data_id 0x4E45, RuntimeStatus;
    /// The signals of `NEAT_RuntimeStatus`.
    mod runtime_status, e2e "STS_CRC", "STS_Counter";
    /// `STS_RuntimeState`: Current runtime state.
    RUNTIME_STATE = "STS_RuntimeState", bits 12 + 4, signed false, scale 1.0, offset 0.0, range 0.0 ..= 4.0, unit "", values {0 => "Init", 1 => "Standby", 2 => "Engaged", 3 => "SafeStop", 4 => "Fault"};
    /// `STS_FaultBits`: Active runtime faults, one bit each (bit 0 speed_timeout, 1 speed_invalid, 2 route_timeout, 3 route_invalid, 4 heartbeat_timeout, 5 heartbeat_invalid, 6 perception_stale, 7 perception_nan, 8 perception_error, 9 overrun, 10 control_error, 11 bus_error, 12 shutdown, 13 tx_overflow, 14 perception_implausible, 15 task_failed).
    FAULT_BITS = "STS_FaultBits", bits 16 + 16, signed false, scale 1.0, offset 0.0, range 0.0 ..= 65535.0, unit "", values {};
    /// `STS_DeadlineMisses`: Control deadline misses since start, saturating at 2047.
    DEADLINE_MISSES = "STS_DeadlineMisses", bits 32 + 11, signed false, scale 1.0, offset 0.0, range 0.0 ..= 2047.0, unit "", values {};
    /// `STS_LogDegraded`: 1 once the flight recorder could not write a record this run (disk full, I/O error, file removed); the runtime keeps driving.
    LOG_DEGRADED = "STS_LogDegraded", bits 43 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `STS_PerceptionAge`: Age of the perception result used by the last control tick, ms, saturating at 1023.
    PERCEPTION_AGE = "STS_PerceptionAge", bits 44 + 10, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1023.0, unit "ms", values {};
    /// `STS_PerceptionLatency`: Latency (capture to result) of the last perception result, ms, saturating at 1023.
    PERCEPTION_LATENCY = "STS_PerceptionLatency", bits 54 + 10, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1023.0, unit "ms", values {};
}

message! {
    /// `NEAT_CameraStatus` (0x320, NEAT -> VEHICLE): V4L2 camera health, sent only while the runtime reads cameras (perception.source = v4l2). Cyclic 100 ms (10 Hz). A camera fault that stops the vehicle also sets perception_error (or perception_stale) in NEAT_RuntimeStatus.
    CAMERA_STATUS = "NEAT_CameraStatus", id 0x320, dlc 8, from Neat, every 100 ms, IfActive, data_id 0x4E50, CameraStatus;
    /// The signals of `NEAT_CameraStatus`.
    mod camera_status, e2e "CAM_CRC", "CAM_Counter";
    /// `CAM_FrontMissing`: 1 while the front camera: the device could not be opened (at start, or not yet reopened).
    FRONT_MISSING = "CAM_FrontMissing", bits 16 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_FrontStalled`: 1 while the front camera: no frame for cameras.timeout_ms.
    FRONT_STALLED = "CAM_FrontStalled", bits 17 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_FrontSkew`: 1 while the front camera: this camera's exposure time lay farthest out of a frame set wider than cameras.max_skew_ms.
    FRONT_SKEW = "CAM_FrontSkew", bits 18 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_FrontFormat`: 1 while the front camera: a frame no longer matched the negotiated format, or could not be decoded.
    FRONT_FORMAT = "CAM_FrontFormat", bits 19 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_FrontGone`: 1 while the front camera: the device went away while streaming.
    FRONT_GONE = "CAM_FrontGone", bits 20 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_FrontRecovering`: 1 while the front camera: the camera had a fault and the set has not yet delivered cameras.ok_to_recover good frame sets in a row.
    FRONT_RECOVERING = "CAM_FrontRecovering", bits 21 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_LeftMissing`: 1 while the left camera: the device could not be opened (at start, or not yet reopened).
    LEFT_MISSING = "CAM_LeftMissing", bits 24 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_LeftStalled`: 1 while the left camera: no frame for cameras.timeout_ms.
    LEFT_STALLED = "CAM_LeftStalled", bits 25 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_LeftSkew`: 1 while the left camera: this camera's exposure time lay farthest out of a frame set wider than cameras.max_skew_ms.
    LEFT_SKEW = "CAM_LeftSkew", bits 26 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_LeftFormat`: 1 while the left camera: a frame no longer matched the negotiated format, or could not be decoded.
    LEFT_FORMAT = "CAM_LeftFormat", bits 27 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_LeftGone`: 1 while the left camera: the device went away while streaming.
    LEFT_GONE = "CAM_LeftGone", bits 28 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_LeftRecovering`: 1 while the left camera: the camera had a fault and the set has not yet delivered cameras.ok_to_recover good frame sets in a row.
    LEFT_RECOVERING = "CAM_LeftRecovering", bits 29 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_RightMissing`: 1 while the right camera: the device could not be opened (at start, or not yet reopened).
    RIGHT_MISSING = "CAM_RightMissing", bits 32 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_RightStalled`: 1 while the right camera: no frame for cameras.timeout_ms.
    RIGHT_STALLED = "CAM_RightStalled", bits 33 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_RightSkew`: 1 while the right camera: this camera's exposure time lay farthest out of a frame set wider than cameras.max_skew_ms.
    RIGHT_SKEW = "CAM_RightSkew", bits 34 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_RightFormat`: 1 while the right camera: a frame no longer matched the negotiated format, or could not be decoded.
    RIGHT_FORMAT = "CAM_RightFormat", bits 35 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_RightGone`: 1 while the right camera: the device went away while streaming.
    RIGHT_GONE = "CAM_RightGone", bits 36 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_RightRecovering`: 1 while the right camera: the camera had a fault and the set has not yet delivered cameras.ok_to_recover good frame sets in a row.
    RIGHT_RECOVERING = "CAM_RightRecovering", bits 37 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `CAM_SkewMs`: Newest minus oldest exposure time (kernel CLOCK_MONOTONIC buffer timestamps) of the last frame set, ms, saturating at 6553.5.
    SKEW_MS = "CAM_SkewMs", bits 40 + 16, signed false, scale 0.1, offset 0.0, range 0.0 ..= 6553.5, unit "ms", values {};
    /// `CAM_DroppedFrames`: Stale queued buffers dropped unprocessed since start (all cameras), modulo 256.
    DROPPED_FRAMES = "CAM_DroppedFrames", bits 56 + 8, signed false, scale 1.0, offset 0.0, range 0.0 ..= 255.0, unit "", values {};
}

message! {
    /// `NEAT_GnssStatus` (0x330, NEAT -> VEHICLE): GNSS route planning status. Cyclic 100 ms (10 Hz), sent only while the runtime plans the route target from GNSS fixes (route.source = gnss). A missing or stale fix also sets route_timeout, a fix off the route route_invalid, in NEAT_RuntimeStatus.
    GNSS_STATUS = "NEAT_GnssStatus", id 0x330, dlc 8, from Neat, every 100 ms, IfActive, data_id 0x4E47, GnssStatus;
    /// The signals of `NEAT_GnssStatus`.
    mod gnss_status, e2e "GNS_CRC", "GNS_Counter";
    /// `GNS_FixMode`: gpsd fix mode of the last fix: 0 unknown, 1 no fix, 2 2D, 3 3D.
    FIX_MODE = "GNS_FixMode", bits 12 + 4, signed false, scale 1.0, offset 0.0, range 0.0 ..= 3.0, unit "", values {};
    /// `GNS_FixAge`: Age of the last fix (its UTC time to the control tick), ms, saturating at 65535; 0 without a fix.
    FIX_AGE = "GNS_FixAge", bits 16 + 16, signed false, scale 1.0, offset 0.0, range 0.0 ..= 65535.0, unit "ms", values {};
    /// `GNS_DistToRoute`: Distance from the last fix to the route ahead, metres, saturating at 655.35; 0 without a fix.
    DIST_TO_ROUTE = "GNS_DistToRoute", bits 32 + 16, signed false, scale 0.01, offset 0.0, range 0.0 ..= 655.35, unit "m", values {};
    /// `GNS_NoFix`: 1 while there is no usable fix (none yet, no position, no heading, or mode below 2D).
    NO_FIX = "GNS_NoFix", bits 48 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `GNS_FixStale`: 1 while the last fix is older than route.max_fix_age_ms.
    FIX_STALE = "GNS_FixStale", bits 49 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
    /// `GNS_OffRoute`: 1 while the last fix is farther than route.max_off_route_m from the route.
    OFF_ROUTE = "GNS_OffRoute", bits 50 + 1, signed false, scale 1.0, offset 0.0, range 0.0 ..= 1.0, unit "", values {};
}
