//! The ONNX input/output contract between exporter and runtime.
//!
//! Two graphs: the **encoder** (images, velocity -> features) runs once per
//! frame; the **field** (features, target point, queries -> occupancy, offsets,
//! attention) runs on any set of BEV queries, with the recurrent attention loop
//! unrolled `attention_iters` times. Only the final iteration's outputs are
//! exported. The query count is the symbolic dimension [`QUERY_DIM`].

use crate::NeatConfig;
use serde::{Deserialize, Serialize};

/// Encoder graph file name inside a model directory.
pub const ENCODER_FILE: &str = "encoder.onnx";
/// Field graph file name inside a model directory.
pub const FIELD_FILE: &str = "field.onnx";
/// Manifest file name inside a model directory.
pub const MANIFEST_FILE: &str = "manifest.json";

/// Encoder input: camera crops `[1, S, 3, crop, crop]`, RGB 0..255, order front, left, right.
pub const IMAGES: &str = "images";
/// Encoder input: ego speed `[1]`, m/s.
pub const VELOCITY: &str = "velocity";
/// Encoder output / field input: tokens `[1, S*anchors, n_embd]`.
pub const FEATURES: &str = "features";
/// Field input: route target `[1, 2]`, metres, ego frame (NEAT convention).
pub const TARGET_POINT: &str = "target_point";
/// Field input: queries `[1, Q, 3]` = (x_px, y_px, t).
pub const QUERIES: &str = "queries";
/// Field output: occupancy logits `[1, num_class, Q]`.
pub const OCCUPANCY: &str = "occupancy";
/// Field output: offsets `[1, 2, Q]`, BEV pixels.
pub const OFFSETS: &str = "offsets";
/// Field output: attention weights over tokens `[1, S*anchors, Q]`.
pub const ATTENTION: &str = "attention";
/// Name of the symbolic query dimension.
pub const QUERY_DIM: &str = "Q";

/// One tensor dimension: fixed or symbolic.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A symbolic size fixed by the runtime (e.g. `"Q"`).
    Symbol(String),
}

/// Name, shape and element type of one graph input or output.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorSpec {
    /// Tensor name in the ONNX graph.
    pub name: String,
    /// Shape, outermost first.
    pub shape: Vec<Dim>,
    /// Element type; always `"f32"` today.
    pub dtype: String,
}

impl TensorSpec {
    fn f32(name: &str, shape: Vec<Dim>) -> Self {
        Self {
            name: name.to_string(),
            shape,
            dtype: "f32".to_string(),
        }
    }

    /// The shape with the symbolic query dimension replaced by `q`.
    pub fn concrete_shape(&self, q: usize) -> Vec<usize> {
        self.shape
            .iter()
            .map(|d| match d {
                Dim::Fixed(n) => *n,
                Dim::Symbol(_) => q,
            })
            .collect()
    }
}

/// Inputs and outputs of one graph.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraphContract {
    /// Graph inputs in order.
    pub inputs: Vec<TensorSpec>,
    /// Graph outputs in order.
    pub outputs: Vec<TensorSpec>,
}

/// The full exporter/runtime contract.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelContract {
    /// The encoder graph.
    pub encoder: GraphContract,
    /// The field graph.
    pub field: GraphContract,
}

impl ModelContract {
    /// The contract implied by a configuration.
    pub fn for_config(cfg: &NeatConfig) -> Self {
        use Dim::{Fixed as F, Symbol};
        let s = cfg.num_images();
        let tokens = cfg.num_tokens();
        let crop = cfg.crop_px as usize;
        let q = || Symbol(QUERY_DIM.to_string());
        Self {
            encoder: GraphContract {
                inputs: vec![
                    TensorSpec::f32(IMAGES, vec![F(1), F(s), F(3), F(crop), F(crop)]),
                    TensorSpec::f32(VELOCITY, vec![F(1)]),
                ],
                outputs: vec![TensorSpec::f32(
                    FEATURES,
                    vec![F(1), F(tokens), F(cfg.n_embd)],
                )],
            },
            field: GraphContract {
                inputs: vec![
                    TensorSpec::f32(FEATURES, vec![F(1), F(tokens), F(cfg.n_embd)]),
                    TensorSpec::f32(TARGET_POINT, vec![F(1), F(2)]),
                    TensorSpec::f32(QUERIES, vec![F(1), q(), F(3)]),
                ],
                outputs: vec![
                    TensorSpec::f32(OCCUPANCY, vec![F(1), F(cfg.num_class), q()]),
                    TensorSpec::f32(OFFSETS, vec![F(1), F(2), q()]),
                    TensorSpec::f32(ATTENTION, vec![F(1), F(tokens), q()]),
                ],
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_contract_shapes() {
        let c = ModelContract::for_config(&NeatConfig::default());
        assert_eq!(
            c.encoder.inputs[0].concrete_shape(0),
            vec![1, 3, 3, 256, 256]
        );
        assert_eq!(c.field.outputs[2].concrete_shape(517), vec![1, 192, 517]);
        let json = serde_json::to_string(&c).unwrap();
        let back: ModelContract = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
    }
}
