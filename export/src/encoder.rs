//! The encoder graph: camera crops and speed -> transformer tokens.
//!
//! Follows the official `Encoder` in eval mode: ImageNet normalisation of the
//! raw 0..255 values (official `normalize_imagenet`, no /255), torchvision
//! ResNet-34 up to `layer4` (BatchNorm folded into the convolutions, computed
//! in f64), adaptive average pool to `vert_anchors x horz_anchors`, tokens
//! ordered `(B, V, C, A) -> (B, V*A, C)`, plus `pos_emb` and `vel_emb(v)`,
//! `n_layer` pre-LN GPT blocks and the final LayerNorm.
//!
//! The same pieces ([`normalize_imagenet`], [`stem`], [`stage`],
//! [`pool_tokens`], [`fusion`]) also build the split encoder of
//! [`neat_models::contract::SplitEncoderContract`]: a per-camera trunk head
//! (normalisation, stem, `layer1`, `layer2`), a trunk tail (`layer3`,
//! `layer4`, pool, tokens) and the fusion graph, so a runtime can run the
//! cameras' trunks on separate cores. The split after `layer2` balances the
//! work (about 2.2 and 2.6 GMAC per camera at crop 256).
//!
//! [`ConvForm::Winograd`] (default) writes the stride-1 3x3 convolutions of
//! the stages whose activations are at most [`WINOGRAD_MAX_PX`] pixels wide
//! (`layer2`, `layer3`, `layer4` at crop 256) in the Winograd F(2x2, 3x3) form of
//! [`crate::winograd`]; the same function, 2.25x fewer multiplies there.

use crate::onnx::{Attr, GraphBuilder, IoDim};
use crate::quantize::{emit_trunk_conv, FoldedConv, TrunkQuant};
use crate::weights::{WeightSet, RESNET34_BLOCKS, RESNET34_WIDTHS};
use crate::winograd::ConvTiling;
use crate::ExportError;
use neat_models::contract::{
    camera_tokens_input, ModelContract, SplitEncoderContract, CAMERA, CAMERA_TOKENS, FEATURES,
    IMAGES, TRUNK_MID, VELOCITY,
};
use neat_models::NeatConfig;

/// Widest activation (pixels) whose stride-1 3x3 convolutions
/// [`ConvForm::Winograd`] rewrites. Measured in tract 0.23.10 here
/// (`examples/winograd_bench.rs`, one image, one thread) the form is 1.13x
/// faster than the direct convolution at 32x32 (128 channels), 1.4x at 16x16
/// (256) and 1.45x at 8x8 (512), but 0.7x at 64x64 (64 channels).
pub const WINOGRAD_MAX_PX: usize = 32;

/// How the encoder's convolutions are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConvForm {
    /// Every convolution as one ONNX `Conv` (the official structure).
    Direct,
    /// Stride-1 3x3 convolutions on activations up to [`WINOGRAD_MAX_PX`] wide
    /// in the Winograd F(2x2, 3x3) form (default); the rest direct.
    #[default]
    Winograd,
    /// As [`ConvForm::Winograd`], in the F(4x4, 3x3) form
    /// ([`crate::winograd4`]): 1.78x fewer multiplies again, larger
    /// transforms and more f32 rounding (held to the same golden tolerance).
    Winograd4,
}

crate::named::from_name!(ConvForm, "conv form");

impl ConvForm {
    /// Every form, in the order a parse error lists them.
    pub const ALL: [Self; 3] = [Self::Direct, Self::Winograd, Self::Winograd4];

    /// The name used on the command line and in the manifest.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Direct => "direct",
            Self::Winograd => "winograd",
            Self::Winograd4 => "winograd4",
        }
    }

    /// The Winograd tiling of the stride-1 3x3 convolutions it rewrites.
    fn tiling(self) -> Option<ConvTiling> {
        match self {
            Self::Direct => None,
            Self::Winograd => Some(ConvTiling::F2),
            Self::Winograd4 => Some(ConvTiling::F4),
        }
    }
}

/// How an encoder graph writes its trunk (`layer1`-`layer4`) convolutions:
/// the f32 form, or int8 ([`TrunkQuant::Int8`], every trunk conv direct in
/// the integer form of [`crate::quantize`]; the stem stays f32).
#[derive(Debug, Clone, Copy, Default)]
pub struct TrunkForm<'a> {
    /// Form of the f32 convolutions.
    pub conv: ConvForm,
    /// Precision of the trunk convolutions.
    pub quant: TrunkQuant<'a>,
}

impl From<ConvForm> for TrunkForm<'_> {
    fn from(conv: ConvForm) -> Self {
        Self {
            conv,
            quant: TrunkQuant::Fp32,
        }
    }
}

/// BatchNorm epsilon of torchvision's ResNet and of NEAT's decoder.
pub const BN_EPS: f64 = 1e-5;
/// LayerNorm epsilon of the official transformer (PyTorch default).
pub const LN_EPS: f32 = 1e-5;
/// ImageNet channel means applied to raw values by official `normalize_imagenet`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations of official `normalize_imagenet`.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Conv (no bias) followed by eval BatchNorm, folded (the single place that
/// emits a conv + BN): `W' = W * s`,
/// `b' = beta - mean * s`, `s = gamma / sqrt(var + eps)`, in f64.
/// `winograd`: the activation width (pixels) and the tiling when this
/// convolution is to be written in a Winograd form (3x3, stride 1, pad 1 only).
/// `quant`: the trunk precision ([`TrunkQuant::Int8`] writes it in the
/// integer form whatever `winograd` says).
#[allow(clippy::too_many_arguments)]
fn conv_bn(
    g: &mut GraphBuilder,
    w: &WeightSet,
    x: &str,
    conv: &str,
    bn: &str,
    stride: i64,
    pad: i64,
    winograd: Option<(usize, ConvTiling)>,
    quant: TrunkQuant<'_>,
) -> Result<String, ExportError> {
    let cw = w.enc(&format!("{conv}.weight"))?;
    let gamma = &w.enc(&format!("{bn}.weight"))?.data;
    let beta = &w.enc(&format!("{bn}.bias"))?.data;
    let mean = &w.enc(&format!("{bn}.running_mean"))?.data;
    let var = &w.enc(&format!("{bn}.running_var"))?.data;
    let out_c = cw.shape[0];
    let per_out = cw.numel() / out_c;
    let mut wf = vec![0.0f32; cw.numel()];
    let mut bf = vec![0.0f32; out_c];
    for o in 0..out_c {
        let s = gamma[o] as f64 / (var[o] as f64 + BN_EPS).sqrt();
        for i in 0..per_out {
            wf[o * per_out + i] = (cw.data[o * per_out + i] as f64 * s) as f32;
        }
        bf[o] = (beta[o] as f64 - mean[o] as f64 * s) as f32;
    }
    let folded = FoldedConv {
        name: conv,
        x,
        weight: &wf,
        shape: &cw.shape,
        bias: &bf,
        stride,
        pad,
    };
    emit_trunk_conv(g, &folded, quant, |g| conv_bn_f32(g, &folded, winograd))
}

/// The f32 form of a folded convolution: direct, or Winograd.
fn conv_bn_f32(
    g: &mut GraphBuilder,
    c: &FoldedConv<'_>,
    winograd: Option<(usize, ConvTiling)>,
) -> Result<String, ExportError> {
    let FoldedConv {
        name: conv,
        x,
        weight: wf,
        shape,
        bias: bf,
        stride,
        pad,
    } = *c;
    let out_c = shape[0];
    if let Some((px, tiling)) = winograd {
        let conv_shape = crate::winograd::ConvShape {
            in_channels: shape[1],
            out_channels: out_c,
            height_px: px,
            width_px: px,
        };
        if shape[2..] != [3, 3] || stride != 1 || pad != 1 || !tiling.covers(conv_shape) {
            return Err(ExportError::Unsupported(format!(
                "Winograd {tiling:?} form of `{conv}`: needs a 3x3 stride-1 pad-1 conv on an activation its tiles cover"
            )));
        }
        let c = crate::winograd::Conv3x3 {
            x,
            weight: wf,
            bias: bf,
            shape: conv_shape,
            name: conv,
        };
        return Ok(tiling.emit(g, &c));
    }
    Ok(g.conv2d(conv, x, wf, shape, bf, stride, pad))
}

fn layer_norm(
    g: &mut GraphBuilder,
    w: &WeightSet,
    x: &str,
    prefix: &str,
) -> Result<String, ExportError> {
    let s = &w.enc(&format!("{prefix}.weight"))?.data;
    let b = &w.enc(&format!("{prefix}.bias"))?.data;
    let s = g.f32_const(&format!("{prefix}_w"), &[s.len()], s);
    let b = g.f32_const(&format!("{prefix}_b"), &[b.len()], b);
    Ok(g.node(
        "LayerNormalization",
        &[x, &s, &b],
        &[("axis", Attr::Int(-1)), ("epsilon", Attr::Float(LN_EPS))],
    ))
}

fn linear(
    g: &mut GraphBuilder,
    w: &WeightSet,
    x: &str,
    prefix: &str,
) -> Result<String, ExportError> {
    let wt = w.enc(&format!("{prefix}.weight"))?;
    let b = w.enc(&format!("{prefix}.bias"))?;
    Ok(g.linear(prefix, x, &wt.data, wt.shape[0], wt.shape[1], Some(&b.data)))
}

fn io_dims(specs: &[neat_models::TensorSpec], i: usize) -> Vec<IoDim> {
    specs[i].shape.iter().map(IoDim::from).collect()
}

/// Checks what the encoder pieces need of `cfg` beyond [`NeatConfig::validate`].
fn check_config(cfg: &NeatConfig) -> Result<(), ExportError> {
    cfg.validate()?;
    let grid = (cfg.crop_px / 32) as usize;
    if !grid.is_multiple_of(cfg.vert_anchors) || !grid.is_multiple_of(cfg.horz_anchors) {
        return Err(ExportError::Unsupported(format!(
            "adaptive average pool from {grid}x{grid} to {}x{} needs crop_px/32 divisible by the anchors",
            cfg.vert_anchors, cfg.horz_anchors
        )));
    }
    Ok(())
}

fn split_contract(cfg: &NeatConfig) -> Result<SplitEncoderContract, ExportError> {
    ModelContract::for_config(cfg)
        .split_encoder
        .ok_or_else(|| ExportError::Unsupported("no split encoder contract".into()))
}

/// ImageNet normalisation of raw 0..255 values `(N, 3, H, W)` (official `normalize_imagenet`).
pub fn normalize_imagenet(g: &mut GraphBuilder, x: &str) -> String {
    let mean = g.f32_const("imagenet_mean", &[1, 3, 1, 1], &IMAGENET_MEAN);
    let std = g.f32_const("imagenet_std", &[1, 3, 1, 1], &IMAGENET_STD);
    let x = g.sub(x, &mean);
    g.div(&x, &std)
}

/// ResNet-34 stem: `conv1` + `bn1` (7x7 stride 2), ReLU, 3x3 stride-2 max pool.
pub fn stem(g: &mut GraphBuilder, w: &WeightSet, x: &str) -> Result<String, ExportError> {
    let f = "img_emb.features";
    let x = conv_bn(
        g,
        w,
        x,
        &format!("{f}.conv1"),
        &format!("{f}.bn1"),
        2,
        3,
        None,
        TrunkQuant::Fp32,
    )?;
    let x = g.relu(&x);
    Ok(g.node(
        "MaxPool",
        &[&x],
        &[
            ("kernel_shape", Attr::Ints(vec![3, 3])),
            ("strides", Attr::Ints(vec![2, 2])),
            ("pads", Attr::Ints(vec![1, 1, 1, 1])),
        ],
    ))
}

/// ResNet-34 stage `index` (0-based: `layer{index+1}`), basic blocks with the
/// stride-2 downsample shortcut in the first block of stages 1..3, for crops
/// of `crop_px` (the stage's activation is `crop_px / 4 / 2^index` wide).
pub fn stage(
    g: &mut GraphBuilder,
    w: &WeightSet,
    x: &str,
    index: usize,
    crop_px: usize,
    form: TrunkForm<'_>,
) -> Result<String, ExportError> {
    let blocks = *RESNET34_BLOCKS
        .get(index)
        .ok_or_else(|| ExportError::Unsupported(format!("ResNet-34 has no stage {index}")))?;
    let px = (crop_px / 4) >> index;
    let winograd = form
        .conv
        .tiling()
        .filter(|_| px <= WINOGRAD_MAX_PX)
        .map(|t| (px, t));
    let f = "img_emb.features";
    let mut x = x.to_string();
    for b in 0..blocks {
        let p = format!("{f}.layer{}.{b}", index + 1);
        let down = b == 0 && index > 0;
        let stride = if down { 2 } else { 1 };
        let y = conv_bn(
            g,
            w,
            &x,
            &format!("{p}.conv1"),
            &format!("{p}.bn1"),
            stride,
            1,
            if down { None } else { winograd },
            form.quant,
        )?;
        let y = g.relu(&y);
        let y = conv_bn(
            g,
            w,
            &y,
            &format!("{p}.conv2"),
            &format!("{p}.bn2"),
            1,
            1,
            winograd,
            form.quant,
        )?;
        let shortcut = if down {
            conv_bn(
                g,
                w,
                &x,
                &format!("{p}.downsample.0"),
                &format!("{p}.downsample.1"),
                2,
                0,
                None,
                form.quant,
            )?
        } else {
            x.clone()
        };
        let y = g.add(&y, &shortcut);
        x = g.relu(&y);
    }
    Ok(x)
}

/// Adaptive average pool of `layer4` output `(n, C, crop/32, crop/32)` to the
/// anchors and the official token order `(1, n, C, A) -> (1, n, A, C) -> (1, n*A, C)`.
pub fn pool_tokens(g: &mut GraphBuilder, cfg: &NeatConfig, x: &str, n: usize) -> String {
    let grid = (cfg.crop_px / 32) as usize;
    let c = RESNET34_WIDTHS[3] as i64;
    let (kh, kw) = (grid / cfg.vert_anchors, grid / cfg.horz_anchors);
    let mut x = x.to_string();
    if kh > 1 || kw > 1 {
        x = g.node(
            "AveragePool",
            &[&x],
            &[
                ("kernel_shape", Attr::Ints(vec![kh as i64, kw as i64])),
                ("strides", Attr::Ints(vec![kh as i64, kw as i64])),
            ],
        );
    }
    let a = cfg.anchors() as i64;
    let x = g.reshape(&x, &[1, n as i64, c, a]);
    let x = g.transpose(&x, &[0, 1, 3, 2]);
    g.reshape(&x, &[1, n as i64 * a, c])
}

/// The fusion: image tokens `(1, T, C)` + `pos_emb` + `vel_emb(velocity)`,
/// `n_layer` GPT blocks (`x += attn(ln1(x)); x += mlp(ln2(x))`), `ln_f`.
pub fn fusion(
    g: &mut GraphBuilder,
    w: &WeightSet,
    cfg: &NeatConfig,
    img: &str,
    velocity: &str,
) -> Result<String, ExportError> {
    let e = cfg.n_embd;
    let t = cfg.num_tokens();
    let pos = w.enc("pos_emb")?;
    let pos = g.f32_const("pos_emb", &pos.shape, &pos.data);
    let x = g.add(&pos, img);
    let v = g.reshape(velocity, &[1, 1, 1]);
    let vw = g.f32_const("vel_emb_w", &[e], &w.enc("vel_emb.weight")?.data);
    let vb = g.f32_const("vel_emb_b", &[e], &w.enc("vel_emb.bias")?.data);
    let v = g.mul(&v, &vw);
    let v = g.add(&v, &vb);
    let mut x = g.add(&x, &v);

    let heads = cfg.n_head as i64;
    let hs = (e / cfg.n_head) as i64;
    let scale = 1.0f32 / (hs as f32).sqrt();
    for l in 0..cfg.n_layer {
        let p = format!("blocks.{l}");
        let h = layer_norm(g, w, &x, &format!("{p}.ln1"))?;
        let split = |g: &mut GraphBuilder, y: &str, perm: &[i64]| {
            let y = g.reshape(y, &[1, t as i64, heads, hs]);
            g.transpose(&y, perm)
        };
        let q = linear(g, w, &h, &format!("{p}.attn.query"))?;
        let k = linear(g, w, &h, &format!("{p}.attn.key"))?;
        let v = linear(g, w, &h, &format!("{p}.attn.value"))?;
        let q = split(g, &q, &[0, 2, 1, 3]); // (1, nh, T, hs)
        let kt = split(g, &k, &[0, 2, 3, 1]); // (1, nh, hs, T)
        let v = split(g, &v, &[0, 2, 1, 3]);
        let att = g.matmul(&q, &kt);
        let sc = g.f32_const("att_scale", &[1], &[scale]);
        let att = g.mul(&att, &sc);
        let att = g.softmax(&att, -1);
        let y = g.matmul(&att, &v);
        let y = g.transpose(&y, &[0, 2, 1, 3]);
        let y = g.reshape(&y, &[1, t as i64, e as i64]);
        let y = linear(g, w, &y, &format!("{p}.attn.proj"))?;
        x = g.add(&x, &y);
        let h = layer_norm(g, w, &x, &format!("{p}.ln2"))?;
        let h = linear(g, w, &h, &format!("{p}.mlp.0"))?;
        let h = g.relu(&h);
        let h = linear(g, w, &h, &format!("{p}.mlp.2"))?;
        x = g.add(&x, &h);
    }
    layer_norm(g, w, &x, "ln_f")
}

/// Prefix of the extra outputs of a calibration graph: `calib.<conv prefix>`
/// is the input of that trunk convolution.
pub const CALIBRATION_OUTPUT_PREFIX: &str = "calib.";

/// In a calibration graph, every recorded trunk conv input becomes an extra
/// output after the contract's outputs (shapes left to the reader).
fn calibration_outputs(g: &mut GraphBuilder, form: TrunkForm<'_>) {
    if let TrunkQuant::Calibrate(taps) = form.quant {
        for (conv, tensor) in taps.taps() {
            g.output(&tensor, &format!("{CALIBRATION_OUTPUT_PREFIX}{conv}"), &[]);
        }
    }
}

/// Builds `encoder.onnx` for `cfg` from a validated weight set: all image
/// slots as one batch through the trunk, then the fusion.
pub fn build_encoder(
    w: &WeightSet,
    cfg: &NeatConfig,
    form: ConvForm,
) -> Result<Vec<u8>, ExportError> {
    build_encoder_with(w, cfg, form.into())
}

/// [`build_encoder`] with the trunk in `form` (f32 or int8).
pub fn build_encoder_with(
    w: &WeightSet,
    cfg: &NeatConfig,
    form: TrunkForm<'_>,
) -> Result<Vec<u8>, ExportError> {
    check_config(cfg)?;
    let contract = ModelContract::for_config(cfg).encoder;
    let mut g = GraphBuilder::new();
    let images = g.input(IMAGES, &io_dims(&contract.inputs, 0));
    let velocity = g.input(VELOCITY, &io_dims(&contract.inputs, 1));
    let s = cfg.num_images();
    let crop = cfg.crop_px as i64;
    // (1, S, 3, H, W) -> (S, 3, H, W).
    let x = g.reshape(&images, &[s as i64, 3, crop, crop]);
    let x = trunk(
        &mut g,
        w,
        &x,
        0..RESNET34_BLOCKS.len(),
        cfg.crop_px as usize,
        form,
    )?;
    let img = pool_tokens(&mut g, cfg, &x, s);
    let x = fusion(&mut g, w, cfg, &img, &velocity)?;
    g.output(&x, FEATURES, &io_dims(&contract.outputs, 0));
    Ok(g.finish("neat_encoder", env!("CARGO_PKG_VERSION")))
}

/// Stages of the trunk head (`layer1`, `layer2`); the tail runs the rest.
const HEAD_STAGES: usize = 2;

/// The trunk's stages `stages` (indices into [`RESNET34_BLOCKS`]) on `x`; a
/// range from stage 0 starts with the normalisation and the stem (raw crops in).
fn trunk(
    g: &mut GraphBuilder,
    w: &WeightSet,
    x: &str,
    stages: std::ops::Range<usize>,
    crop_px: usize,
    form: TrunkForm<'_>,
) -> Result<String, ExportError> {
    let mut x = if stages.start == 0 {
        let x = normalize_imagenet(g, x);
        stem(g, w, &x)?
    } else {
        x.to_string()
    };
    for i in stages {
        x = stage(g, w, &x, i, crop_px, form)?;
    }
    Ok(x)
}

/// Which part of the split trunk a graph holds (one camera per run).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrunkPart {
    /// `encoder_head.onnx`: one camera crop, normalisation, stem, `layer1`,
    /// `layer2`.
    Head,
    /// `encoder_tail.onnx`: `layer3`, `layer4`, pool and the tokens of one
    /// camera.
    Tail,
}

/// Builds the graph of one part of the split trunk.
pub fn build_trunk_part(
    w: &WeightSet,
    cfg: &NeatConfig,
    form: ConvForm,
    part: TrunkPart,
) -> Result<Vec<u8>, ExportError> {
    build_trunk_part_with(w, cfg, form.into(), part)
}

/// [`build_trunk_part`] with the trunk in `form` (f32, calibration taps or int8).
pub fn build_trunk_part_with(
    w: &WeightSet,
    cfg: &NeatConfig,
    form: TrunkForm<'_>,
    part: TrunkPart,
) -> Result<Vec<u8>, ExportError> {
    check_config(cfg)?;
    let split = split_contract(cfg)?;
    let all = 0..RESNET34_BLOCKS.len();
    let (c, input, stages, output, name) = match part {
        TrunkPart::Head => (
            split.head,
            CAMERA,
            0..HEAD_STAGES,
            TRUNK_MID,
            "neat_encoder_head",
        ),
        TrunkPart::Tail => (
            split.tail,
            TRUNK_MID,
            HEAD_STAGES..all.end,
            CAMERA_TOKENS,
            "neat_encoder_tail",
        ),
    };
    let mut g = GraphBuilder::new();
    let x = g.input(input, &io_dims(&c.inputs, 0));
    let x = trunk(&mut g, w, &x, stages, cfg.crop_px as usize, form)?;
    let x = match part {
        TrunkPart::Head => x,
        TrunkPart::Tail => pool_tokens(&mut g, cfg, &x, 1),
    };
    g.output(&x, output, &io_dims(&c.outputs, 0));
    calibration_outputs(&mut g, form);
    Ok(g.finish(name, env!("CARGO_PKG_VERSION")))
}

/// Builds the fusion graph (`encoder_fusion.onnx`): the image slots' tokens
/// concatenated in slot order (the encoder's token order), then [`fusion`].
pub fn build_encoder_fusion(w: &WeightSet, cfg: &NeatConfig) -> Result<Vec<u8>, ExportError> {
    check_config(cfg)?;
    let c = split_contract(cfg)?.fusion;
    let s = cfg.num_images();
    let mut g = GraphBuilder::new();
    let tokens: Vec<String> = (0..s)
        .map(|i| g.input(&camera_tokens_input(i), &io_dims(&c.inputs, i)))
        .collect();
    let velocity = g.input(VELOCITY, &io_dims(&c.inputs, s));
    let img = if s == 1 {
        tokens[0].clone()
    } else {
        let refs: Vec<&str> = tokens.iter().map(String::as_str).collect();
        g.concat(&refs, 1)
    };
    let x = fusion(&mut g, w, cfg, &img, &velocity)?;
    g.output(&x, FEATURES, &io_dims(&c.outputs, 0));
    Ok(g.finish("neat_encoder_fusion", env!("CARGO_PKG_VERSION")))
}
