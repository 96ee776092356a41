//! The NEAT perception stage on tract: encoder once per frame, field once on the
//! concatenated plan + light query set, decoding as the official `plan`.
//!
//! # Plan passes and batching
//! The official `plan` runs `plan_iters` passes of the field on the plan grid,
//! adding the final attention iteration's offsets to the grid after each pass,
//! and then decodes the light grid in a separate call on the fresh light grid.
//! The field treats every query independently (per-query attention, per-point
//! 1x1 convolutions, batch norm in eval mode), so the light logits do not depend
//! on which plan points share the call. We therefore batch the light grid with
//! the **first** pass (`Q = plan + light`, one field call) and run passes 2..N on
//! the plan grid alone with a second plan fixed at `Q = plan`. The light
//! occupancy is exactly what the official separate call computes (up to the
//! summation order tract picks for a different `Q`, checked by the golden test).
//! As in the official code, the red-light count is 0 when `red_light_mult >= 1`.
//!
//! # Warm start
//! The official agent keeps its plan grid across frames and `plan` adds the
//! offsets to it in place, so each frame's plan queries start from the previous
//! frame's refined points. [`PlanStart::Warm`] reproduces that (the runtime's
//! default; call [`Perception::reset`] on engage); [`PlanStart::Fresh`] starts
//! every frame from the official grid (what `neat-rt infer` does).
//!
//! # Determinism
//! Plans are built once with a fixed executor (`threads`), inputs live in
//! preallocated tensors and no graph work happens per frame, so the same inputs
//! give bit-identical outputs across runs and processes on the same machine.
//! What can change the bits: the CPU instruction set (tract picks AVX-512, AVX2+FMA
//! or SSE kernels at run time, with different tile shapes and fused multiply-adds)
//! and the thread count (kernel and split choices may depend on the executor);
//! the tract version. Results across those stay within float rounding
//! (the golden test bounds them at 1e-4).
//!
//! # Encoder modes
//! With a model directory that holds the split encoder graphs, the encoder
//! runs as per-camera trunks on `threads` persistent worker threads
//! ([`crate::encoder_par`], [`EncoderMode::Split`]); for older exports
//! `encoder.onnx` runs as one graph ([`EncoderMode::Whole`]). The split form
//! pays even with one worker: tract runs a one-image convolution with lazy
//! im2col, where the three-image batch of `encoder.onnx` materialises it
//! (measured 1.15x faster encoder at one thread here).
//! The trunks run in the export's own conv form, or in the forms a valid
//! `tuning.json` names ([`Perception::load_tuned`], [`crate::tuning`]).
//! [`Perception::load_with_encoder`] picks a mode explicitly. Both give the same
//! features within 1e-5 (tested; bit-identical with tract 0.23 here) and the
//! split path is bit-identical run to run.

use crate::error::PerceptionError;
use crate::graph::{
    build_plan, build_split_plans, out_slice, slice_mut, spawn, write_queries, zeros, Graph,
    VerifiedGraphs,
};
pub use crate::output::{FieldMaps, PerceptionOutput, RawOutputs, StageTimings};
use crate::preprocess::crop_into;
use crate::source::CameraFrame;
use crate::tuning::{self, TrunkChoice, TuningLookup, TuningReport};
use neat_models::contract::{
    GraphContract, ENCODER_FILE, FIELD_FILE, IMAGES, OCCUPANCY, OFFSETS, QUERIES, TARGET_POINT,
    VELOCITY,
};
use neat_models::contract::{ENCODER_FUSION_FILE, MANIFEST_FILE};
use neat_models::decode;
use neat_models::grid::{light_grid, plan_grid, Query};
use neat_models::{Manifest, ManifestError, ModelContract, NeatConfig};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tract_linalg::multithread::Executor;
use tract_onnx::prelude::*;

mod load;
pub(crate) use load::checked_contract;

/// Where each frame's plan queries start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanStart {
    /// From the official plan grid every frame.
    Fresh,
    /// From the previous frame's refined grid (official agent behaviour).
    Warm,
}

/// Options fixed when a [`Perception`] is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PerceptionOptions {
    /// Threads of tract's matrix-multiply executor (1 = single-threaded).
    pub threads: usize,
    /// Plan-grid start policy.
    pub plan_start: PlanStart,
}

impl Default for PerceptionOptions {
    fn default() -> Self {
        Self {
            threads: 1,
            plan_start: PlanStart::Warm,
        }
    }
}

/// How the encoder runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncoderMode {
    /// [`EncoderMode::Split`] when the model directory holds the split
    /// encoder graphs, else [`EncoderMode::Whole`].
    Auto,
    /// `encoder.onnx`: all image slots as one batch on the `threads`-thread executor.
    Whole,
    /// Per-camera trunk heads and tails on `threads` persistent worker threads
    /// (single-thread executors), then the fusion graph on the calling thread
    /// ([`crate::encoder_par`]). Needs the split graphs in the model directory.
    Split,
}

enum Encoder {
    Whole(Graph),
    Split(crate::encoder_par::ParallelEncoder),
}

/// The field outputs the per-frame plans compute. The attention weights are a
/// visualisation output: asking tract for them in the contract layout
/// (`[1, T, Q]`) makes its optimiser carry the final transpose back through
/// the softmax, which then reduces over a strided axis on tract's slow path
/// (measured 5 ms per softmax at Q = 517, against 0.2 ms on the trailing axis).
/// [`Perception::field_maps`] builds a separate plan with all outputs on first use.
const HOT_FIELD_OUTPUTS: &[&str] = &[OCCUPANCY, OFFSETS];

/// NEAT perception on tract. Build once per model; call [`Perception::run`] per frame.
pub struct Perception {
    cfg: NeatConfig,
    manifest: Manifest,
    /// The I/O contract derived from `cfg` (checked against the manifest and the graphs).
    contract: ModelContract,
    dir: PathBuf,
    options: PerceptionOptions,
    encoder: Encoder,
    /// Field fixed at `Q = plan + light`.
    field_full: Graph,
    /// Field fixed at `Q = plan` for passes 2..plan_iters (None when plan_iters == 1).
    field_plan: Option<Graph>,
    /// Parsed field graph, kept to build the all-outputs plan for `field_maps`.
    field_model: InferenceModel,
    /// Field with all contract outputs (attention included) at `Q = plan + light`,
    /// built on the first `field_maps` call that asks for attention.
    field_viz: Option<Graph>,
    executor: Executor,
    images: Arc<Tensor>,
    velocity: Arc<Tensor>,
    target: Arc<Tensor>,
    queries_full: Arc<Tensor>,
    queries_plan: Arc<Tensor>,
    features: Option<TValue>,
    fresh_plan: Vec<Query>,
    plan: Vec<Query>,
    raw: RawOutputs,
    /// Whether the image history holds a frame (seq_len > 1).
    history_filled: bool,
    last_target_m: [f32; 2],
    last_speed_mps: f32,
    tuning: TuningReport,
}

impl Perception {
    /// The tuning in use: whether a `tuning.json` applied, why not, and the
    /// trunk forms the split encoder runs.
    pub fn tuning(&self) -> &TuningReport {
        &self.tuning
    }

    /// The network configuration from the manifest.
    pub fn config(&self) -> &NeatConfig {
        &self.cfg
    }

    /// The verified manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The model directory.
    pub fn model_dir(&self) -> &Path {
        &self.dir
    }

    /// The options the plans were built with.
    pub fn options(&self) -> PerceptionOptions {
        self.options
    }

    /// How the encoder runs ([`EncoderMode::Whole`] or [`EncoderMode::Split`], never `Auto`).
    pub fn encoder_mode(&self) -> EncoderMode {
        match self.encoder {
            Encoder::Whole(_) => EncoderMode::Whole,
            Encoder::Split(_) => EncoderMode::Split,
        }
    }

    /// Worker threads of the split encoder (0 for the whole-graph encoder).
    pub fn encoder_workers(&self) -> usize {
        match &self.encoder {
            Encoder::Whole(_) => 0,
            Encoder::Split(enc) => enc.workers(),
        }
    }

    /// The matrix-product kernels tract runs in each per-frame plan (encoder
    /// graphs, then the field at every query count), for reports that name
    /// the machine.
    pub fn kernel_uses(&self) -> Vec<crate::kernels::KernelUse> {
        let mut uses = match &self.encoder {
            Encoder::Whole(g) => crate::kernels::kernel_uses(ENCODER_FILE, g.model()),
            Encoder::Split(enc) => enc.kernel_uses(),
        };
        uses.extend(crate::kernels::kernel_uses(
            FIELD_FILE,
            self.field_full.model(),
        ));
        if let Some(g) = &self.field_plan {
            uses.extend(crate::kernels::kernel_uses(FIELD_FILE, g.model()));
        }
        uses
    }

    /// Changes the plan-start policy (takes effect on the next frame).
    pub fn set_plan_start(&mut self, plan_start: PlanStart) {
        self.options.plan_start = plan_start;
    }

    /// Forgets the warm-started plan grid and the image history (call on engage).
    pub fn reset(&mut self) {
        self.plan.copy_from_slice(&self.fresh_plan);
        self.history_filled = false;
    }

    /// The current plan grid (refined by the last frame).
    pub fn plan_grid(&self) -> &[Query] {
        &self.plan
    }

    /// The encoder's `features` of the last frame (`[tokens][n_embd]`), `None` before the first.
    pub fn features(&self) -> Option<&[f32]> {
        self.features
            .as_ref()
            .and_then(|t| t.try_as_plain_ram().ok())
            .and_then(|v| v.as_slice::<f32>().ok())
    }

    /// Raw outputs of the last frame.
    pub fn raw(&self) -> &RawOutputs {
        &self.raw
    }

    /// The cropped encoder input of the last frame, `[S][3][crop][crop]`, 0..255.
    pub fn encoder_images(&self) -> &[f32] {
        // f32 by construction.
        // SAFETY: created by `zeros` as a plain host f32 tensor.
        unsafe { self.images.as_slice_unchecked::<f32>() }
    }

    /// Runs one frame: preprocess, encoder, field passes, decode.
    pub fn run(&mut self, frame: &CameraFrame) -> Result<PerceptionOutput, PerceptionError> {
        check_finite("speed_mps", frame.speed_mps)?;
        check_finite("target_point_m.x", frame.target_point_m[0])?;
        check_finite("target_point_m.y", frame.target_point_m[1])?;

        let t0 = Instant::now();
        self.preprocess(frame)?;
        slice_mut(&mut self.velocity)[0] = frame.speed_mps;
        slice_mut(&mut self.target).copy_from_slice(&frame.target_point_m);
        self.last_target_m = frame.target_point_m;
        self.last_speed_mps = frame.speed_mps;
        let t1 = Instant::now();

        let features = match &mut self.encoder {
            Encoder::Whole(graph) => {
                let mut enc_out = graph.run(
                    "encoder",
                    tvec![
                        TValue::from_const(self.images.clone()),
                        TValue::from_const(self.velocity.clone()),
                    ],
                )?;
                if enc_out.is_empty() {
                    return Err(PerceptionError::run("encoder", "no output"));
                }
                enc_out.swap_remove(0)
            }
            Encoder::Split(enc) => {
                // SAFETY: created by `zeros` as a plain host f32 tensor.
                let images = unsafe { self.images.as_slice_unchecked::<f32>() };
                enc.run(images, &self.velocity)?
            }
        };
        self.features = Some(features.clone());
        let t2 = Instant::now();

        if self.options.plan_start == PlanStart::Fresh {
            self.plan.copy_from_slice(&self.fresh_plan);
        }
        let mut field_time = Duration::ZERO;
        let mut decode_time = Duration::ZERO;
        let q_plan = self.raw.q_plan;
        let q_full = q_plan + self.raw.q_light;
        let k = self.cfg.num_class;
        let mut red_light_count = 0;
        for pass in 0..self.cfg.plan_iters {
            let f0 = Instant::now();
            let (outs, q_total) = if pass == 0 {
                write_queries(
                    &mut slice_mut(&mut self.queries_full)[..3 * q_plan],
                    &self.plan,
                );
                let outs = run_field(
                    &mut self.field_full,
                    &features,
                    &self.target,
                    &self.queries_full,
                )?;
                (outs, q_full)
            } else {
                write_queries(slice_mut(&mut self.queries_plan), &self.plan);
                // Built whenever plan_iters > 1.
                let graph = self
                    .field_plan
                    .as_mut()
                    .ok_or_else(|| PerceptionError::run("field", "plan-only field missing"))?;
                let outs = run_field(graph, &features, &self.target, &self.queries_plan)?;
                (outs, q_plan)
            };
            let f1 = Instant::now();
            field_time += f1 - f0;

            let occ = out_slice(&outs, 0, "field", k * q_total)?;
            let off = out_slice(&outs, 1, "field", 2 * q_total)?;
            decode::apply_plan_offsets(&mut self.plan, off, q_total)?;
            if pass == 0 {
                if self.cfg.controller.red_light_mult < 1.0 {
                    red_light_count = decode::red_light_count(
                        occ,
                        k,
                        q_total,
                        q_plan..q_full,
                        self.cfg.red_light_class,
                    )?;
                }
                for c in 0..k {
                    self.raw.light_occupancy[c * self.raw.q_light..(c + 1) * self.raw.q_light]
                        .copy_from_slice(&occ[c * q_total + q_plan..c * q_total + q_full]);
                }
            }
            if pass + 1 == self.cfg.plan_iters {
                for c in 0..k {
                    self.raw.plan_occupancy[c * q_plan..(c + 1) * q_plan]
                        .copy_from_slice(&occ[c * q_total..c * q_total + q_plan]);
                }
                for a in 0..2 {
                    self.raw.plan_offsets[a * q_plan..(a + 1) * q_plan]
                        .copy_from_slice(&off[a * q_total..a * q_total + q_plan]);
                }
            }
            decode_time += f1.elapsed();
        }
        let d0 = Instant::now();
        let plan_means_m = decode::plan_means_m(&self.plan, &self.cfg);
        let waypoints_m = decode::waypoints_m(&self.plan, &self.cfg);
        decode_time += d0.elapsed();

        Ok(PerceptionOutput {
            waypoints_m,
            plan_means_m,
            red_light_count,
            red_light: red_light_count > 0,
            timings: StageTimings {
                preprocess: t1 - t0,
                encoder: t2 - t1,
                field: field_time,
                decode: decode_time,
            },
        })
    }

    fn preprocess(&mut self, frame: &CameraFrame) -> Result<(), PerceptionError> {
        let crop = self.cfg.crop_px;
        let plane = 3 * (crop as usize) * (crop as usize);
        let cams = self.cfg.num_camera;
        let seq = self.cfg.seq_len;
        let data = slice_mut(&mut self.images);
        // Slot layout (official): for each time step oldest first, front, left, right.
        if seq > 1 && self.history_filled {
            data.copy_within(cams * plane.., 0);
        }
        let newest = (seq - 1) * cams * plane;
        let cameras: [(&image::RgbImage, &str); 3] = [
            (&frame.front, "front camera"),
            (&frame.left, "left camera"),
            (&frame.right, "right camera"),
        ];
        for (c, (img, name)) in cameras.iter().take(cams).enumerate() {
            let at = newest + c * plane;
            crop_into(img, crop, name, &mut data[at..at + plane])?;
        }
        if seq > 1 && !self.history_filled {
            // First frame after a reset: every past slot holds the current frame.
            for s in 0..seq - 1 {
                data.copy_within(newest..newest + cams * plane, s * cams * plane);
            }
        }
        self.history_filled = true;
        Ok(())
    }

    /// Runs the field on the last frame's features and target point for any
    /// query list, in chunks of the plan's fixed `Q` (last chunk padded).
    /// Not for the real-time path: it allocates its outputs.
    pub fn field_maps(
        &mut self,
        queries: &[Query],
        with_attention: bool,
    ) -> Result<FieldMaps, PerceptionError> {
        let features = self
            .features
            .clone()
            .ok_or_else(|| PerceptionError::run("field", "no frame has been run yet"))?;
        let chunk = self.raw.q_plan + self.raw.q_light;
        let n = queries.len();
        let k = self.cfg.num_class;
        let tokens = self.cfg.num_tokens();
        let mut maps = FieldMaps {
            occupancy: vec![0.0; k * n],
            offsets: vec![0.0; 2 * n],
            attention: with_attention.then(|| vec![0.0; tokens * n]),
        };
        let saved: Vec<f32> = {
            // SAFETY: created by `zeros` as a plain host f32 tensor.
            unsafe { self.queries_full.as_slice_unchecked::<f32>() }.to_vec()
        };
        if with_attention && self.field_viz.is_none() {
            let path = self.dir.join(FIELD_FILE);
            let plan = build_plan(
                &self.field_model,
                &path,
                &self.contract.field,
                chunk,
                &self.executor,
                None,
            )?;
            self.field_viz = Some(spawn(&plan, &path)?);
        }
        for start in (0..n).step_by(chunk) {
            let len = chunk.min(n - start);
            {
                let dst = slice_mut(&mut self.queries_full);
                write_queries(&mut dst[..3 * len], &queries[start..start + len]);
                for q in len..chunk {
                    dst[3 * q..3 * q + 3].copy_from_slice(&queries[start]);
                }
            }
            // Occupancy and offsets from the per-frame plan (bit-identical to
            // `run`'s outputs); attention from the all-outputs plan.
            let inputs = || {
                tvec![
                    features.clone(),
                    TValue::from_const(self.target.clone()),
                    TValue::from_const(self.queries_full.clone()),
                ]
            };
            let outs = self.field_full.run("field", inputs())?;
            let occ = out_slice(&outs, 0, "field", k * chunk)?;
            let off = out_slice(&outs, 1, "field", 2 * chunk)?;
            for c in 0..k {
                maps.occupancy[c * n + start..c * n + start + len]
                    .copy_from_slice(&occ[c * chunk..c * chunk + len]);
            }
            for a in 0..2 {
                maps.offsets[a * n + start..a * n + start + len]
                    .copy_from_slice(&off[a * chunk..a * chunk + len]);
            }
            if let (Some(att), Some(viz)) = (maps.attention.as_mut(), self.field_viz.as_mut()) {
                let outs = viz.run("field", inputs())?;
                let src = out_slice(&outs, 2, "field", tokens * chunk)?;
                for tok in 0..tokens {
                    att[tok * n + start..tok * n + start + len]
                        .copy_from_slice(&src[tok * chunk..tok * chunk + len]);
                }
            }
        }
        slice_mut(&mut self.queries_full).copy_from_slice(&saved);
        Ok(maps)
    }

    /// Target point and speed of the last frame.
    pub fn last_inputs(&self) -> ([f32; 2], f32) {
        (self.last_target_m, self.last_speed_mps)
    }
}

/// One field pass: the encoder's tokens, the route target and a query list.
fn run_field(
    graph: &mut Graph,
    features: &TValue,
    target: &Arc<Tensor>,
    queries: &Arc<Tensor>,
) -> Result<TVec<TValue>, PerceptionError> {
    graph.run(
        "field",
        tvec![
            features.clone(),
            TValue::from_const(target.clone()),
            TValue::from_const(queries.clone()),
        ],
    )
}

fn check_finite(name: &'static str, value: f32) -> Result<(), PerceptionError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(PerceptionError::NonFinite { name, value })
    }
}
