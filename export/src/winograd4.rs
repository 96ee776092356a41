//! Winograd F(4x4, 3x3) form of a 3x3, stride-1, pad-1 convolution, as plain
//! ONNX ops (see [`crate::winograd`] for the F(2x2, 3x3) form and the
//! layout conventions both share).
//!
//! Each 4x4 output tile comes from a 6x6 input tile with 36 multiplies per
//! (input, output) channel pair instead of 144 direct ones: 4x fewer
//! multiplies than the direct convolution and 1.78x fewer than F(2x2, 3x3).
//! The price is larger transform coefficients (up to 5 in `B^T`, 8 in `A^T`,
//! 1/24 in `G`), so more rounding in f32, and 4x4 tiles, so fewer tiles per
//! image for the per-frequency products (an 8x8 activation has 4).
//!
//! The graph differs from F(2x2, 3x3) in the input transform: after the
//! phase split (4 phases of the padded axis), the six taps of every tile are
//! stacked on the outer axis and transformed by one `[6, 6] x [6, R]`
//! product per axis, instead of slices and additions, because the
//! coefficients are not all +-1.
//!
//! Transform matrices: interpolation points 0, 1, -1, 2, -2 and infinity
//! (Lavin and Gray, 2016). The filter transform runs in f64 here.

use crate::onnx::GraphBuilder;
use crate::winograd::{output_transform, transform_filters_with, Conv3x3, ConvShape};

/// `B^T` (6x6): the input transform of F(4x4, 3x3), which `input_1d`
/// writes out as slices and additions (checked against it in f64 by the tests).
#[cfg_attr(not(test), allow(dead_code))]
const BT: [[f64; 6]; 6] = [
    [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
    [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
    [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
    [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
];

/// `G` (6x3): the filter transform of F(4x4, 3x3).
const G: [[f64; 3]; 6] = [
    [1.0 / 4.0, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

/// `A^T` (4x6): the output transform of F(4x4, 3x3).
const AT: [[f64; 6]; 4] = [
    [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
    [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
    [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
];

impl ConvShape {
    /// Whether the F(4x4, 3x3) tiling covers this activation exactly.
    pub fn tiles_exactly_f4(&self) -> bool {
        self.height_px.is_multiple_of(4) && self.width_px.is_multiple_of(4) && self.height_px > 0
    }
}

/// The transformed filters `U = G g G^T` of F(4x4, 3x3), laid out
/// `[6 (row freq), 6 (col freq), K, C]`. `weight`: `[K, C, 3, 3]` row-major.
pub fn transform_filters_f4(weight: &[f32], out_c: usize, in_c: usize) -> Vec<f32> {
    transform_filters_with(&G, weight, out_c, in_c)
}

/// The 1-D input transform `B^T d` along one axis of a phase-first layout:
/// `x` is `[4 (phase), ..]` with the transformed axis split into
/// (tile + 1) x phase and the tile axis at `tile_axis`. Returns
/// `[6 (frequency), ..]` with `tiles` tiles on `tile_axis`.
///
/// The rows of [`BT`] share terms, so the transform is written as slices,
/// scalings and additions (6 scalings and 12 additions or subtractions per
/// six taps) rather than a `[6, 6]` product, which tract splits into six
/// small products with packing.
fn input_1d(g: &mut GraphBuilder, x: &str, tile_axis: i64, tiles: i64) -> String {
    // Taps 0..3 of tile i are phases 0..3 of block i; taps 4, 5 are phases
    // 0, 1 of block i + 1.
    let phase = |g: &mut GraphBuilder, p: i64, first: i64| {
        let s = g.slice(x, 0, p, p + 1);
        g.slice(&s, tile_axis, first, first + tiles)
    };
    let d = [
        phase(g, 0, 0),
        phase(g, 1, 0),
        phase(g, 2, 0),
        phase(g, 3, 0),
        phase(g, 0, 1),
        phase(g, 1, 1),
    ];
    let scaled = |g: &mut GraphBuilder, v: f32, t: &str| {
        let c = g.f32_fill("wino4_k", &[1], v);
        g.mul(t, &c)
    };
    let (d1x4, d2x4) = (scaled(g, 4.0, &d[1]), scaled(g, 4.0, &d[2]));
    let (d0x4, d2x5) = (scaled(g, 4.0, &d[0]), scaled(g, 5.0, &d[2]));
    let d3x5 = scaled(g, 5.0, &d[3]);
    // v1, v2 = (d4 - 4 d2) -+ (4 d1 - d3)
    let p = g.sub(&d[4], &d2x4);
    let q = g.sub(&d1x4, &d[3]);
    // v3, v4 = (d4 - d2) -+ 2 (d1 - d3)
    let r = g.sub(&d[4], &d[2]);
    let d13 = g.sub(&d[1], &d[3]);
    let s = scaled(g, 2.0, &d13);
    // v0 = 4 d0 - 5 d2 + d4, v5 = 4 d1 - 5 d3 + d5
    let v0 = g.sub(&d0x4, &d2x5);
    let v0 = g.add(&v0, &d[4]);
    let v5 = g.sub(&d1x4, &d3x5);
    let v5 = g.add(&v5, &d[5]);
    let v = [
        v0,
        g.sub(&p, &q),
        g.add(&p, &q),
        g.sub(&r, &s),
        g.add(&r, &s),
        v5,
    ];
    let refs: Vec<&str> = v.iter().map(String::as_str).collect();
    g.concat(&refs, 0)
}

/// Emits `conv` in the Winograd F(4x4, 3x3) form; returns the
/// `[N, K, H, W]` output. Its shape must tile exactly
/// ([`ConvShape::tiles_exactly_f4`]).
pub fn conv3x3_f4(g: &mut GraphBuilder, conv: &Conv3x3<'_>) -> String {
    assert!(
        conv.shape.tiles_exactly_f4(),
        "Winograd F(4x4,3x3) needs H, W multiples of 4"
    );
    let [n, c, k, th, tw] = conv.shape.graph_dims(4);

    // 1. Pad by 1 before and 3 after (the padded axis is then whole blocks
    //    of 4; the last block's phases 2 and 3 are never read), transform
    //    along the width, then along the height.
    let pads = g.i64_const("pads", &[0, 0, 1, 1, 0, 0, 3, 3]);
    let xp = g.node("Pad", &[conv.x, &pads], &[]); // [N, C, 4th+4, 4tw+4]
    let xc = g.reshape(&xp, &[n, c, 4 * th + 4, tw + 1, 4]);
    let xc = g.transpose(&xc, &[4, 0, 1, 2, 3]); // [4, N, C, H+4, tw+1]
    let xc = input_1d(g, &xc, 4, tw); // [6, N, C, H+4, tw]
    let xr = g.reshape(&xc, &[6, n, c, th + 1, 4, tw]);
    let xr = g.transpose(&xr, &[4, 0, 1, 2, 3, 5]); // [4, 6, N, C, th+1, tw]
    let v = input_1d(g, &xr, 4, th); // [6, 6, N, C, th, tw]
    let v = g.transpose(&v, &[0, 1, 3, 2, 4, 5]); // [6, 6, C, N, th, tw]
    let v = g.reshape(&v, &[36, c, -1]);

    // 2. Per-frequency products with the transformed filters.
    let u = transform_filters_f4(conv.weight, k as usize, c as usize);
    let u = g.f32_const(
        &format!("{}_wino4_u", conv.name),
        &[36, k as usize, c as usize],
        &u,
    );
    let m = g.matmul(&u, &v); // [36, K, N*P]

    // 3. Output transform, tiles back to pixels, bias.
    output_transform(
        g,
        &m,
        &AT,
        conv.bias,
        [k, th, tw],
        &format!("{}_wino4", conv.name),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::winograd::tests::run;
    use crate::winograd::{single_conv_graph, ConvTiling};

    /// `U = G g G^T` is exact for these matrices: `A^T [(G g G^T) . (B^T d B)] A`
    /// equals the 3x3 correlation of one 6x6 tile, in f64.
    #[test]
    fn transforms_reproduce_a_correlation_in_f64() {
        let d: Vec<f64> = (0..36).map(|i| ((i * 7 % 11) as f64) - 5.0).collect();
        let gk: Vec<f64> = (0..9).map(|i| ((i * 5 % 7) as f64) - 3.0).collect();
        let mul = |a: &[f64], ar: usize, ac: usize, b: &[f64], bc: usize| -> Vec<f64> {
            let mut out = vec![0.0; ar * bc];
            for i in 0..ar {
                for j in 0..bc {
                    out[i * bc + j] = (0..ac).map(|t| a[i * ac + t] * b[t * bc + j]).sum();
                }
            }
            out
        };
        let tr = |a: &[f64], r: usize, c: usize| -> Vec<f64> {
            (0..c * r).map(|i| a[(i % r) * c + i / r]).collect()
        };
        let bt: Vec<f64> = BT.iter().flatten().copied().collect();
        let gm: Vec<f64> = G.iter().flatten().copied().collect();
        let at: Vec<f64> = AT.iter().flatten().copied().collect();
        let u = mul(&mul(&gm, 6, 3, &gk, 3), 6, 3, &tr(&gm, 6, 3), 6);
        let v = mul(&mul(&bt, 6, 6, &d, 6), 6, 6, &tr(&bt, 6, 6), 6);
        let m: Vec<f64> = u.iter().zip(&v).map(|(a, b)| a * b).collect();
        let y = mul(&mul(&at, 4, 6, &m, 6), 4, 6, &tr(&at, 4, 6), 4);
        for r in 0..4 {
            for s in 0..4 {
                let want: f64 = (0..3)
                    .flat_map(|i| (0..3).map(move |j| (i, j)))
                    .map(|(i, j)| d[(r + i) * 6 + s + j] * gk[i * 3 + j])
                    .sum();
                assert!(
                    (y[r * 4 + s] - want).abs() < 1e-9,
                    "({r},{s}): {} vs {want}",
                    y[r * 4 + s]
                );
            }
        }
    }

    /// Direct `Conv` and the F(4x4, 3x3) form agree on random data, batch > 1,
    /// non-square, channel counts that differ; the error is of the order of
    /// F(2x2, 3x3)'s at the network's channel counts.
    #[test]
    fn f4_matches_direct_convolution() {
        for (batch, s) in [
            (
                2,
                ConvShape {
                    in_channels: 5,
                    out_channels: 7,
                    height_px: 8,
                    width_px: 12,
                },
            ),
            (
                1,
                ConvShape {
                    in_channels: 256,
                    out_channels: 16,
                    height_px: 16,
                    width_px: 16,
                },
            ),
        ] {
            let w = crate::weights::seeded_values(1, s.out_channels * s.in_channels * 9);
            let b = crate::weights::seeded_values(2, s.out_channels);
            let xs = [batch, s.in_channels, s.height_px, s.width_px];
            let x = crate::weights::seeded_values(3, xs.iter().product());
            let build = |t| single_conv_graph(s, batch, &w, &b, t, false);
            let direct = run(build(ConvTiling::Direct), &x, &xs);
            let f4 = run(build(ConvTiling::F4), &x, &xs);
            let f2 = run(build(ConvTiling::F2), &x, &xs);
            let err = |y: &[f32]| {
                direct
                    .iter()
                    .zip(y)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max)
            };
            let range = direct.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(range > 0.5, "output range {range}");
            let (e4, e2) = (err(&f4), err(&f2));
            assert!(
                e4 < 2e-5 * range,
                "{s:?}: max |direct - F4| = {e4} (range {range}, F2 {e2})"
            );
        }
    }

    #[test]
    fn filter_transform_of_a_centre_tap_is_the_outer_product_of_g_columns() {
        let mut w = vec![0.0f32; 9];
        w[4] = 1.0;
        let u = transform_filters_f4(&w, 1, 1);
        let col: Vec<f64> = G.iter().map(|r| r[1]).collect();
        for k in 0..6 {
            for l in 0..6 {
                assert_eq!(u[k * 6 + l], (col[k] * col[l]) as f32);
            }
        }
    }
}
