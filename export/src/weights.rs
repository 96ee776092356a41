//! The NEAT parameter set, keyed by the official PyTorch state_dict names.
//!
//! The encoder keys are those of the official `Encoder` module (torchvision
//! ResNet-34 under `img_emb.features.`, `pos_emb`, `vel_emb`, `blocks.N`,
//! `ln_f`), the decoder keys those of the official `Decoder` (`fc_p`,
//! `blocks_att.N`, `bn_att`, `fc_att`, `blocks.N`, `bn`, `fc_occ`, `fc_off`).
//! The expected key list and shapes follow from a [`NeatConfig`]
//! ([`encoder_specs`], [`decoder_specs`]); every source is checked against it.
//!
//! Sources: the official `best_encoder.pth` / `best_decoder.pth` (torch.save
//! zip/pickle), one safetensors file with `encoder.`/`decoder.` prefixed keys
//! (both read by [`crate::readers`], sizes checked before reading), or a
//! seeded deterministic init.

pub use crate::readers::{read_checkpoint_tensors, validate_tensors, MAX_WEIGHTS_FILE_BYTES};
use crate::readers::{read_pth, read_safetensors, validate};
use crate::ExportError;
use neat_models::NeatConfig;
use rand_core::{RngCore, SeedableRng};
use std::collections::BTreeMap;
use std::path::Path;

/// Key prefix of encoder tensors in a combined safetensors file.
pub const ENCODER_PREFIX: &str = "encoder.";
/// Key prefix of decoder tensors in a combined safetensors file.
pub const DECODER_PREFIX: &str = "decoder.";

/// One float32 parameter tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightTensor {
    /// Shape, outermost first (PyTorch order).
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

impl WeightTensor {
    /// Element count implied by the shape.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// How the seeded init draws one tensor: uniform in `[lo, hi)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UniformInit {
    /// Lower bound.
    pub lo: f32,
    /// Upper bound.
    pub hi: f32,
}

/// One expected parameter: official key, shape and seeded-init distribution.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    /// Official state_dict key (without `encoder.`/`decoder.` prefix).
    pub key: String,
    /// Expected shape.
    pub shape: Vec<usize>,
    /// Distribution of the seeded init.
    pub init: UniformInit,
}

fn sym(b: f32) -> UniformInit {
    UniformInit { lo: -b, hi: b }
}

fn range(lo: f32, hi: f32) -> UniformInit {
    UniformInit { lo, hi }
}

/// Kaiming-uniform bound for a ReLU layer (`sqrt(6 / fan_in)`), times `gain`.
/// Only `sqrt` (correctly rounded in IEEE 754) is used, so bounds are
/// bit-identical on every machine.
fn kaiming(fan_in: usize, gain: f32) -> UniformInit {
    sym((6.0f32 / fan_in as f32).sqrt() * gain)
}

/// Bound giving unit output variance for unit-variance inputs (`sqrt(3 / fan_in)`), times `gain`.
fn lecun(fan_in: usize, gain: f32) -> UniformInit {
    sym((3.0f32 / fan_in as f32).sqrt() * gain)
}

struct Specs(Vec<ParamSpec>);

impl Specs {
    fn add(&mut self, key: impl Into<String>, shape: &[usize], init: UniformInit) {
        self.0.push(ParamSpec {
            key: key.into(),
            shape: shape.to_vec(),
            init,
        });
    }

    /// Eval-mode BatchNorm with affine parameters (torchvision naming).
    fn bn(&mut self, prefix: &str, c: usize, weight: UniformInit) {
        self.add(format!("{prefix}.weight"), &[c], weight);
        self.add(format!("{prefix}.bias"), &[c], sym(0.05));
        self.add(format!("{prefix}.running_mean"), &[c], sym(0.1));
        self.add(format!("{prefix}.running_var"), &[c], around_one(0.5));
    }

    /// Conditional batch norm of the decoder (`CBatchNorm1d`).
    fn cbn(&mut self, prefix: &str, c_dim: usize, f_dim: usize) {
        // gamma = W c + b with |W c| ~ 0.3 for O(1) tokens: gamma stays near 1.
        let w = lecun(c_dim, 0.3);
        self.add(format!("{prefix}.conv_gamma.weight"), &[f_dim, c_dim, 1], w);
        self.add(
            format!("{prefix}.conv_gamma.bias"),
            &[f_dim],
            around_one(0.1),
        );
        self.add(format!("{prefix}.conv_beta.weight"), &[f_dim, c_dim, 1], w);
        self.add(format!("{prefix}.conv_beta.bias"), &[f_dim], sym(0.1));
        self.add(format!("{prefix}.bn.running_mean"), &[f_dim], sym(0.1));
        self.add(
            format!("{prefix}.bn.running_var"),
            &[f_dim],
            around_one(0.5),
        );
    }
}

/// `1 + U(a)`.
fn around_one(a: f32) -> UniformInit {
    range(1.0 - a, 1.0 + a)
}

/// Block counts of the ResNet-34 stages `layer1..layer4`.
pub const RESNET34_BLOCKS: [usize; 4] = [3, 4, 6, 3];
/// Channel widths of the ResNet-34 stages `layer1..layer4`.
pub const RESNET34_WIDTHS: [usize; 4] = [64, 128, 256, 512];

// The seeded distributions below were agreed with the PyTorch reference
// (notes of 2026-12-13): every layer non-degenerate, activations O(1..30) so
// float32 stays within ~1e-5 of float64 and the golden test is meaningful.

/// The expected encoder parameters for `cfg`, in a fixed canonical order.
pub fn encoder_specs(cfg: &NeatConfig) -> Vec<ParamSpec> {
    let mut s = Specs(Vec::new());
    let f = "img_emb.features";
    // The stem sees ImageNet-normalised raw 0..255 values (|x| up to ~1100).
    s.add(
        format!("{f}.conv1.weight"),
        &[64, 3, 7, 7],
        sym(3.0f32.sqrt() / (147.0f32.sqrt() * 400.0)),
    );
    s.bn(&format!("{f}.bn1"), 64, around_one(0.1));
    let mut c_in = 64;
    for (stage, (&blocks, &width)) in RESNET34_BLOCKS.iter().zip(&RESNET34_WIDTHS).enumerate() {
        for b in 0..blocks {
            let p = format!("{f}.layer{}.{b}", stage + 1);
            let cin = if b == 0 { c_in } else { width };
            s.add(
                format!("{p}.conv1.weight"),
                &[width, cin, 3, 3],
                kaiming(cin * 9, 1.0),
            );
            s.bn(&format!("{p}.bn1"), width, around_one(0.1));
            s.add(
                format!("{p}.conv2.weight"),
                &[width, width, 3, 3],
                kaiming(width * 9, 1.0),
            );
            // The residual branch is damped so the stream grows slowly over 16 blocks.
            s.bn(&format!("{p}.bn2"), width, range(0.2, 0.4));
            if b == 0 && stage > 0 {
                s.add(
                    format!("{p}.downsample.0.weight"),
                    &[width, cin, 1, 1],
                    kaiming(cin, 1.0),
                );
                s.bn(&format!("{p}.downsample.1"), width, around_one(0.1));
            }
        }
        c_in = width;
    }
    let e = cfg.n_embd;
    let h = cfg.block_exp * e;
    s.add("pos_emb", &[1, cfg.num_tokens(), e], sym(0.1));
    s.add("vel_emb.weight", &[e, 1], sym(0.1));
    s.add("vel_emb.bias", &[e], sym(0.1));
    for l in 0..cfg.n_layer {
        let p = format!("blocks.{l}");
        s.add(format!("{p}.ln1.weight"), &[e], around_one(0.1));
        s.add(format!("{p}.ln1.bias"), &[e], sym(0.1));
        s.add(format!("{p}.ln2.weight"), &[e], around_one(0.1));
        s.add(format!("{p}.ln2.bias"), &[e], sym(0.1));
        for m in ["key", "query", "value", "proj"] {
            s.add(format!("{p}.attn.{m}.weight"), &[e, e], lecun(e, 1.0));
            s.add(format!("{p}.attn.{m}.bias"), &[e], sym(0.1));
        }
        s.add(format!("{p}.mlp.0.weight"), &[h, e], lecun(e, 1.0));
        s.add(format!("{p}.mlp.0.bias"), &[h], sym(0.1));
        s.add(format!("{p}.mlp.2.weight"), &[e, h], lecun(h, 1.0));
        s.add(format!("{p}.mlp.2.bias"), &[e], sym(0.1));
    }
    s.add("ln_f.weight", &[e], around_one(0.1));
    s.add("ln_f.bias", &[e], sym(0.1));
    s.0
}

/// The expected decoder parameters for `cfg`, in a fixed canonical order.
pub fn decoder_specs(cfg: &NeatConfig) -> Vec<ParamSpec> {
    let mut s = Specs(Vec::new());
    let c = cfg.n_embd;
    let hd = cfg.onet_hidden_size;
    // Query coordinates are BEV pixels (|x| up to ~200): keep the points O(1..10).
    s.add("fc_p.weight", &[hd, 5, 1], sym(2.0 / 128.0));
    s.add("fc_p.bias", &[hd], sym(0.1));
    let head = lecun(hd, 3.0);
    for branch in ["blocks_att", "blocks"] {
        for n in 0..cfg.onet_blocks {
            let p = format!("{branch}.{n}");
            s.cbn(&format!("{p}.bn_0"), c, hd);
            s.cbn(&format!("{p}.bn_1"), c, hd);
            s.add(format!("{p}.fc_0.weight"), &[hd, hd, 1], lecun(hd, 1.0));
            s.add(format!("{p}.fc_1.weight"), &[hd, hd, 1], lecun(hd, 0.5));
        }
        if branch == "blocks_att" {
            s.cbn("bn_att", c, hd);
            s.add("fc_att.weight", &[cfg.num_tokens(), hd, 1], head);
            s.add("fc_att.bias", &[cfg.num_tokens()], sym(0.5));
        }
    }
    s.cbn("bn", c, hd);
    s.add("fc_occ.weight", &[cfg.num_class, hd, 1], head);
    s.add("fc_occ.bias", &[cfg.num_class], sym(0.5));
    s.add("fc_off.weight", &[2, hd, 1], head);
    s.add("fc_off.bias", &[2], sym(1.0));
    s.0
}

/// Keys present in official checkpoints that the network does not use.
pub fn is_ignored_key(key: &str) -> bool {
    key.ends_with("num_batches_tracked") || key.starts_with("img_emb.features.fc.")
}

/// The complete NEAT parameter set: encoder and decoder tensors by official key.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightSet {
    /// Encoder parameters (official `Encoder.state_dict()` keys).
    pub encoder: BTreeMap<String, WeightTensor>,
    /// Decoder parameters (official `Decoder.state_dict()` keys).
    pub decoder: BTreeMap<String, WeightTensor>,
}

/// `key` of one half of a weight set (`prefix` names the half in the error).
fn tensor_of<'a>(
    half: &'a BTreeMap<String, WeightTensor>,
    prefix: &str,
    key: &str,
) -> Result<&'a WeightTensor, ExportError> {
    half.get(key).ok_or_else(|| ExportError::MissingKey {
        source_file: "weight set".into(),
        key: format!("{prefix}{key}"),
        expected: vec![],
    })
}

/// `n` uniform draws in `[lo, hi)` from `rng`: `lo + (hi - lo) * u` with
/// `u = (r >> 8) * 2^-24` in f32 (exactly rounded operations only, so the
/// values are the same on every machine).
fn uniform_draws(rng: &mut rand_chacha::ChaCha8Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u = (rng.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0);
            lo + (hi - lo) * u
        })
        .collect()
}

/// `n` deterministic values in `[-1, 1)` from `seed`, drawn as
/// [`WeightSet::seeded`] draws its tensors: test and benchmark inputs.
pub fn seeded_values(seed: u64, n: usize) -> Vec<f32> {
    uniform_draws(
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        n,
        -1.0,
        1.0,
    )
}

impl WeightSet {
    /// Reads the official `best_encoder.pth` and `best_decoder.pth` and checks
    /// them against `cfg`: every tensor's shape is checked against the key's
    /// expected shape, and its storage against the file size, before it is read.
    pub fn from_checkpoints(
        encoder: &Path,
        decoder: &Path,
        cfg: &NeatConfig,
    ) -> Result<Self, ExportError> {
        cfg.validate()?;
        let enc_specs = encoder_specs(cfg);
        let dec_specs = decoder_specs(cfg);
        let enc = read_pth(encoder, Some(&enc_specs))?;
        let enc = validate(&encoder.display().to_string(), &enc_specs, enc)?;
        let dec = read_pth(decoder, Some(&dec_specs))?;
        let dec = validate(&decoder.display().to_string(), &dec_specs, dec)?;
        Ok(Self {
            encoder: enc,
            decoder: dec,
        })
    }

    /// Reads one safetensors file with `encoder.<key>` / `decoder.<key>` names
    /// (at most [`MAX_WEIGHTS_FILE_BYTES`]); shapes are checked against the
    /// keys' expected shapes before any tensor is converted.
    pub fn from_safetensors(path: &Path, cfg: &NeatConfig) -> Result<Self, ExportError> {
        cfg.validate()?;
        let (encoder, decoder) = read_safetensors(path, &encoder_specs(cfg), &decoder_specs(cfg))?;
        Ok(Self { encoder, decoder })
    }

    /// Deterministic weights from `seed`: ChaCha8 stream, uniform draws
    /// `lo + (hi - lo) * u` with `u = (r >> 8) * 2^-24` in f32, tensors drawn in
    /// canonical spec order, encoder first. Only exactly rounded IEEE operations
    /// are used, so the result is bit-identical on every machine.
    pub fn seeded(seed: u64, cfg: &NeatConfig) -> Result<Self, ExportError> {
        cfg.validate()?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut draw = |specs: Vec<ParamSpec>| {
            let mut out = BTreeMap::new();
            for spec in specs {
                let n: usize = spec.shape.iter().product();
                let UniformInit { lo, hi } = spec.init;
                let data = uniform_draws(&mut rng, n, lo, hi);
                out.insert(
                    spec.key,
                    WeightTensor {
                        shape: spec.shape,
                        data,
                    },
                );
            }
            out
        };
        let encoder = draw(encoder_specs(cfg));
        let decoder = draw(decoder_specs(cfg));
        Ok(Self { encoder, decoder })
    }

    /// Encoder tensor by official key. The set is validated at construction,
    /// so a missing key here is a bug in the graph builder: it is reported as
    /// [`ExportError::MissingKey`] rather than a panic.
    pub fn enc(&self, key: &str) -> Result<&WeightTensor, ExportError> {
        tensor_of(&self.encoder, ENCODER_PREFIX, key)
    }

    /// Decoder tensor by official key (see [`WeightSet::enc`]).
    pub fn dec(&self, key: &str) -> Result<&WeightTensor, ExportError> {
        tensor_of(&self.decoder, DECODER_PREFIX, key)
    }

    /// Serialises the set as safetensors bytes (`encoder.<key>`, `decoder.<key>`, F32).
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>, ExportError> {
        let mut views = Vec::new();
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .encoder
            .iter()
            .map(|(k, t)| (format!("{ENCODER_PREFIX}{k}"), t))
            .chain(
                self.decoder
                    .iter()
                    .map(|(k, t)| (format!("{DECODER_PREFIX}{k}"), t)),
            )
            .map(|(k, t)| {
                let b = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
                (k, t.shape.clone(), b)
            })
            .collect();
        for (k, shape, b) in &bytes {
            let view =
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                    .map_err(|e| ExportError::Unreadable {
                        path: k.clone(),
                        message: e.to_string(),
                    })?;
            views.push((k.clone(), view));
        }
        safetensors::serialize(views, &None).map_err(|e| ExportError::Unreadable {
            path: "safetensors".into(),
            message: e.to_string(),
        })
    }

    /// Writes the set atomically as one safetensors file (the format
    /// [`WeightSet::from_safetensors`] reads and the PyTorch reference loads).
    pub fn save_safetensors(&self, path: &Path) -> Result<(), ExportError> {
        let bytes = self.to_safetensors_bytes()?;
        neat_models::manifest::write_atomic(path, &bytes)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_keys_and_shapes_follow_the_official_modules() {
        let cfg = NeatConfig::default();
        let enc = encoder_specs(&cfg);
        let dec = decoder_specs(&cfg);
        let find = |specs: &[ParamSpec], k: &str| {
            specs
                .iter()
                .find(|s| s.key == k)
                .map(|s| s.shape.clone())
                .unwrap_or_else(|| panic!("{k} missing"))
        };
        assert_eq!(find(&enc, "img_emb.features.conv1.weight"), [64, 3, 7, 7]);
        assert_eq!(
            find(&enc, "img_emb.features.layer2.0.downsample.1.running_var"),
            [128]
        );
        assert_eq!(find(&enc, "pos_emb"), [1, 192, 512]);
        assert_eq!(find(&enc, "vel_emb.weight"), [512, 1]);
        assert_eq!(find(&enc, "blocks.0.attn.key.weight"), [512, 512]);
        assert_eq!(find(&enc, "blocks.1.mlp.0.weight"), [2048, 512]);
        assert_eq!(find(&enc, "ln_f.bias"), [512]);
        assert!(!enc.iter().any(|s| s.key.contains("layer1.0.downsample")));
        assert_eq!(find(&dec, "fc_p.weight"), [128, 5, 1]);
        assert_eq!(
            find(&dec, "blocks_att.0.bn_0.conv_gamma.weight"),
            [128, 512, 1]
        );
        assert_eq!(find(&dec, "blocks_att.0.bn_0.bn.running_mean"), [128]);
        assert_eq!(find(&dec, "bn_att.conv_beta.bias"), [128]);
        assert_eq!(find(&dec, "fc_att.weight"), [192, 128, 1]);
        assert_eq!(find(&dec, "blocks.4.fc_1.weight"), [128, 128, 1]);
        assert_eq!(find(&dec, "bn.conv_gamma.weight"), [128, 512, 1]);
        assert_eq!(find(&dec, "fc_occ.weight"), [5, 128, 1]);
        assert_eq!(find(&dec, "fc_off.bias"), [2]);
        // ResNet-34: 1 stem conv + 16 blocks x 2 convs + 3 downsample convs = 36 convs.
        let convs = enc
            .iter()
            .filter(|s| s.key.starts_with("img_emb") && s.shape.len() == 4)
            .count();
        assert_eq!(convs, 36);
    }

    #[test]
    fn seeded_is_deterministic_and_not_degenerate() {
        let cfg = NeatConfig::default();
        let a = WeightSet::seeded(1, &cfg).unwrap();
        let b = WeightSet::seeded(1, &cfg).unwrap();
        let c = WeightSet::seeded(2, &cfg).unwrap();
        assert_eq!(a, b);
        assert_ne!(a.decoder["fc_p.weight"], c.decoder["fc_p.weight"]);
        for (k, t) in a.encoder.iter().chain(a.decoder.iter()) {
            assert!(t.data.iter().any(|v| *v != 0.0), "{k} all zero");
            if k.ends_with("running_var") {
                assert!(t.data.iter().all(|v| *v >= 0.5 && (*v - 1.0).abs() > 0.0));
            }
            if k.ends_with("running_mean") {
                assert!(t.data.iter().any(|v| v.abs() > 0.01), "{k}");
            }
        }
        // Values are pinned: a change of PRNG, draw order or distributions
        // would silently invalidate the golden fixtures made from seed 1.
        let bits = |t: &WeightTensor| [t.data[0].to_bits(), t.data[1].to_bits()];
        assert_eq!(
            bits(&a.encoder["img_emb.features.conv1.weight"]),
            [0x3813ef08, 0xb89212c0]
        );
        assert_eq!(bits(&a.decoder["fc_off.bias"]), [0xbeeab848, 0x3e906134]);
    }

    #[test]
    fn safetensors_round_trip_and_errors_name_the_key() {
        let cfg = NeatConfig::default();
        let w = WeightSet::seeded(3, &cfg).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.safetensors");
        w.save_safetensors(&p).unwrap();
        assert_eq!(WeightSet::from_safetensors(&p, &cfg).unwrap(), w);

        let mut cfg3 = cfg.clone();
        cfg3.n_layer = 3;
        let e = WeightSet::from_safetensors(&p, &cfg3).unwrap_err();
        assert!(e.to_string().contains("encoder.blocks.2.ln1.weight"), "{e}");

        let mut cfg1 = cfg.clone();
        cfg1.num_camera = 1;
        let e = WeightSet::from_safetensors(&p, &cfg1).unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("encoder.pos_emb")
                && s.contains("[1, 64, 512]")
                && s.contains("[1, 192, 512]"),
            "{s}"
        );
    }
}
