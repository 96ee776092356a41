//! Measuring which trunk forms are fastest on this machine (`neat-rt tune`).
//!
//! Per trunk stage of the split encoder (head: stem, `layer1`, `layer2`;
//! tail: `layer3`, `layer4`, pool), every conv form the manifest lists is
//! built as the engine builds it (single-thread executor, one camera) and
//! run on the same input, the candidates interleaved run by run so that a
//! burst of background load hits them all alike; the fastest median wins
//! per stage. Then whole frames (synthetic camera views) run at each thread
//! count in the chosen forms, in the export's own, and with the encoder as
//! one graph (`encoder.onnx`) instead of split, interleaved frame by frame:
//! the one-graph encoder runs at a thread count where it was the faster
//! ([`Tuning::whole_encoder_at`]); the thread advice and the report come
//! from the same frames.
//! Nothing here asserts a time; the result is a [`Tuning`] for
//! [`Tuning::save`].

use crate::engine::{EncoderMode, Perception, PerceptionOptions, PlanStart};
use crate::error::PerceptionError;
use crate::graph::{build_plan, parse_graph, tract_msg};
use crate::kernels::TRACT_VERSION;
use crate::source::{CameraFrame, FrameSource, SyntheticSource};
use crate::tuning::{
    model_sha256, CpuSignature, FrameCandidate, StageCandidate, Timing, Tuning, TUNING_FORMAT,
};
use neat_models::contract::{GraphContract, ENCODER_HEAD_FILE, ENCODER_TAIL_FILE};
use neat_models::Manifest;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;
use tract_linalg::multithread::Executor;
use tract_onnx::prelude::*;

/// How much `neat-rt tune` measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TuneOptions {
    /// Timed runs per trunk candidate, and timed frames per thread count
    /// (after one untimed warm-up run each).
    pub runs: usize,
    /// Thread counts tried for whole frames: `1..=max_threads`.
    pub max_threads: usize,
}

/// Largest [`TuneOptions::runs`].
pub const MAX_RUNS: usize = 10_000;
/// Largest [`TuneOptions::max_threads`] (as [`PerceptionOptions::threads`]).
pub const MAX_THREADS: usize = 64;

/// One trunk stage's candidate being measured.
struct Stage {
    form: String,
    file: String,
    state: TypedSimpleState,
    output: Vec<f32>,
    ms: Vec<f64>,
}

fn first_output(
    state: &mut TypedSimpleState,
    input: &Arc<Tensor>,
    file: &str,
) -> Result<(Arc<Tensor>, f64), PerceptionError> {
    let t0 = Instant::now();
    let mut outs = state
        .run(tvec![TValue::from_const(input.clone())])
        .map_err(|e| {
            PerceptionError::run("trunk candidate", format!("{file}: {}", tract_msg(e)))
        })?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    if outs.is_empty() {
        return Err(PerceptionError::run(
            "trunk candidate",
            format!("{file}: no output"),
        ));
    }
    Ok((outs.swap_remove(0).into_arc_tensor(), ms))
}

fn values(t: &Tensor) -> Vec<f32> {
    t.try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>())
        .map(<[f32]>::to_vec)
        .unwrap_or_default()
}

/// Times every listed form of trunk graph `trunk` on `input`; returns the
/// candidates fastest median first and the export's own form's output.
fn measure_stage(
    dir: &Path,
    manifest: &Manifest,
    trunk: &str,
    contract: &GraphContract,
    input: &Arc<Tensor>,
    runs: usize,
) -> Result<(Vec<StageCandidate>, Arc<Tensor>), PerceptionError> {
    let mut stages = Vec::new();
    let mut own_output = None;
    for (form, file) in manifest.trunk_forms(trunk) {
        let path = dir.join(&file);
        let bytes = manifest.read_graph(dir, &file)?;
        let model = parse_graph(&bytes, &path, contract)?;
        let plan = build_plan(&model, &path, contract, 0, &Executor::SingleThread, None)?;
        let mut state = plan.spawn().map_err(|e| PerceptionError::Load {
            file: path.display().to_string(),
            message: tract_msg(e),
        })?;
        // The untimed warm-up run also gives the output to compare.
        let (out, _) = first_output(&mut state, input, &file)?;
        own_output.get_or_insert_with(|| out.clone());
        stages.push(Stage {
            output: values(&out),
            form,
            file,
            state,
            ms: Vec::with_capacity(runs),
        });
    }
    let own_output = own_output.ok_or_else(|| PerceptionError::Unsupported {
        field: "encoder",
        value: "whole".into(),
        reason: "the model directory has no split encoder graphs: nothing to tune (re-export it)",
    })?;
    for run in 0..runs {
        // Rotate the order so that no candidate always runs first.
        let n = stages.len();
        for k in 0..n {
            let s = &mut stages[(run + k) % n];
            let (_, ms) = first_output(&mut s.state, input, &s.file)?;
            s.ms.push(ms);
        }
    }
    let reference = values(&own_output);
    let mut out: Vec<StageCandidate> = stages
        .into_iter()
        .map(|mut s| {
            let max_abs_diff = s
                .output
                .iter()
                .zip(&reference)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            StageCandidate {
                timing: Timing::of(&mut s.ms).unwrap_or(Timing {
                    runs: 0,
                    min_ms: 0.0,
                    median_ms: 0.0,
                    max_ms: 0.0,
                }),
                max_abs_diff,
                form: s.form,
                file: s.file,
            }
        })
        .collect();
    out.sort_by(|a, b| a.timing.median_ms.total_cmp(&b.timing.median_ms));
    Ok((out, own_output))
}

/// Times whole frames of `engines` interleaved (the order rotating frame by
/// frame) after one untimed warm-up frame each; one entry per engine, in
/// their order (`None` only when `runs` is 0).
fn time_frames(
    engines: &mut [Perception],
    runs: usize,
) -> Result<Vec<Option<Timing>>, PerceptionError> {
    let mut source = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let mut ms: Vec<Vec<f64>> = vec![Vec::with_capacity(runs); engines.len()];
    for i in 0..=runs {
        source.next_frame(&mut frame)?;
        let n = engines.len();
        for k in 0..n {
            let e = (i + k) % n;
            let t0 = Instant::now();
            engines[e].run(&frame)?;
            if i > 0 {
                ms[e].push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    Ok(ms.iter_mut().map(|m| Timing::of(m)).collect())
}

/// Measures the trunk forms and thread counts for the model in `dir` on
/// this machine (see the module docs); `progress` gets one line per step.
pub fn measure(
    dir: &Path,
    opts: TuneOptions,
    progress: &mut dyn FnMut(String),
) -> Result<Tuning, PerceptionError> {
    if !(1..=MAX_RUNS).contains(&opts.runs) {
        return Err(PerceptionError::Unsupported {
            field: "runs",
            value: opts.runs.to_string(),
            reason: "must be in 1..=10000 (MAX_RUNS)",
        });
    }
    if !(1..=MAX_THREADS).contains(&opts.max_threads) {
        return Err(PerceptionError::Unsupported {
            field: "threads",
            value: opts.max_threads.to_string(),
            reason: "must be in 1..=64 (MAX_THREADS)",
        });
    }
    let manifest = Manifest::load_verified(dir)?;
    let model_sha256 = model_sha256(dir)?;
    let contract = crate::engine::checked_contract(dir, &manifest)?;
    let split = match (&contract.split_encoder, manifest.has_split_encoder()) {
        (Some(s), true) => s.clone(),
        _ => return Err(PerceptionError::Unsupported {
            field: "encoder",
            value: "whole".into(),
            reason:
                "the model directory has no split encoder graphs: nothing to tune (re-export it)",
        }),
    };
    let crop = manifest.config.crop_px as usize;
    // A deterministic camera crop (0..255), the head's input.
    let pixels: Vec<f32> = (0..3 * crop * crop)
        .map(|i| ((i * 7 + i / 251) % 256) as f32)
        .collect();
    let camera = Tensor::from_shape(&[1, 3, crop, crop], &pixels)
        .map_err(|e| PerceptionError::run("trunk candidate", e))?;
    let camera = Arc::new(camera);
    // Each stage's candidates, reported as they are measured; the tail runs
    // on the head's output.
    let mut stage_report = |name, file, contract, input: &Arc<Tensor>| {
        let (candidates, out) = measure_stage(dir, &manifest, file, contract, input, opts.runs)?;
        for c in &candidates {
            progress(stage_line(name, c));
        }
        Ok::<_, PerceptionError>((candidates, out))
    };
    let (head_candidates, mid) = stage_report("head", ENCODER_HEAD_FILE, &split.head, &camera)?;
    let (tail_candidates, _) = stage_report("tail", ENCODER_TAIL_FILE, &split.tail, &mid)?;
    let head_form = head_candidates[0].form.clone();
    let tail_form = tail_candidates
        .first()
        .map_or_else(|| manifest.exporter.conv_form.clone(), |c| c.form.clone());
    let own = &manifest.exporter.conv_form;
    let same_as_own = head_form == *own && tail_form == *own;

    let mut frames = Vec::new();
    for threads in 1..=opts.max_threads {
        let options = PerceptionOptions {
            threads,
            plan_start: PlanStart::Warm,
        };
        // Tuned split, the one-graph encoder, and (where it differs) the
        // export's own split forms.
        let mut engines = vec![
            Perception::load_with_trunk_forms(dir, options, &head_form, &tail_form)?,
            Perception::load_with_encoder(dir, options, EncoderMode::Whole)?,
        ];
        if !same_as_own {
            engines.push(Perception::load_with_encoder(
                dir,
                options,
                EncoderMode::Split,
            )?);
        }
        let timings = time_frames(&mut engines, opts.runs)?;
        let (Some(tuned), Some(whole)) = (timings[0], timings[1]) else {
            continue;
        };
        let default = timings.get(2).copied().flatten().unwrap_or(tuned);
        progress(format!(
            "frame at {threads} thread(s): tuned median {:.1} ms, export's own forms {:.1} ms, encoder as one graph {:.1} ms",
            tuned.median_ms, default.median_ms, whole.median_ms
        ));
        frames.push(FrameCandidate {
            threads,
            tuned,
            default,
            whole,
        });
    }
    let threads = frames
        .iter()
        .min_by(|a, b| a.best().median_ms.total_cmp(&b.best().median_ms))
        .map_or(1, |f| f.threads);
    Ok(Tuning {
        format: TUNING_FORMAT,
        cpu: CpuSignature::detect(),
        tract_version: TRACT_VERSION.to_string(),
        model_sha256,
        head_form,
        tail_form,
        threads,
        head_candidates,
        tail_candidates,
        frames,
    })
}

fn stage_line(stage: &str, c: &StageCandidate) -> String {
    format!(
        "{stage} {:<9} min {:.1} / median {:.1} / max {:.1} ms ({} runs, max |diff| {:.1e})",
        c.form, c.timing.min_ms, c.timing.median_ms, c.timing.max_ms, c.timing.runs, c.max_abs_diff
    )
}
