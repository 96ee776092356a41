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
    /// `[N, C, K, tiles down, tiles across]` for output tiles of `tile_px`,
    /// as graph dimensions; `N = -1`: reshapes infer the batch, so one graph
    /// fragment serves any batch.
    pub(crate) fn graph_dims(&self, tile_px: usize) -> [i64; 5] {
        [
            -1,
            self.in_channels as i64,
            self.out_channels as i64,
            (self.height_px / tile_px) as i64,
            (self.width_px / tile_px) as i64,
        ]
    }

    /// Whether the F(2x2, 3x3) tiling covers this activation exactly.
    pub fn tiles_exactly(&self) -> bool {
        self.height_px.is_multiple_of(2) && self.width_px.is_multiple_of(2) && self.height_px > 0
    }
}

/// The transformed filters `U = G g G^T`, laid out `[4 (row freq), 4 (col freq), K, C]`.
/// `weight`: `[K, C, 3, 3]` row-major.
pub fn transform_filters(weight: &[f32], out_c: usize, in_c: usize) -> Vec<f32> {
    transform_filters_with(&G, weight, out_c, in_c)
}

/// `U = G g G^T` for a `T x 3` filter transform `G`, in f64, laid out
/// `[T (row freq), T (col freq), K, C]`. `weight`: `[K, C, 3, 3]` row-major.
pub(crate) fn transform_filters_with<const T: usize>(
    gm: &[[f64; 3]; T],
    weight: &[f32],
    out_c: usize,
    in_c: usize,
) -> Vec<f32> {
    assert_eq!(weight.len(), out_c * in_c * 9, "3x3 filter bank size");
    let mut u = vec![0.0f32; T * T * out_c * in_c];
    for o in 0..out_c {
        for c in 0..in_c {
            let g = &weight[(o * in_c + c) * 9..(o * in_c + c) * 9 + 9];
            // t = G g  (T x 3)
            let mut t = [[0.0f64; 3]; T];
            for (i, row) in t.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = (0..3).map(|k| gm[i][k] * g[k * 3 + j] as f64).sum();
                }
            }
            // U = t G^T  (T x T)
            for k in 0..T {
                for l in 0..T {
                    let v: f64 = (0..3).map(|j| t[k][j] * gm[l][j]).sum();
                    u[((k * T + l) * out_c + o) * in_c + c] = v as f32;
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

/// One 3x3, stride-1, pad-1 convolution `Conv(x, weight, bias)` to write in
/// a Winograd form: `x` `[N, C, H, W]` (a value of the graph), `weight`
/// `[K, C, 3, 3]` row-major, `bias` `[K]`; `name` prefixes its constants.
#[derive(Debug, Clone, Copy)]
pub struct Conv3x3<'a> {
    /// The input value.
    pub x: &'a str,
    /// The filters, `[K, C, 3, 3]`.
    pub weight: &'a [f32],
    /// The bias, `[K]`.
    pub bias: &'a [f32],
    /// The activation's shape.
    pub shape: ConvShape,
    /// Prefix of the constants' names.
    pub name: &'a str,
}

/// Emits `conv` in the Winograd F(2x2, 3x3) form; returns the `[N, K, H, W]`
/// output. Its shape must tile exactly ([`ConvShape::tiles_exactly`]).
pub fn conv3x3(g: &mut GraphBuilder, conv: &Conv3x3<'_>) -> String {
    let Conv3x3 {
        x,
        weight,
        bias,
        shape,
        name,
    } = *conv;
    assert!(shape.tiles_exactly(), "Winograd F(2x2,3x3) needs even H, W");
    let [n, c, k, th, tw] = shape.graph_dims(2);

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

    // 3. Output transform, tiles back to pixels, bias.
    output_transform(g, &m, &AT, bias, [k, th, tw], &format!("{name}_wino"))
}

/// The output transform `A^T m A` of `m` = `[T*T, K, N*P]` (`A^T`: `M x T`)
/// as one product with `A^T (x) A^T` (`M*M x T*T`): it reads the
/// frequencies once, where slices and additions would read them many times;
/// then the interleave of the `M x M` tiles back into `[N, K, M*th, M*tw]`,
/// and the bias. `ktt`: `[K, th, tw]`.
pub(crate) fn output_transform<const T: usize, const M: usize>(
    g: &mut GraphBuilder,
    m: &str,
    at: &[[f64; T]; M],
    bias: &[f32],
    ktt: [i64; 3],
    name: &str,
) -> String {
    let [k, th, tw] = ktt;
    // Row `(r, s)`, column `(k, l)`: `A^T[r][k] * A^T[s][l]`.
    let kron: Vec<f32> = at
        .iter()
        .flat_map(|ar| at.iter().map(move |as_| (ar, as_)))
        .flat_map(|(ar, as_)| {
            ar.iter()
                .flat_map(move |a| as_.iter().map(move |b| (a * b) as f32))
        })
        .collect();
    let (mi, ti) = (M as i64, T as i64);
    let kron = g.f32_const(&format!("{name}_at"), &[M * M, T * T], &kron);
    let m = g.reshape(m, &[ti * ti, -1]);
    let y = g.matmul(&kron, &m); // [M*M, K*N*P]
    let y = g.reshape(&y, &[mi, mi, k, -1, th, tw]); // [r, s, K, N, th, tw]
    let y = g.transpose(&y, &[3, 2, 4, 0, 5, 1]); // [N, K, th, M, tw, M]
    let y = g.reshape(&y, &[-1, k, mi * th, mi * tw]);
    let b = g.f32_const(&format!("{name}_b"), &[1, k as usize, 1, 1], bias);
    g.add(&y, &b)
}

/// `A^T` (2x4): the output transform of F(2x2, 3x3).
const AT: [[f64; 4]; 2] = [[1.0, 1.0, 1.0, 0.0], [0.0, 1.0, -1.0, -1.0]];

/// How [`single_conv_graph`] writes its convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConvTiling {
    /// One ONNX `Conv`.
    Direct,
    /// Winograd F(2x2, 3x3) ([`conv3x3`]).
    F2,
    /// Winograd F(4x4, 3x3) ([`crate::winograd4::conv3x3_f4`]).
    F4,
}

impl ConvTiling {
    /// Whether this tiling covers `shape` exactly (one `Conv` covers any).
    pub fn covers(self, shape: ConvShape) -> bool {
        match self {
            ConvTiling::Direct => true,
            ConvTiling::F2 => shape.tiles_exactly(),
            ConvTiling::F4 => shape.tiles_exactly_f4(),
        }
    }

    /// Emits `conv` in this form; returns the `[N, K, H, W]` output. A
    /// Winograd form needs a shape it covers ([`ConvTiling::covers`]).
    pub fn emit(self, g: &mut GraphBuilder, conv: &Conv3x3<'_>) -> String {
        match self {
            ConvTiling::Direct => {
                let s = conv.shape;
                let w_shape = [s.out_channels, s.in_channels, 3, 3];
                g.conv2d(conv.name, conv.x, conv.weight, &w_shape, conv.bias, 1, 1)
            }
            ConvTiling::F2 => conv3x3(g, conv),
            ConvTiling::F4 => crate::winograd4::conv3x3_f4(g, conv),
        }
    }
}

/// A graph of one 3x3, stride-1, pad-1 convolution on `[batch, C, H, W]`
/// (input `x`, output `y`), direct or in a Winograd form, optionally
/// followed by a ReLU: the unit of comparison for the tests and
/// `examples/winograd_bench.rs`.
pub fn single_conv_graph(
    shape: ConvShape,
    batch: usize,
    weight: &[f32],
    bias: &[f32],
    tiling: ConvTiling,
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
    let conv = Conv3x3 {
        x: &x,
        weight,
        bias,
        shape,
        name: "c",
    };
    let y = tiling.emit(&mut g, &conv);
    let y = if relu { g.relu(&y) } else { y };
    g.output(&y, "y", &dims(shape.out_channels));
    g.finish("single_conv", env!("CARGO_PKG_VERSION"))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use tract_onnx::prelude::*;

    fn values(n: usize, seed: u64) -> Vec<f32> {
        crate::weights::seeded_values(seed, n)
    }

    /// Runs a one-input graph through tract on `x` (`shape`), its first output.
    pub(crate) fn run(bytes: Vec<u8>, x: &[f32], shape: &[usize]) -> Vec<f32> {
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
        let build = |t| single_conv_graph(s, batch, &w, &b, t, false);
        let direct = run(build(ConvTiling::Direct), &x, &xs);
        let wino = run(build(ConvTiling::F2), &x, &xs);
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
