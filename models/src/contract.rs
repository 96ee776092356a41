//! The ONNX input/output contract between exporter and runtime.
//!
//! Two graphs: the **encoder** (images, velocity -> features) runs once per
//! frame; the **field** (features, target point, queries -> occupancy, offsets,
//! attention) runs on any set of BEV queries, with the recurrent attention loop
//! unrolled `attention_iters` times. Only the final iteration's outputs are
//! exported. The query count is the symbolic dimension [`QUERY_DIM`].
//!
//! The encoder is also written **split** ([`SplitEncoderContract`]) so a
//! runtime can run the per-camera ResNet trunks on separate cores: a trunk
//! head (one camera: normalisation, stem, layer1, layer2), a trunk tail
//! (layer3, layer4, pool, that camera's tokens) and the fusion (token
//! concatenation, embeddings, GPT blocks, final LayerNorm). Head, tail and
//! fusion chained compute the same function as the encoder graph. Manifests of
//! older exports have no split entry; runtimes then use the encoder graph.

use crate::NeatConfig;
use serde::{Deserialize, Serialize};

/// Encoder graph file name inside a model directory.
pub const ENCODER_FILE: &str = "encoder.onnx";
/// Field graph file name inside a model directory.
pub const FIELD_FILE: &str = "field.onnx";
/// Split encoder: trunk head graph file (one camera up to `layer2`).
pub const ENCODER_HEAD_FILE: &str = "encoder_head.onnx";
/// Split encoder: trunk tail graph file (`layer3`, `layer4`, pool, tokens of one camera).
pub const ENCODER_TAIL_FILE: &str = "encoder_tail.onnx";
/// Split encoder: fusion graph file (all cameras' tokens + velocity -> features).
pub const ENCODER_FUSION_FILE: &str = "encoder_fusion.onnx";
/// Manifest file name inside a model directory.
pub const MANIFEST_FILE: &str = "manifest.json";

/// Encoder input: camera crops `[1, S, 3, crop, crop]`, RGB 0..255, order front, left, right.
pub const IMAGES: &str = "images";
/// Encoder input: ego speed `[1]`, m/s.
pub const VELOCITY: &str = "velocity";
/// Encoder output / field input: tokens `[1, S*anchors, n_embd]`.
pub const FEATURES: &str = "features";
/// Trunk head input: one camera crop `[1, 3, crop, crop]`, RGB 0..255.
pub const CAMERA: &str = "camera";
/// Trunk head output / tail input: `layer2` activations `[1, 128, crop/8, crop/8]`.
pub const TRUNK_MID: &str = "trunk_mid";
/// Trunk tail output: one camera's tokens `[1, anchors, n_embd]`, official token order.
pub const CAMERA_TOKENS: &str = "camera_tokens";
/// Channels of the trunk head output (ResNet-34 `layer2` width).
pub const TRUNK_MID_CHANNELS: usize = 128;
/// Spatial stride of the trunk head output relative to the crop.
pub const TRUNK_MID_STRIDE: usize = 8;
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

/// Name of the fusion graph's input for image slot `i` (slot order as the
/// encoder's `images`: time steps oldest first, cameras front, left, right).
pub fn camera_tokens_input(i: usize) -> String {
    format!("{CAMERA_TOKENS}_{i}")
}

/// The encoder split into per-camera trunk graphs and a fusion graph.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitEncoderContract {
    /// Trunk head ([`ENCODER_HEAD_FILE`]): [`CAMERA`] -> [`TRUNK_MID`]; run once per image slot.
    pub head: GraphContract,
    /// Trunk tail ([`ENCODER_TAIL_FILE`]): [`TRUNK_MID`] -> [`CAMERA_TOKENS`]; run once per image slot.
    pub tail: GraphContract,
    /// Fusion ([`ENCODER_FUSION_FILE`]): `camera_tokens_0..S`, [`VELOCITY`] -> [`FEATURES`].
    pub fusion: GraphContract,
}

/// The full exporter/runtime contract.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelContract {
    /// The encoder graph.
    pub encoder: GraphContract,
    /// The field graph.
    pub field: GraphContract,
    /// The split encoder graphs; `None` for exports that predate them (the
    /// runtime then runs [`ModelContract::encoder`] only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split_encoder: Option<SplitEncoderContract>,
}

impl ModelContract {
    /// The contract implied by a configuration.
    pub fn for_config(cfg: &NeatConfig) -> Self {
        use Dim::{Fixed as F, Symbol};
        let s = cfg.num_images();
        let tokens = cfg.num_tokens();
        let crop = cfg.crop_px as usize;
        let q = || Symbol(QUERY_DIM.to_string());
        let mid = crop / TRUNK_MID_STRIDE;
        let cam_tokens = || vec![F(1), F(cfg.anchors()), F(cfg.n_embd)];
        let mut fusion_inputs: Vec<TensorSpec> = (0..s)
            .map(|i| TensorSpec::f32(&camera_tokens_input(i), cam_tokens()))
            .collect();
        fusion_inputs.push(TensorSpec::f32(VELOCITY, vec![F(1)]));
        let split_encoder = SplitEncoderContract {
            head: GraphContract {
                inputs: vec![TensorSpec::f32(CAMERA, vec![F(1), F(3), F(crop), F(crop)])],
                outputs: vec![TensorSpec::f32(
                    TRUNK_MID,
                    vec![F(1), F(TRUNK_MID_CHANNELS), F(mid), F(mid)],
                )],
            },
            tail: GraphContract {
                inputs: vec![TensorSpec::f32(
                    TRUNK_MID,
                    vec![F(1), F(TRUNK_MID_CHANNELS), F(mid), F(mid)],
                )],
                outputs: vec![TensorSpec::f32(CAMERA_TOKENS, cam_tokens())],
            },
            fusion: GraphContract {
                inputs: fusion_inputs,
                outputs: vec![TensorSpec::f32(
                    FEATURES,
                    vec![F(1), F(tokens), F(cfg.n_embd)],
                )],
            },
        };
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
            split_encoder: Some(split_encoder),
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
        let split = c.split_encoder.as_ref().unwrap();
        assert_eq!(
            split.head.outputs[0].concrete_shape(0),
            vec![1, 128, 32, 32]
        );
        assert_eq!(split.tail.outputs[0].concrete_shape(0), vec![1, 64, 512]);
        assert_eq!(split.fusion.inputs.len(), 4);
        assert_eq!(split.fusion.inputs[2].name, "camera_tokens_2");
    }

    #[test]
    fn contract_without_split_encoder_still_loads() {
        let c = ModelContract::for_config(&NeatConfig::default());
        let mut v = serde_json::to_value(&c).unwrap();
        v.as_object_mut().unwrap().remove("split_encoder");
        let back: ModelContract = serde_json::from_value(v).unwrap();
        assert_eq!(back.split_encoder, None);
        assert_eq!(back.encoder, c.encoder);
    }
}
