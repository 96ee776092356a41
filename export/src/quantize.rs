//! Int8 form of the encoder trunks (the 3x3 and 1x1 convolutions of ResNet-34
//! `layer1`-`layer4`): weights quantised to int8 with one scale per output
//! channel (symmetric, zero point 0), activations to uint8 with one scale and
//! zero point per tensor from the ranges seen on a calibration set
//! ([`crate::calibrate`]).
//!
//! Graph form: `QuantizeLinear` (f32 -> u8) of the conv input, `ConvInteger`
//! (u8 x i8 -> i32, which tract lowers to its integer matrix kernels), `Cast`
//! to f32, one multiply by `x_scale * w_scale[c]` per output channel and the
//! folded BatchNorm bias in f32. The output stays f32, so the residual adds
//! and ReLUs are unchanged and no output range has to be calibrated. Rounding
//! is half to even and values saturate at the type's bounds, as ONNX
//! `QuantizeLinear` does.

use crate::onnx::{Attr, GraphBuilder};
use crate::ExportError;
use std::cell::RefCell;
use std::collections::BTreeMap;

/// Largest magnitude of a symmetric int8 weight (-127..=127; -128 is unused
/// so that the range is symmetric).
pub const I8_WEIGHT_MAX: f32 = 127.0;
/// Largest uint8 activation code.
pub const U8_MAX: f32 = 255.0;

/// Rounds half to even (ONNX `QuantizeLinear` rounding).
pub fn round_half_even(v: f32) -> f32 {
    v.round_ties_even()
}

/// `round(v / scale)` saturated to `-127..=127` (symmetric int8 weights).
pub fn quantize_weight(v: f32, scale: f32) -> i8 {
    round_half_even(v / scale).clamp(-I8_WEIGHT_MAX, I8_WEIGHT_MAX) as i8
}

/// Int8 weights with one scale per output channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelQuant {
    /// Quantised weights, same layout as the f32 weights (output channel major).
    pub values: Vec<i8>,
    /// Scale of each output channel: `w ~= values * scale`.
    pub scales: Vec<f32>,
}

/// Quantises weights laid out output channel major (`[out, ...]`) with one
/// symmetric scale per output channel, `max |w_c| / 127` (an all-zero channel
/// gets scale 1 and zero codes).
pub fn quantize_per_channel(w: &[f32], out_channels: usize) -> Result<ChannelQuant, ExportError> {
    if out_channels == 0 || !w.len().is_multiple_of(out_channels) {
        return Err(ExportError::Unsupported(format!(
            "per-channel quantisation of {} weights into {out_channels} output channels",
            w.len()
        )));
    }
    if let Some(bad) = w.iter().find(|v| !v.is_finite()) {
        return Err(ExportError::Unsupported(format!(
            "per-channel quantisation of a non-finite weight ({bad})"
        )));
    }
    let per = w.len() / out_channels;
    let mut values = Vec::with_capacity(w.len());
    let mut scales = Vec::with_capacity(out_channels);
    for ch in w.chunks_exact(per) {
        let max = ch.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let scale = if max > 0.0 { max / I8_WEIGHT_MAX } else { 1.0 };
        values.extend(ch.iter().map(|&v| quantize_weight(v, scale)));
        scales.push(scale);
    }
    Ok(ChannelQuant { values, scales })
}

/// The range of one activation tensor seen during calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActivationRange {
    /// Smallest value seen.
    pub min: f32,
    /// Largest value seen.
    pub max: f32,
}

impl ActivationRange {
    /// The range of `values` (`None` for an empty slice).
    pub fn of(values: &[f32]) -> Option<Self> {
        let (&first, rest) = values.split_first()?;
        let mut r = Self {
            min: first,
            max: first,
        };
        for &v in rest {
            r.min = r.min.min(v);
            r.max = r.max.max(v);
        }
        Some(r)
    }

    /// The smallest range holding both.
    pub fn union(self, other: Self) -> Self {
        Self {
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }
}

/// Uint8 quantisation of one activation tensor: `x ~= (q - zero_point) * scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActivationQuant {
    /// Step of one code.
    pub scale: f32,
    /// The code of 0.0.
    pub zero_point: u8,
}

impl ActivationQuant {
    /// Scale and zero point covering `range` widened to hold 0.0 (so that
    /// zero, the padding value of the convolutions, is exact). A range of a
    /// single value 0.0 gets scale 1.
    pub fn from_range(range: ActivationRange) -> Result<Self, ExportError> {
        if !range.min.is_finite() || !range.max.is_finite() || range.min > range.max {
            return Err(ExportError::Unsupported(format!(
                "activation range {}..{} cannot be quantised",
                range.min, range.max
            )));
        }
        let lo = range.min.min(0.0);
        let hi = range.max.max(0.0);
        if hi == lo {
            return Ok(Self {
                scale: 1.0,
                zero_point: 0,
            });
        }
        let scale = (hi - lo) / U8_MAX;
        let zero_point = round_half_even(-lo / scale).clamp(0.0, U8_MAX) as u8;
        Ok(Self { scale, zero_point })
    }

    /// `round(x / scale) + zero_point`, saturated to `0..=255`.
    pub fn quantize(&self, x: f32) -> u8 {
        (round_half_even(x / self.scale) + self.zero_point as f32).clamp(0.0, U8_MAX) as u8
    }

    /// The value of code `q`.
    pub fn dequantize(&self, q: u8) -> f32 {
        (q as f32 - self.zero_point as f32) * self.scale
    }
}

/// Per-tensor activation quantisation of each trunk convolution's input,
/// keyed by the convolution's official parameter prefix
/// (`img_emb.features.layer1.0.conv1`, ...).
pub type ActivationScales = BTreeMap<String, ActivationQuant>;

/// The graph tensors that feed the trunk convolutions, recorded while a
/// calibration graph is built (conv prefix, tensor name), in graph order.
#[derive(Debug, Default)]
pub struct CalibrationTaps {
    taps: RefCell<Vec<(String, String)>>,
}

impl CalibrationTaps {
    /// No taps yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records that `tensor` is the input of convolution `conv`.
    pub fn record(&self, conv: &str, tensor: &str) {
        self.taps
            .borrow_mut()
            .push((conv.to_string(), tensor.to_string()));
    }

    /// The taps recorded, in graph order.
    pub fn taps(&self) -> Vec<(String, String)> {
        self.taps.borrow().clone()
    }
}

/// How the trunk convolutions of an encoder graph are written.
#[derive(Debug, Clone, Copy, Default)]
pub enum TrunkQuant<'a> {
    /// f32 (the default form).
    #[default]
    Fp32,
    /// f32, with every trunk conv input recorded for a calibration graph.
    Calibrate(&'a CalibrationTaps),
    /// Int8 weights per output channel, uint8 inputs with these scales.
    Int8(&'a ActivationScales),
}

/// One convolution with folded BatchNorm, f32 weights `[K, C, k, k]`.
#[derive(Debug, Clone, Copy)]
pub struct FoldedConv<'a> {
    /// Official parameter prefix of the convolution (node names, scale keys).
    pub name: &'a str,
    /// Input tensor.
    pub x: &'a str,
    /// Folded weights.
    pub weight: &'a [f32],
    /// Weight shape `[K, C, k, k]`.
    pub shape: &'a [usize],
    /// Folded bias `[K]`.
    pub bias: &'a [f32],
    /// Stride (both axes).
    pub stride: i64,
    /// Padding (all sides).
    pub pad: i64,
}

/// Emits `c` in the int8 form of the module docs with input quantisation `act`.
pub fn emit_int8_conv(
    g: &mut GraphBuilder,
    c: &FoldedConv<'_>,
    act: ActivationQuant,
) -> Result<String, ExportError> {
    let out_c = c.shape[0];
    let q = quantize_per_channel(c.weight, out_c)?;
    let xs = g.f32_const(&format!("{}_x_scale", c.name), &[], &[act.scale]);
    let xzp = g.u8_const(&format!("{}_x_zero", c.name), &[], &[act.zero_point]);
    let xq = g.node("QuantizeLinear", &[c.x, &xs, &xzp], &[]);
    let wq = g.i8_const(&format!("{}_wq", c.name), c.shape, &q.values);
    let k = c.shape[2] as i64;
    let acc = g.node(
        "ConvInteger",
        &[&xq, &wq, &xzp],
        &[
            ("kernel_shape", Attr::Ints(vec![k, k])),
            ("strides", Attr::Ints(vec![c.stride, c.stride])),
            ("pads", Attr::Ints(vec![c.pad, c.pad, c.pad, c.pad])),
        ],
    );
    // ONNX TensorProto.DataType FLOAT.
    let accf = g.node("Cast", &[&acc], &[("to", Attr::Int(1))]);
    let deq: Vec<f32> = q.scales.iter().map(|s| s * act.scale).collect();
    let deq = g.f32_const(&format!("{}_dequant", c.name), &[1, out_c, 1, 1], &deq);
    let y = g.mul(&accf, &deq);
    let b = g.f32_const(&format!("{}_b", c.name), &[1, out_c, 1, 1], c.bias);
    Ok(g.add(&y, &b))
}

/// Emits `c` as the trunk form `quant` asks for: f32 through `fp32` (the
/// caller's direct or Winograd form), or int8.
pub fn emit_trunk_conv(
    g: &mut GraphBuilder,
    c: &FoldedConv<'_>,
    quant: TrunkQuant<'_>,
    fp32: impl FnOnce(&mut GraphBuilder) -> Result<String, ExportError>,
) -> Result<String, ExportError> {
    match quant {
        TrunkQuant::Fp32 => fp32(g),
        TrunkQuant::Calibrate(taps) => {
            taps.record(c.name, c.x);
            fp32(g)
        }
        TrunkQuant::Int8(scales) => {
            let act = scales.get(c.name).copied().ok_or_else(|| {
                ExportError::Unsupported(format!(
                    "int8 form of `{}`: the calibration has no range for its input",
                    c.name
                ))
            })?;
            emit_int8_conv(g, c, act)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_channel_scales_follow_each_channels_largest_magnitude() {
        let w = [
            0.6, -1.0, 0.25, 0.0, 2.0, 3.0, -8.0, 1.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let q = quantize_per_channel(&w, 3).unwrap();
        assert_eq!(q.scales, vec![1.0 / 127.0, 8.0 / 127.0, 1.0]);
        // Channel 0: +-1.0 maps to +-127, 0.6 to 76.2 -> 76, 0.25 to 31.75 -> 32.
        assert_eq!(&q.values[0..4], &[76, -127, 32, 0]);
        // Channel 1: 2/8*127 = 31.75 -> 32, 3/8*127 = 47.6 -> 48, -8 -> -127, 1/8*127 = 15.9 -> 16.
        assert_eq!(&q.values[4..8], &[32, 48, -127, 16]);
        assert_eq!(&q.values[8..12], &[0, 0, 0, 0]);
        for (c, ch) in w.chunks(4).enumerate() {
            for (i, &v) in ch.iter().enumerate() {
                let back = q.values[c * 4 + i] as f32 * q.scales[c];
                assert!(
                    (back - v).abs() <= q.scales[c] / 2.0 + 1e-7,
                    "{v} -> {back}"
                );
            }
        }
    }

    #[test]
    fn rounding_is_half_to_even_and_weights_saturate() {
        assert_eq!(round_half_even(0.5), 0.0);
        assert_eq!(round_half_even(1.5), 2.0);
        assert_eq!(round_half_even(2.5), 2.0);
        assert_eq!(round_half_even(-2.5), -2.0);
        assert_eq!(quantize_weight(1000.0, 1.0), 127);
        assert_eq!(quantize_weight(-1000.0, 1.0), -127);
        assert_eq!(quantize_weight(126.5, 1.0), 126);
    }

    #[test]
    fn bad_weights_are_refused() {
        assert!(quantize_per_channel(&[1.0, 2.0, 3.0], 2).is_err());
        assert!(quantize_per_channel(&[1.0, f32::NAN], 1).is_err());
        assert!(quantize_per_channel(&[], 0).is_err());
    }

    #[test]
    fn activation_codes_hold_zero_exactly_and_saturate() {
        // Non-negative (post-ReLU) range: zero point 0, 255 codes up to the max.
        let a = ActivationQuant::from_range(ActivationRange { min: 0.0, max: 5.1 }).unwrap();
        assert_eq!(a.zero_point, 0);
        assert!((a.scale - 0.02).abs() < 1e-7);
        assert_eq!(a.quantize(0.0), 0);
        assert_eq!(a.quantize(5.1), 255);
        assert_eq!(a.quantize(100.0), 255);
        assert_eq!(a.quantize(-3.0), 0);
        assert_eq!(a.quantize(0.031), 2);
        assert_eq!(a.quantize(0.029), 1);
        // A range below zero gets a zero point, and 0.0 stays exact.
        let b = ActivationQuant::from_range(ActivationRange {
            min: -1.0,
            max: 3.0,
        })
        .unwrap();
        assert_eq!(b.zero_point, 64);
        assert_eq!(b.dequantize(b.quantize(0.0)), 0.0);
        let e = (b.dequantize(b.quantize(1.234)) - 1.234).abs();
        assert!(e <= b.scale / 2.0 + 1e-6);
        // Degenerate and bad ranges.
        let z = ActivationQuant::from_range(ActivationRange { min: 0.0, max: 0.0 }).unwrap();
        assert_eq!((z.scale, z.zero_point), (1.0, 0));
        assert!(ActivationQuant::from_range(ActivationRange {
            min: 0.0,
            max: f32::INFINITY
        })
        .is_err());
        assert!(ActivationQuant::from_range(ActivationRange { min: 2.0, max: 1.0 }).is_err());
    }

    #[test]
    fn ranges_union() {
        let a = ActivationRange::of(&[1.0, -2.0, 3.0]).unwrap();
        assert_eq!(
            a,
            ActivationRange {
                min: -2.0,
                max: 3.0
            }
        );
        assert_eq!(ActivationRange::of(&[]), None);
        let b = a.union(ActivationRange { min: 0.0, max: 7.0 });
        assert_eq!(
            b,
            ActivationRange {
                min: -2.0,
                max: 7.0
            }
        );
    }
}
