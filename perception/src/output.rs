//! What one frame of perception produces: decoded waypoints and red light,
//! stage timings, the raw network outputs and field maps for visualisation.

use neat_models::decode::MAX_TOT_LEN;
use neat_models::Waypoints;
use std::time::Duration;

/// Wall time of each stage of the last frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimings {
    /// Centre crop into the encoder input.
    pub preprocess: Duration,
    /// Encoder graph.
    pub encoder: Duration,
    /// All field calls of the frame (plan passes and light grid).
    pub field: Duration,
    /// Offsets, waypoints, red-light count, raw-output copies.
    pub decode: Duration,
}

impl StageTimings {
    /// Sum of all stages.
    pub fn total(&self) -> Duration {
        self.preprocess + self.encoder + self.field + self.decode
    }
}

/// Decoded result of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PerceptionOutput {
    /// Future waypoints `[x, y]`, metres, official `plan` convention (forward negative y).
    pub waypoints_m: Waypoints,
    /// Plan-grid mean for every time step `0..seq_len+pred_len`, metres.
    pub plan_means_m: heapless::Vec<[f32; 2], MAX_TOT_LEN>,
    /// Light-grid queries classified red (0 when `red_light_mult >= 1`, as official).
    pub red_light_count: usize,
    /// `red_light_count > 0`, the flag the control law uses.
    pub red_light: bool,
    /// Stage timings.
    pub timings: StageTimings,
}

/// Raw network outputs of the last frame, in the contract layouts (class or
/// axis major): the final plan pass and the light grid.
#[derive(Debug, Clone, PartialEq)]
pub struct RawOutputs {
    /// Plan-grid occupancy logits `[K][Q_plan]` of the final plan pass.
    pub plan_occupancy: Vec<f32>,
    /// Plan-grid offsets `[2][Q_plan]`, BEV pixels, of the final plan pass.
    pub plan_offsets: Vec<f32>,
    /// Light-grid occupancy logits `[K][Q_light]`.
    pub light_occupancy: Vec<f32>,
    /// Number of plan queries.
    pub q_plan: usize,
    /// Number of light queries.
    pub q_light: usize,
}

/// Outputs of the field for an arbitrary query list (visualisation).
#[derive(Debug, Clone, PartialEq)]
pub struct FieldMaps {
    /// Occupancy logits `[K][N]`.
    pub occupancy: Vec<f32>,
    /// Offsets `[2][N]`, BEV pixels.
    pub offsets: Vec<f32>,
    /// Attention `[tokens][N]` (only when asked for).
    pub attention: Option<Vec<f32>>,
}
