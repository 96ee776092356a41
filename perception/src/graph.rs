//! Loading one graph of the contract into tract: parsed from the bytes the
//! manifest verified, checked against the contract derived from the config
//! (names, the graph's own declared input shapes, the optimised plan's
//! output shapes), optimised once with concrete shapes.

use crate::error::PerceptionError;
use crate::tuning::TrunkChoice;
use neat_models::contract::{Dim, GraphContract, ENCODER_FUSION_FILE};
use neat_models::grid::Query;
use neat_models::{Manifest, ModelContract, TensorSpec};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tract_linalg::multithread::Executor;
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;

/// An optimised, runnable graph.
pub(crate) type Plan = Arc<TypedSimplePlan>;

pub(crate) fn tract_msg(e: impl std::fmt::Display) -> String {
    format!("{e:#}")
}

/// One optimised graph with its reusable state.
pub(crate) struct Graph {
    state: TypedSimpleState,
}

impl Graph {
    /// The optimised model this graph runs.
    pub(crate) fn model(&self) -> &TypedModel {
        self.state.model()
    }

    pub(crate) fn run(
        &mut self,
        name: &'static str,
        inputs: TVec<TValue>,
    ) -> Result<TVec<TValue>, PerceptionError> {
        self.state
            .run(inputs)
            .map_err(|e| PerceptionError::run(name, e))
    }
}

fn contract_err(path: &Path, message: String) -> PerceptionError {
    PerceptionError::Contract {
        file: path.display().to_string(),
        message,
    }
}

fn shape_text(spec: &TensorSpec) -> String {
    let dims: Vec<String> = spec
        .shape
        .iter()
        .map(|d| match d {
            Dim::Fixed(n) => n.to_string(),
            Dim::Symbol(s) => s.clone(),
        })
        .collect();
    format!("[{}]", dims.join(", "))
}

/// Checks a graph input's declared shape (its ONNX value info) against the
/// contract: same rank, and every dimension the graph fixes equal to the
/// contract's; a symbolic contract dimension must be symbolic in the graph.
fn check_input_fact(
    path: &Path,
    spec: &TensorSpec,
    fact: &InferenceFact,
) -> Result<(), PerceptionError> {
    if fact.shape.is_open() {
        return Ok(());
    }
    let dims: Vec<Option<usize>> = fact
        .shape
        .dims()
        .map(|d| {
            d.concretize()
                .and_then(|d| d.as_i64())
                .and_then(|d| usize::try_from(d).ok())
        })
        .collect();
    let found = dims
        .iter()
        .map(|d| d.map_or("?".to_string(), |n| n.to_string()))
        .collect::<Vec<_>>()
        .join(", ");
    let mismatch = dims.len() != spec.shape.len()
        || dims.iter().zip(&spec.shape).any(|(g, c)| match (g, c) {
            (Some(g), Dim::Fixed(c)) => g != c,
            (Some(_), Dim::Symbol(_)) => true,
            (None, _) => false,
        });
    if mismatch {
        return Err(contract_err(
            path,
            format!(
                "input `{}` is declared [{found}], the config implies {}",
                spec.name,
                shape_text(spec)
            ),
        ));
    }
    Ok(())
}

/// Parses a graph from verified bytes and checks that its inputs and outputs
/// carry the contract names and that its declared input shapes agree with it.
pub(crate) fn parse_graph(
    bytes: &[u8],
    path: &Path,
    contract: &GraphContract,
) -> Result<InferenceModel, PerceptionError> {
    let load = |e: TractError| PerceptionError::Load {
        file: path.display().to_string(),
        message: tract_msg(e),
    };
    let mut model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .map_err(load)?;
    let input_names: Vec<String> = model
        .input_outlets()
        .map_err(load)?
        .iter()
        .map(|o| model.node(o.node).name.clone())
        .collect();
    for spec in &contract.inputs {
        if !input_names.iter().any(|n| n == &spec.name) {
            return Err(contract_err(
                path,
                format!("no input `{}` (graph inputs: {input_names:?})", spec.name),
            ));
        }
    }
    let output_names: Vec<String> = model
        .output_outlets()
        .map_err(load)?
        .iter()
        .map(|o| {
            model
                .outlet_label(*o)
                .map(str::to_string)
                .unwrap_or_else(|| model.node(o.node).name.clone())
        })
        .collect();
    for spec in &contract.outputs {
        if !output_names.iter().any(|n| n == &spec.name) {
            return Err(contract_err(
                path,
                format!(
                    "no output `{}` (graph outputs: {output_names:?})",
                    spec.name
                ),
            ));
        }
    }
    let map = |e| contract_err(path, tract_msg(e));
    model
        .select_inputs_by_name(contract.inputs.iter().map(|s| s.name.as_str()))
        .map_err(map)?;
    model
        .select_outputs_by_name(contract.outputs.iter().map(|s| s.name.as_str()))
        .map_err(map)?;
    for (i, spec) in contract.inputs.iter().enumerate() {
        let fact = model.input_fact(i).map_err(load)?;
        check_input_fact(path, spec, fact)?;
    }
    Ok(model)
}

/// Fixes the input shapes (symbolic `Q` -> `q`), optimises and builds a plan,
/// and checks that the plan's outputs have the contract's shapes.
/// `outputs`: the subset of the contract outputs the plan computes (`None`: all).
pub(crate) fn build_plan(
    model: &InferenceModel,
    path: &Path,
    contract: &GraphContract,
    q: usize,
    executor: &Executor,
    outputs: Option<&[&str]>,
) -> Result<Plan, PerceptionError> {
    let err = |e: TractError| PerceptionError::Load {
        file: path.display().to_string(),
        message: tract_msg(e),
    };
    let mut model = model.clone();
    let names: Vec<&str> = match outputs {
        Some(o) => o.to_vec(),
        None => contract.outputs.iter().map(|s| s.name.as_str()).collect(),
    };
    model
        .select_outputs_by_name(names.iter().copied())
        .map_err(err)?;
    for (i, spec) in contract.inputs.iter().enumerate() {
        let shape = spec.concrete_shape(q);
        model
            .set_input_fact(i, f32::fact(&shape).into())
            .map_err(err)?;
    }
    let typed = model.into_optimized().map_err(err)?;
    for (i, name) in names.iter().enumerate() {
        let Some(spec) = contract.outputs.iter().find(|s| s.name == *name) else {
            return Err(contract_err(
                path,
                format!("no output `{name}` in the contract"),
            ));
        };
        let expected = spec.concrete_shape(q);
        let fact = typed.output_fact(i).map_err(err)?;
        let found = fact.shape.as_concrete().map(|s| s.to_vec());
        if found.as_deref() != Some(&expected[..]) || fact.datum_type != f32::datum_type() {
            return Err(contract_err(
                path,
                format!(
                    "output `{name}` is {:?} {}, the config implies f32 {expected:?}",
                    fact.datum_type,
                    found.map_or_else(|| format!("{:?}", fact.shape), |s| format!("{s:?}"))
                ),
            ));
        }
    }
    let options = RunOptions {
        executor: Some(executor.clone()),
        ..RunOptions::default()
    };
    typed.into_runnable_with_options(&options).map_err(err)
}

pub(crate) fn spawn(plan: &Plan, path: &Path) -> Result<Graph, PerceptionError> {
    let state = plan.spawn().map_err(|e| PerceptionError::Load {
        file: path.display().to_string(),
        message: tract_msg(e),
    })?;
    Ok(Graph { state })
}

/// The graphs of a model directory, verified against the manifest.
pub(crate) struct VerifiedGraphs {
    dir: PathBuf,
    /// Bytes of the graphs to parse, as hashed.
    bytes: Vec<(String, Vec<u8>)>,
}

impl VerifiedGraphs {
    /// Verifies every listed graph (size and SHA-256) in manifest order and
    /// keeps the bytes of those `keep` selects, so that they are parsed from
    /// exactly what was hashed.
    pub(crate) fn read(
        dir: &Path,
        manifest: &Manifest,
        keep: impl Fn(&str) -> bool,
    ) -> Result<Self, PerceptionError> {
        let mut bytes = Vec::new();
        for g in &manifest.graphs {
            if keep(&g.file) {
                bytes.push((g.file.clone(), manifest.read_graph(dir, &g.file)?));
            } else {
                manifest.verify_graph(dir, &g.file)?;
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            bytes,
        })
    }

    /// Parses a kept graph (its bytes are released) against `contract`.
    pub(crate) fn parse(
        &mut self,
        file: &str,
        contract: &GraphContract,
    ) -> Result<InferenceModel, PerceptionError> {
        let path = self.dir.join(file);
        let i = self
            .bytes
            .iter()
            .position(|(f, _)| f == file)
            .ok_or_else(|| PerceptionError::Load {
                file: path.display().to_string(),
                message: "not read with the verified graphs".into(),
            })?;
        let (_, bytes) = self.bytes.swap_remove(i);
        parse_graph(&bytes, &path, contract)
    }
}

/// The optimised plans of the split encoder.
pub(crate) struct SplitPlans {
    /// Trunk head, single-thread executor.
    pub(crate) head: Plan,
    /// Trunk tail, single-thread executor.
    pub(crate) tail: Plan,
    /// Fusion, the caller's executor.
    pub(crate) fusion: Plan,
}

/// Parses and optimises the split encoder graphs against `contract`
/// (derived from the manifest's config); the trunks from the files of `trunks`.
pub(crate) fn build_split_plans(
    graphs: &mut VerifiedGraphs,
    contract: &ModelContract,
    fusion_executor: &Executor,
    trunks: &TrunkChoice,
) -> Result<SplitPlans, PerceptionError> {
    let split = contract
        .split_encoder
        .as_ref()
        .ok_or_else(|| PerceptionError::Unsupported {
            field: "encoder",
            value: "split".into(),
            reason: "the model directory has no split encoder graphs (re-export it)",
        })?;
    let mut one = |file: &str, c: &GraphContract, ex: &Executor| -> Result<Plan, PerceptionError> {
        let model = graphs.parse(file, c)?;
        build_plan(&model, &graphs.dir.join(file), c, 0, ex, None)
    };
    Ok(SplitPlans {
        head: one(&trunks.head_file, &split.head, &Executor::SingleThread)?,
        tail: one(&trunks.tail_file, &split.tail, &Executor::SingleThread)?,
        fusion: one(ENCODER_FUSION_FILE, &split.fusion, fusion_executor)?,
    })
}

/// A zeroed f32 tensor of `shape`.
pub(crate) fn zeros(shape: &[usize]) -> Arc<Tensor> {
    // Tensor::zero only fails for non-numeric datum types.
    Arc::new(Tensor::zero::<f32>(shape).expect("f32 zero tensor"))
}

/// Mutable f32 view of a preallocated input tensor. The plan drops its
/// references at the end of every run, so this does not copy in steady state.
pub(crate) fn slice_mut(t: &mut Arc<Tensor>) -> &mut [f32] {
    let t = Arc::make_mut(t);
    debug_assert_eq!(t.datum_type(), f32::datum_type());
    // SAFETY: every tensor passed here is created by `zeros` in this crate as
    // a plain host f32 tensor, so its storage holds `len()` f32 values.
    unsafe { t.as_slice_mut_unchecked::<f32>() }
}

/// Output `i` as f32 values, which must number exactly `len`.
pub(crate) fn out_slice<'a>(
    outs: &'a TVec<TValue>,
    i: usize,
    graph: &'static str,
    len: usize,
) -> Result<&'a [f32], PerceptionError> {
    let s = outs
        .get(i)
        .ok_or_else(|| PerceptionError::run(graph, format!("missing output {i}")))?
        .try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>())
        .map_err(|e| PerceptionError::run(graph, e))?;
    if s.len() != len {
        return Err(PerceptionError::run(
            graph,
            format!("output {i} holds {} values, expected {len}", s.len()),
        ));
    }
    Ok(s)
}

/// Writes queries as `[x, y, t]` triples.
pub(crate) fn write_queries(dst: &mut [f32], queries: &[Query]) {
    for (d, q) in dst.chunks_exact_mut(3).zip(queries) {
        d.copy_from_slice(q);
    }
}
