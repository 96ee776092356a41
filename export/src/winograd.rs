//! Winograd F(2x2, 3x3) form of a 3x3, stride-1, pad-1 convolution, written
//! as plain ONNX ops so that any runtime executes it with its own kernels.
//!
//! ResNet-34's stride-1 3x3 convolutions are ~92% of the encoder's multiplies.
//! Winograd's minimal filtering computes each 2x2 output tile from a 4x4 input
//! tile with 16 multiplies per (input, output) channel pair instead of 36, so
//! the multiply count of those layers drops by 2.25x; what is added is
//! additions and layout copies (input and output transforms), and no im2col.
//! The transforms are memory-bound, so the form pays where activations are
//! small and channels many: in tract 0.23.10 on this machine (single thread,
//! one image, `examples/winograd_bench.rs`) it is 1.13x faster than the direct
//! `Conv` for `layer2` (128 ch, 32x32), 1.4x for `layer3` (256 ch, 16x16) and
//! 1.45x for `layer4` (512 ch, 8x8), and 0.7x for `layer1` (64 ch, 64x64,
//! where the per-frequency products have only 64 input channels); the encoder
//! uses it where it pays.
//!
//! With the transforms `B^T` (input), `G` (filter) and `A^T` (output) of
//! Lavin and Gray (2016), one output tile is `Y = A^T [(G g G^T) . (B^T d B)] A`.
//! The graph:
//! 1. pad the input by 1, then the separable input transform `B^T d B` as
//!    slices and additions over the even/odd column and row phases, each phase
//!    split moved to the outermost axis first so that every slice copies
//!    contiguous runs, giving `V[16, C, N * P]` (`P` = tiles per image);
//! 2. one matrix product per frequency with the exporter-transformed filters
//!    `U[16, K, C]` (computed here in f64): `M = U V`;
//! 3. the output transform `A^T m A` as one product with the 4x16 matrix
//!    `A^T (x) A^T`, the interleave of the 2x2 tiles back into `[N, K, H, W]`,
//!    and the bias.
//!
//! Numerics: every transform coefficient is 0, +-1 or +-1/2, so the extra
//! rounding is a few ulps per output, far below the 1e-4 golden tolerance
//! (the unit test below compares against a direct `Conv` node; the golden
//! tests cover the exported encoder).
//!
//! Hand-written because it is a graph rewrite of this exporter's own output:
//! no crate emits ONNX Winograd subgraphs.

use crate::onnx::GraphBuilder;

/// `G` (4x3): the filter transform of F(2x2, 3x3).
const G: [[f64; 3]; 4] = [
    [1.0, 0.0, 0.0],
    [0.5, 0.5, 0.5],
    [0.5, -0.5, 0.5],
    [0.0, 0.0, 1.0],
];

/// The shape of the activation a Winograd convolution is applied to (any batch size).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Input (= output) height, pixels; must be even.
    pub height_px: usize,
    /// Input (= output) width, pixels; must be even.
    pub width_px: usize,
}

impl ConvShape {
    /// Whether the F(2x2, 3x3) tiling covers this activation exactly.
    pub fn tiles_exactly(&self) -> bool {
        self.height_px.is_multiple_of(2) && self.width_px.is_multiple_of(2) && self.height_px > 0
    }
}

/// The transformed filters `U = G g G^T`, laid out `[4 (row freq), 4 (col freq), K, C]`.
/// `weight`: `[K, C, 3, 3]` row-major.
pub fn transform_filters(weight: &[f32], out_c: usize, in_c: usize) -> Vec<f32> {
    assert_eq!(weight.len(), out_c * in_c * 9, "3x3 filter bank size");
    let mut u = vec![0.0f32; 16 * out_c * in_c];
    for o in 0..out_c {
        for c in 0..in_c {
            let g = &weight[(o * in_c + c) * 9..(o * in_c + c) * 9 + 9];
            // t = G g  (4x3)
            let mut t = [[0.0f64; 3]; 4];
            for (i, row) in t.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = (0..3).map(|k| G[i][k] * g[k * 3 + j] as f64).sum();
                }
            }
            // U = t G^T  (4x4)
            for k in 0..4 {
                for l in 0..4 {
                    let v: f64 = (0..3).map(|j| t[k][j] * G[l][j]).sum();
                    u[((k * 4 + l) * out_c + o) * in_c + c] = v as f32;
                }
            }
        }
    }
    u
}

/// The 1-D input transform `B^T d` for a phase-first layout: `x` is
/// `[2 (phase), ..]` with the transformed axis split into (tile + 1) x phase and
/// the tile axis at `tile_axis`. Every slice is along the outer phase axis or a
/// contiguous range of tiles. Returns `[v0, v1, v2, v3]`, each `[1, ..]`.
fn input_1d_phase_first(g: &mut GraphBuilder, x: &str, tile_axis: i64, tiles: i64) -> [String; 4] {
    let even = g.slice(x, 0, 0, 1);
    let odd = g.slice(x, 0, 1, 2);
    let d0 = g.slice(&even, tile_axis, 0, tiles);
    let d2 = g.slice(&even, tile_axis, 1, tiles + 1);
    let d1 = g.slice(&odd, tile_axis, 0, tiles);
    let d3 = g.slice(&odd, tile_axis, 1, tiles + 1);
    [
        g.sub(&d0, &d2),
        g.add(&d1, &d2),
        g.sub(&d2, &d1),
        g.sub(&d1, &d3),
    ]
}

/// Emits `Conv(x, weight, bias)` for a 3x3 kernel, stride 1, pad 1, in the
/// Winograd F(2x2, 3x3) form. `x`: `[N, C, H, W]`; `weight`: `[K, C, 3, 3]`;
/// `bias`: `[K]`. Returns the `[N, K, H, W]` output. `shape` must tile exactly.
pub fn conv3x3(
    g: &mut GraphBuilder,
    x: &str,
    weight: &[f32],
    bias: &[f32],
    shape: ConvShape,
    name: &str,
) -> String {
    assert!(shape.tiles_exactly(), "Winograd F(2x2,3x3) needs even H, W");
    let ConvShape {
        in_channels: c,
        out_channels: k,
        height_px: h,
        width_px: w,
    } = shape;
    // `n = -1`: reshapes infer the batch, so one graph fragment serves any batch.
    let (n, c, k, th, tw) = (-1i64, c as i64, k as i64, (h / 2) as i64, (w / 2) as i64);

    // 1. Pad by 1 and transform along the width, then along the height.
    let pads = g.i64_const("pads", &[0, 0, 1, 1, 0, 0, 1, 1]);
    let xp = g.node("Pad", &[x, &pads], &[]); // [N, C, H+2, W+2]
                                              // Columns: [N, C, H+2, tw+1, 2] -> phase first [2, N, C, H+2, tw+1].
    let xc = g.reshape(&xp, &[n, c, 2 * th + 2, tw + 1, 2]);
    let xc = g.transpose(&xc, &[4, 0, 1, 2, 3]);
    let cols = input_1d_phase_first(g, &xc, 4, tw); // 4 x [1, N, C, H+2, tw]
    let xc = g.concat(&[&cols[0], &cols[1], &cols[2], &cols[3]], 0); // [4, N, C, H+2, tw]
                                                                     // Rows: [4, N, C, th+1, 2, tw] -> phase first [2, 4, N, C, th+1, tw].
    let xr = g.reshape(&xc, &[4, n, c, th + 1, 2, tw]);
    let xr = g.transpose(&xr, &[4, 0, 1, 2, 3, 5]);
    let rows = input_1d_phase_first(g, &xr, 4, th); // 4 x [1, 4, N, C, th, tw]
    let v = g.concat(&[&rows[0], &rows[1], &rows[2], &rows[3]], 0); // [4, 4, N, C, th, tw]
                                                                    // Channels before images: one [K, C] x [C, N*P] product per frequency
                                                                    // (a no-op move for one image).
    let v = g.transpose(&v, &[0, 1, 3, 2, 4, 5]); // [4, 4, C, N, th, tw]
    let v = g.reshape(&v, &[16, c, -1]);

    // 2. Per-frequency products with the transformed filters.
    let u = transform_filters(weight, k as usize, c as usize);
    let u = g.f32_const(&format!("{name}_wino_u"), &[16, k as usize, c as usize], &u);
    let m = g.matmul(&u, &v); // [16, K, N*P]

    // 3. Output transform as one product with `A^T (x) A^T` (4x16): it reads
    //    the 16 frequencies once, where slices and additions would read them
    //    eight times; then tiles back to pixels, and the bias.
    // Row `(r, s)`, column `(k, l)`: `A^T[r][k] * A^T[s][l]`.
    let at: Vec<f32> = AT
        .iter()
        .flat_map(|ar| AT.iter().map(move |as_| (ar, as_)))
        .flat_map(|(ar, as_)| {
            ar.iter()
                .flat_map(move |a| as_.iter().map(move |b| (a * b) as f32))
        })
        .collect();
    let at = g.f32_const(&format!("{name}_wino_at"), &[4, 16], &at);
    let m = g.reshape(&m, &[16, -1]);
    let y = g.matmul(&at, &m); // [4, K*N*P]
    let y = g.reshape(&y, &[2, 2, k, -1, th, tw]); // [r, s, K, N, th, tw]
    let y = g.transpose(&y, &[3, 2, 4, 0, 5, 1]); // [N, K, th, 2, tw, 2]
    let y = g.reshape(&y, &[n, k, 2 * th, 2 * tw]);
    let b = g.f32_const(&format!("{name}_wino_b"), &[1, k as usize, 1, 1], bias);
    g.add(&y, &b)
}

/// `A^T` (2x4): the output transform of F(2x2, 3x3).
const AT: [[f64; 4]; 2] = [[1.0, 1.0, 1.0, 0.0], [0.0, 1.0, -1.0, -1.0]];

/// A graph of one 3x3, stride-1, pad-1 convolution on `[batch, C, H, W]`
/// (input `x`, output `y`), direct or in the Winograd form, optionally
/// followed by a ReLU: the unit of comparison for the tests and
/// `examples/winograd_bench.rs`.
pub fn single_conv_graph(
    shape: ConvShape,
    batch: usize,
    weight: &[f32],
    bias: &[f32],
    winograd: bool,
    relu: bool,
) -> Vec<u8> {
    use crate::onnx::IoDim;
    let dims = |c: usize| -> Vec<IoDim> {
        [batch, c, shape.height_px, shape.width_px]
            .iter()
            .map(|&d| IoDim::Fixed(d))
            .collect()
    };
    let mut g = GraphBuilder::new();
    let x = g.input("x", &dims(shape.in_channels));
    let y = if winograd {
        conv3x3(&mut g, &x, weight, bias, shape, "c")
    } else {
        let w_shape = [shape.out_channels, shape.in_channels, 3, 3];
        g.conv2d("c", &x, weight, &w_shape, bias, 1, 1)
    };
    let y = if relu { g.relu(&y) } else { y };
    g.output(&y, "y", &dims(shape.out_channels));
    g.finish("single_conv", env!("CARGO_PKG_VERSION"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::prelude::*;

    /// Deterministic pseudo-random values in [-1, 1) (a 64-bit LCG; test data only).
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    fn run(bytes: Vec<u8>, x: &[f32], shape: &[usize]) -> Vec<f32> {
        let model = tract_onnx::onnx()
            .model_for_read(&mut bytes.as_slice())
            .unwrap()
            .into_optimized()
            .unwrap()
            .into_runnable()
            .unwrap();
        let t = Tensor::from_shape(shape, x).unwrap();
        let out = model.run(tvec!(t.into_tvalue())).unwrap();
        out[0]
            .try_as_plain_ram()
            .and_then(|v| v.as_slice::<f32>().map(|s| s.to_vec()))
            .unwrap()
    }

    /// Direct `Conv` and the Winograd form agree on random data, batch > 1,
    /// non-square, channel counts that differ.
    #[test]
    fn winograd_matches_direct_convolution() {
        let batch = 2;
        let s = ConvShape {
            in_channels: 5,
            out_channels: 7,
            height_px: 6,
            width_px: 10,
        };
        let w = values(s.out_channels * s.in_channels * 9, 1);
        let b = values(s.out_channels, 2);
        let xs = [batch, s.in_channels, s.height_px, s.width_px];
        let x = values(xs.iter().product(), 3);
        let build = |wino: bool| single_conv_graph(s, batch, &w, &b, wino, false);
        let direct = run(build(false), &x, &xs);
        let wino = run(build(true), &x, &xs);
        assert_eq!(direct.len(), wino.len());
        let max = direct
            .iter()
            .zip(&wino)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(max < 1e-5, "max |direct - winograd| = {max}");
        // The data is not trivially zero: outputs span a real range.
        let range = direct.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(range > 0.5, "output range {range}");
    }

    #[test]
    fn filter_transform_of_a_centre_tap_is_the_outer_product_of_g_columns() {
        // g = centre tap only: U = G[:,1] G[:,1]^T.
        let mut w = vec![0.0f32; 9];
        w[4] = 1.0;
        let u = transform_filters(&w, 1, 1);
        let col = [0.0, 0.5, -0.5, 0.0];
        for k in 0..4 {
            for l in 0..4 {
                assert_eq!(u[k * 4 + l], (col[k] * col[l]) as f32);
            }
        }
    }
}
