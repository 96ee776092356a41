//! The field graph: tokens, target point and BEV queries -> final-iteration
//! occupancy logits, offsets and attention weights, with the official
//! recurrent attention loop unrolled `attention_iters` times.
//!
//! The graph works points-major (`[1, Q, C]`), so every softmax is over the
//! trailing axis (tract's fast path), and transposes to the contract layout
//! (`[1, C, Q]`) at the very end. The first 1x1 conv of the 5-d point
//! `(x, y, t, x', y')` is computed as `W_p . query + (W_t . target + b)`: the
//! target is never broadcast per query and concatenated (a form tract 0.23.10
//! fails to optimise).
//!
//! Two forms compute the same function:
//! * [`FieldForm::Naive`]: the official structure literally: per CBN layer a
//!   gamma and a beta conv on the per-query conditioning feature (iteration 0:
//!   the mean token repeated for every query, as the official `repeat`), BN
//!   with running statistics, the attended feature `c = softmax(a) . tokens`
//!   per query. (Non-final occupancy branches are not built: they feed no
//!   contract output, and tract would prune them anyway.)
//! * [`FieldForm::Factored`] (default): gamma and beta are linear in `c`,
//!   and `c` is a softmax-weighted sum of the tokens, so
//!   `gamma = softmax(a) . (tokens W^T) + b`. The exporter folds the BN
//!   statistics into gamma/beta, merges gamma and beta of all CBN layers of a
//!   branch into one matrix, multiplies the tokens by it once per frame, and
//!   per query only forms the softmax-weighted sum. Iteration 0 conditions on
//!   the mean token, so its gamma/beta are one vector for all queries.
//!   Occupancy branches of non-final iterations feed no output and are not built.

use crate::encoder::BN_EPS;
use crate::onnx::{transpose2, Attr, GraphBuilder, IoDim};
use crate::weights::WeightSet;
use crate::ExportError;
use neat_models::contract::{
    ModelContract, ATTENTION, FEATURES, OCCUPANCY, OFFSETS, QUERIES, TARGET_POINT,
};
use neat_models::NeatConfig;

/// Which algebraic form of the field graph to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FieldForm {
    /// The official structure, op for op.
    Naive,
    /// Precomputed token projections, folded BN, merged gamma/beta (default).
    #[default]
    Factored,
}

crate::named::from_name!(FieldForm, "field form");

impl FieldForm {
    /// Every form, in the order a parse error lists them.
    pub const ALL: [Self; 2] = [Self::Naive, Self::Factored];

    /// The name used on the command line and in the manifest.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Naive => "naive",
            Self::Factored => "factored",
        }
    }
}

/// The decoder parameters in the shapes the graph needs (`[out, in]` matrices).
struct Dec<'a> {
    w: &'a WeightSet,
    hidden: usize,
    c_dim: usize,
}

impl Dec<'_> {
    fn get(&self, key: &str) -> Result<&[f32], ExportError> {
        Ok(&self.w.dec(key)?.data)
    }
}

/// Eval BatchNorm1d(affine=False) as `x * s + o`: `s = 1/sqrt(var + eps)`, `o = -mean * s` (f64).
fn bn_affine(mean: &[f32], var: &[f32]) -> (Vec<f64>, Vec<f64>) {
    let s: Vec<f64> = var
        .iter()
        .map(|v| 1.0 / (*v as f64 + BN_EPS).sqrt())
        .collect();
    let o = mean.iter().zip(&s).map(|(m, s)| -(*m as f64) * s).collect();
    (s, o)
}

/// CBN layer prefixes of one branch in order: `blocks.N.bn_0`, `blocks.N.bn_1`, ..., final.
fn cbn_layers(branch: &str, final_bn: &str, blocks: usize) -> Vec<String> {
    let mut v = Vec::new();
    for n in 0..blocks {
        v.push(format!("{branch}.{n}.bn_0"));
        v.push(format!("{branch}.{n}.bn_1"));
    }
    v.push(final_bn.to_string());
    v
}

/// How a CBN layer gets its gamma and beta.
enum Cond<'a> {
    /// Naive: the conditioning feature `c` (`[1, 1|Q, C]`).
    Feature(&'a str),
    /// Factored: `[1, 1|Q, L*2*H]` rows of folded gamma'/beta' for all layers of the branch.
    Merged(&'a str),
}

struct FieldBuilder<'a> {
    g: GraphBuilder,
    d: Dec<'a>,
    cfg: &'a NeatConfig,
}

impl FieldBuilder<'_> {
    fn mat(
        &mut self,
        name: &str,
        key: &str,
        out: usize,
        inp: usize,
    ) -> Result<String, ExportError> {
        let w = self.d.get(key)?;
        let wt = transpose2(w, out, inp);
        Ok(self.g.f32_const(name, &[inp, out], &wt))
    }

    /// One CBN layer (index `l` in its branch) applied to `x` `[1, Q, H]`.
    fn cbn(&mut self, x: &str, prefix: &str, l: usize, cond: &Cond) -> Result<String, ExportError> {
        let h = self.d.hidden;
        match cond {
            Cond::Feature(c) => {
                let cdim = self.d.c_dim;
                let gw = self.mat("gamma_w", &format!("{prefix}.conv_gamma.weight"), h, cdim)?;
                let gamma = self.g.matmul(c, &gw);
                let gb = self.d.get(&format!("{prefix}.conv_gamma.bias"))?.to_vec();
                let gb = self.g.f32_const("gamma_b", &[h], &gb);
                let gamma = self.g.add(&gamma, &gb);
                let bw = self.mat("beta_w", &format!("{prefix}.conv_beta.weight"), h, cdim)?;
                let beta = self.g.matmul(c, &bw);
                let bb = self.d.get(&format!("{prefix}.conv_beta.bias"))?.to_vec();
                let bb = self.g.f32_const("beta_b", &[h], &bb);
                let beta = self.g.add(&beta, &bb);
                let mean = self.d.get(&format!("{prefix}.bn.running_mean"))?.to_vec();
                let var = self.d.get(&format!("{prefix}.bn.running_var"))?;
                let (s, _) = bn_affine(&mean, var);
                let s: Vec<f32> = s.iter().map(|v| *v as f32).collect();
                let mean = self.g.f32_const("bn_mean", &[h], &mean);
                let s = self.g.f32_const("bn_invstd", &[h], &s);
                let net = self.g.sub(x, &mean);
                let net = self.g.mul(&net, &s);
                let net = self.g.mul(&gamma, &net);
                Ok(self.g.add(&net, &beta))
            }
            Cond::Merged(m) => {
                let start = (l * 2 * h) as i64;
                let gamma = self.g.slice(m, -1, start, start + h as i64);
                let beta = self.g.slice(m, -1, start + h as i64, start + 2 * h as i64);
                let net = self.g.mul(x, &gamma);
                Ok(self.g.add(&net, &beta))
            }
        }
    }

    fn conv1x1_nobias(&mut self, x: &str, key: &str) -> Result<String, ExportError> {
        let h = self.d.hidden;
        let w = self.mat("fc_w", key, h, h)?;
        Ok(self.g.matmul(x, &w))
    }

    /// One `ResnetBlockFC`: `x + fc_1(relu(bn_1(fc_0(relu(bn_0(x, c))), c)))`.
    fn block(
        &mut self,
        x: &str,
        prefix: &str,
        l0: usize,
        cond: &Cond,
    ) -> Result<String, ExportError> {
        let n = self.cbn(x, &format!("{prefix}.bn_0"), l0, cond)?;
        let n = self.g.relu(&n);
        let n = self.conv1x1_nobias(&n, &format!("{prefix}.fc_0.weight"))?;
        let n = self.cbn(&n, &format!("{prefix}.bn_1"), l0 + 1, cond)?;
        let n = self.g.relu(&n);
        let dx = self.conv1x1_nobias(&n, &format!("{prefix}.fc_1.weight"))?;
        Ok(self.g.add(x, &dx))
    }

    /// A branch (`blocks_att` + `bn_att` or `blocks` + `bn`) on `points`; returns relu(bn(net)).
    fn branch(
        &mut self,
        points: &str,
        branch: &str,
        final_bn: &str,
        cond: &Cond,
    ) -> Result<String, ExportError> {
        let mut net = points.to_string();
        for n in 0..self.cfg.onet_blocks {
            net = self.block(&net, &format!("{branch}.{n}"), 2 * n, cond)?;
        }
        let net = self.cbn(&net, final_bn, 2 * self.cfg.onet_blocks, cond)?;
        Ok(self.g.relu(&net))
    }

    fn head(&mut self, x: &str, prefix: &str, out: usize) -> Result<String, ExportError> {
        let h = self.d.hidden;
        let w = self.d.get(&format!("{prefix}.weight"))?.to_vec();
        let b = self.d.get(&format!("{prefix}.bias"))?.to_vec();
        Ok(self.g.linear(prefix, x, &w, out, h, Some(&b)))
    }

    /// Folded, merged gamma'/beta' rows of one branch: `([L*2*H, C] row-major, [L*2*H])`.
    fn merged(&self, branch: &str, final_bn: &str) -> Result<(Vec<f32>, Vec<f32>), ExportError> {
        let (h, c) = (self.d.hidden, self.d.c_dim);
        let layers = cbn_layers(branch, final_bn, self.cfg.onet_blocks);
        let mut m = Vec::with_capacity(layers.len() * 2 * h * c);
        let mut bias = Vec::with_capacity(layers.len() * 2 * h);
        for p in &layers {
            let gw = self.d.get(&format!("{p}.conv_gamma.weight"))?;
            let gb = self.d.get(&format!("{p}.conv_gamma.bias"))?;
            let bw = self.d.get(&format!("{p}.conv_beta.weight"))?;
            let bb = self.d.get(&format!("{p}.conv_beta.bias"))?;
            let (s, o) = bn_affine(
                self.d.get(&format!("{p}.bn.running_mean"))?,
                self.d.get(&format!("{p}.bn.running_var"))?,
            );
            // out = x * (s*gamma) + (o*gamma + beta), gamma = G c + bg, beta = B c + bb.
            for r in 0..h {
                for k in 0..c {
                    m.push((gw[r * c + k] as f64 * s[r]) as f32);
                }
            }
            for r in 0..h {
                for k in 0..c {
                    m.push((gw[r * c + k] as f64 * o[r] + bw[r * c + k] as f64) as f32);
                }
            }
            bias.extend((0..h).map(|r| (gb[r] as f64 * s[r]) as f32));
            bias.extend((0..h).map(|r| (gb[r] as f64 * o[r] + bb[r] as f64) as f32));
        }
        Ok((m, bias))
    }
}

/// Builds `field.onnx` for `cfg` in the chosen form from a validated weight set.
pub fn build_field(
    w: &WeightSet,
    cfg: &NeatConfig,
    form: FieldForm,
) -> Result<Vec<u8>, ExportError> {
    cfg.validate()?;
    let contract = ModelContract::for_config(cfg);
    let io = |specs: &[neat_models::TensorSpec], i: usize| -> Vec<IoDim> {
        specs[i].shape.iter().map(IoDim::from).collect()
    };
    let (h, c_dim, t) = (cfg.onet_hidden_size, cfg.n_embd, cfg.num_tokens());
    let mut b = FieldBuilder {
        g: GraphBuilder::new(),
        d: Dec {
            w,
            hidden: h,
            c_dim,
        },
        cfg,
    };
    let feats = b.g.input(FEATURES, &io(&contract.field.inputs, 0));
    let target = b.g.input(TARGET_POINT, &io(&contract.field.inputs, 1));
    let queries = b.g.input(QUERIES, &io(&contract.field.inputs, 2));

    // Target point: metres -> BEV pixels (official: t / resolution, y += offset).
    let res =
        b.g.f32_const("resolution", &[1], &[cfg.resolution_m_per_px]);
    let tpx = b.g.div(&target, &res);
    let off = b.g.f32_const("offset", &[2], &[0.0, cfg.offset_px]);
    let tpx = b.g.add(&tpx, &off); // [1, 2]

    // fc_p on (x, y, t, x', y') = W_p . query + (W_t . target + b).
    let fcp = b.d.get("fc_p.weight")?.to_vec(); // [H, 5]
    let wp: Vec<f32> = (0..h)
        .flat_map(|r| fcp[r * 5..r * 5 + 3].to_vec())
        .collect();
    let wt: Vec<f32> = (0..h)
        .flat_map(|r| fcp[r * 5 + 3..r * 5 + 5].to_vec())
        .collect();
    let pq = b.g.linear("fc_p_query", &queries, &wp, h, 3, None); // [1, Q, H]
    let fcb = b.d.get("fc_p.bias")?.to_vec();
    let pt = b.g.linear("fc_p_target", &tpx, &wt, h, 2, Some(&fcb)); // [1, H]
    let points = b.g.add(&pq, &pt);

    let c_mean = b.g.node(
        "ReduceMean",
        &[&feats],
        &[("axes", Attr::Ints(vec![1])), ("keepdims", Attr::Int(1))],
    ); // [1, 1, C]
    let iters = cfg.attention_iters;
    let (mut occ, mut offs, mut weights) = (String::new(), String::new(), String::new());

    match form {
        FieldForm::Naive => {
            // Official: the mean token repeated for every query, `[1, Q, C]`, so
            // iteration 0's gamma/beta convolutions run per query as in PyTorch.
            let qshape = b.g.node("Shape", &[&queries], &[]);
            let q2 = b.g.slice(&qshape, 0, 0, 2); // [1, Q]
            let cdim = b.g.i64_const("c_dim", &[c_dim as i64]);
            let shape = b.g.concat(&[&q2, &cdim], 0);
            let mut c = b.g.node("Expand", &[&c_mean, &shape], &[]);
            for i in 0..iters {
                let net = b.branch(&points, "blocks_att", "bn_att", &Cond::Feature(&c))?;
                let att = b.head(&net, "fc_att", t)?; // [1, Q, T]
                weights = b.g.softmax(&att, -1);
                c = b.g.matmul(&weights, &feats); // [1, Q, C]
                if i + 1 == iters {
                    let net = b.branch(&points, "blocks", "bn", &Cond::Feature(&c))?;
                    occ = b.head(&net, "fc_occ", cfg.num_class)?;
                    offs = b.head(&net, "fc_off", 2)?;
                }
            }
        }
        FieldForm::Factored => {
            let rows = (2 * cfg.onet_blocks + 1) * 2 * h;
            let (m_att, bias_att) = b.merged("blocks_att", "bn_att")?;
            let (m_occ, bias_occ) = b.merged("blocks", "bn")?;
            let m_att_t = transpose2(&m_att, rows, c_dim);
            let m_att_c = b.g.f32_const("cbn_att_w", &[c_dim, rows], &m_att_t);
            let bias_att = b.g.f32_const("cbn_att_b", &[rows], &bias_att);
            // Iteration 0: one gamma'/beta' vector for all queries.
            let v0 = b.g.matmul(&c_mean, &m_att_c);
            let v0 = b.g.add(&v0, &bias_att); // [1, 1, rows]
                                              // Token projections, once per frame: [1, T, rows].
            let p_att = if iters > 1 {
                Some(b.g.matmul(&feats, &m_att_c))
            } else {
                None
            };
            let m_occ_t = transpose2(&m_occ, rows, c_dim);
            let m_occ_c = b.g.f32_const("cbn_occ_w", &[c_dim, rows], &m_occ_t);
            let bias_occ = b.g.f32_const("cbn_occ_b", &[rows], &bias_occ);
            let p_occ = b.g.matmul(&feats, &m_occ_c);
            let mut cond = v0;
            for i in 0..iters {
                let net = b.branch(&points, "blocks_att", "bn_att", &Cond::Merged(&cond))?;
                let att = b.head(&net, "fc_att", t)?;
                weights = b.g.softmax(&att, -1); // [1, Q, T]
                if let (true, Some(p)) = (i + 1 < iters, &p_att) {
                    // Softmax weights sum to 1, so the bias is added once after the weighted sum.
                    let v = b.g.matmul(&weights, p);
                    cond = b.g.add(&v, &bias_att);
                } else {
                    let v = b.g.matmul(&weights, &p_occ);
                    let v = b.g.add(&v, &bias_occ);
                    let net = b.branch(&points, "blocks", "bn", &Cond::Merged(&v))?;
                    occ = b.head(&net, "fc_occ", cfg.num_class)?;
                    offs = b.head(&net, "fc_off", 2)?;
                }
            }
        }
    }
    // Points-major -> contract layout [1, C, Q].
    let occ = b.g.transpose(&occ, &[0, 2, 1]);
    let offs = b.g.transpose(&offs, &[0, 2, 1]);
    let weights = b.g.transpose(&weights, &[0, 2, 1]);
    let outs = &contract.field.outputs;
    b.g.output(&occ, OCCUPANCY, &io(outs, 0));
    b.g.output(&offs, OFFSETS, &io(outs, 1));
    b.g.output(&weights, ATTENTION, &io(outs, 2));
    Ok(b.g.finish("neat_field", env!("CARGO_PKG_VERSION")))
}
