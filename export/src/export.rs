//! Writing a model directory: `encoder.onnx`, `field.onnx`, the split encoder
//! (`encoder_head.onnx`, `encoder_tail.onnx`, `encoder_fusion.onnx`) and
//! `manifest.json`; on request also the trunk graphs in other convolution
//! forms (`encoder_head.direct.onnx`, `encoder_tail.winograd4.onnx`, ...,
//! [`ExportExtras::TrunkForms`]), listed and hashed like the others, for
//! `neat-rt tune` to choose from on the machine that runs them.
//!
//! The files are assembled in a temporary sibling directory first, so a
//! failed export leaves nothing behind. A new directory is then renamed into
//! place as a whole. An existing export is updated file by file instead:
//! each graph is renamed over its old version, the manifest last, and the
//! graphs the old manifest listed that this export no longer writes are
//! removed. Everything else in the directory (files the user put there) is
//! kept, and a symlinked model directory stays a symlink (the files are
//! written through it). A reader never sees a half-written file; during the
//! swap it may see new graphs with the old manifest, which the hash check
//! refuses. Files and directories are synced after the renames. Temporary
//! directories left by a killed export are removed by the next one.

use crate::encoder::{
    build_encoder_fusion, build_encoder_with, build_trunk_part, build_trunk_part_with, ConvForm,
    TrunkForm, TrunkPart,
};
use crate::field::{build_field, FieldForm};
use crate::quantize::{ActivationScales, TrunkQuant};
use crate::weights::WeightSet;
use crate::ExportError;
use neat_models::contract::{
    ModelContract, ENCODER_FILE, ENCODER_FUSION_FILE, ENCODER_HEAD_FILE, ENCODER_TAIL_FILE,
    FIELD_FILE, MANIFEST_FILE,
};
use neat_models::manifest::{
    sha256_file, sha256_hex, sync_dir, trunk_form_file, write_atomic, Exporter, GraphFile,
    WeightsSource, TRUNK_FILES,
};
use neat_models::precision::{
    AccuracyFigures, Precision, QuantizationRecord, REDUCED_PRECISION_CONTRACT,
};
use neat_models::{Manifest, NeatConfig};
use std::path::{Path, PathBuf};

/// Options of one export.
#[derive(Debug, Clone, Copy)]
pub struct ExportOptions {
    /// Algebraic form of the field graph.
    pub field_form: FieldForm,
    /// How the encoder graphs write their convolutions.
    pub conv_form: ConvForm,
    /// Load and optimise both graphs in tract (concrete shapes) before committing the directory.
    pub verify_with_tract: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            field_form: FieldForm::Factored,
            conv_form: ConvForm::Winograd,
            verify_with_tract: true,
        }
    }
}

/// The manifest's weights source for a pair of official checkpoints (with their SHA-256).
pub fn checkpoint_source(encoder: &Path, decoder: &Path) -> Result<WeightsSource, ExportError> {
    Ok(WeightsSource::Checkpoint {
        encoder: encoder.display().to_string(),
        encoder_sha256: sha256_file(encoder)?,
        decoder: decoder.display().to_string(),
        decoder_sha256: sha256_file(decoder)?,
    })
}

/// The manifest's weights source for a safetensors file (with its SHA-256).
pub fn safetensors_source(file: &Path) -> Result<WeightsSource, ExportError> {
    Ok(WeightsSource::Safetensors {
        file: file.display().to_string(),
        sha256: sha256_file(file)?,
    })
}

/// Name of the exporter recorded in the manifest.
pub const EXPORTER_NAME: &str = "neat-export";

/// The exporter recorded in the manifest: name, version and graph forms.
pub fn exporter_id(field: FieldForm, conv: ConvForm) -> Exporter {
    Exporter {
        name: EXPORTER_NAME.to_string(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        field_form: field.as_str().to_string(),
        conv_form: conv.as_str().to_string(),
    }
}

/// Loads a graph in tract with concrete input shapes (`q` queries) and optimises it.
pub fn tract_check(bytes: &[u8], graph: &str, shapes: &[Vec<usize>]) -> Result<(), ExportError> {
    use tract_onnx::prelude::*;
    let fail = |e: TractError| ExportError::Tract {
        graph: graph.to_string(),
        message: format!("{e:#}"),
    };
    let mut model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .map_err(fail)?;
    for (i, s) in shapes.iter().enumerate() {
        model = model
            .with_input_fact(i, f32::fact(s).into())
            .map_err(fail)?;
    }
    model
        .into_optimized()
        .map_err(fail)?
        .into_runnable()
        .map_err(fail)?;
    Ok(())
}

/// Where an export writes: the real directory (a symlinked `out` resolved)
/// and whether it already holds a previous export.
struct Target {
    dir: PathBuf,
    existing: bool,
}

fn output_err(out: &Path, reason: impl Into<String>) -> ExportError {
    ExportError::Output {
        path: out.display().to_string(),
        reason: reason.into(),
    }
}

fn resolve_target(out: &Path) -> Result<Target, ExportError> {
    if out.symlink_metadata().is_ok() && !out.exists() {
        return Err(output_err(out, "is a symlink to nothing"));
    }
    if !out.exists() {
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| ExportError::io(parent, e))?;
        }
        return Ok(Target {
            dir: out.to_path_buf(),
            existing: false,
        });
    }
    if !out.is_dir() {
        return Err(output_err(out, "exists and is not a directory"));
    }
    let dir = std::fs::canonicalize(out).map_err(|e| ExportError::io(out, e))?;
    let mut entries = std::fs::read_dir(&dir).map_err(|e| ExportError::io(&dir, e))?;
    if entries.next().is_none() {
        return Ok(Target {
            dir,
            existing: true,
        });
    }
    if !dir.join(MANIFEST_FILE).is_file() {
        return Err(output_err(
            out,
            "exists, is not empty and holds no previous export (manifest.json); refusing to write into it",
        ));
    }
    Ok(Target {
        dir,
        existing: true,
    })
}

fn name_of(dir: &Path) -> Result<String, ExportError> {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| output_err(dir, "has no final path component"))
}

fn tmp_sibling(dir: &Path, tag: &str) -> Result<PathBuf, ExportError> {
    Ok(dir.with_file_name(format!(".{}.{tag}-{}", name_of(dir)?, std::process::id())))
}

/// Whether a process id from a temporary's name belongs to a live process.
fn pid_alive(pid: u32) -> bool {
    pid == std::process::id() || Path::new("/proc").join(pid.to_string()).exists()
}

/// `rest` is what follows `.NAME.` in a temporary's name: `TAG-PID`.
fn stale_tag(rest: &str, tags: &[&str]) -> bool {
    rest.rsplit_once('-').is_some_and(|(tag, pid)| {
        tags.contains(&tag) && pid.parse::<u32>().is_ok_and(|pid| !pid_alive(pid))
    })
}

/// Removes what killed exports left: `.NAME.tmp-PID` / `.NAME.old-PID` /
/// `.NAME.prev.tmp-PID` siblings of `dir` and `.FILE.tmp-PID` files inside
/// it, where PID is no live process.
fn remove_stale_temporaries(dir: &Path) -> Result<(), ExportError> {
    let name = name_of(dir)?;
    let prefix = format!(".{name}.");
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let remove = |p: &Path| -> Result<(), ExportError> {
        let r = if p.is_dir() && !p.is_symlink() {
            std::fs::remove_dir_all(p)
        } else {
            std::fs::remove_file(p)
        };
        r.map_err(|e| ExportError::io(p, e))
    };
    if let Ok(entries) = std::fs::read_dir(parent) {
        for entry in entries.flatten() {
            let n = entry.file_name().to_string_lossy().into_owned();
            if let Some(rest) = n.strip_prefix(&prefix) {
                if stale_tag(rest, &["tmp", "old", "prev", "prev.tmp"]) {
                    remove(&entry.path())?;
                }
            }
        }
    }
    if dir.is_dir() {
        let entries = std::fs::read_dir(dir).map_err(|e| ExportError::io(dir, e))?;
        for entry in entries.flatten() {
            let n = entry.file_name().to_string_lossy().into_owned();
            let ours = |file: &str| {
                n.strip_prefix(&format!(".{file}."))
                    .is_some_and(|rest| stale_tag(rest, &["tmp"]))
            };
            if ours(MANIFEST_FILE) || owned_graph_files().iter().any(|f| ours(f)) {
                remove(&entry.path())?;
            }
        }
    }
    Ok(())
}

/// Every graph file name an export may write.
fn owned_graph_files() -> Vec<String> {
    let mut files: Vec<String> = neat_models::manifest::GRAPH_FILES
        .iter()
        .map(|f| f.to_string())
        .collect();
    for trunk in TRUNK_FILES {
        files.extend(
            TRUNK_FORMS
                .iter()
                .map(|f| trunk_form_file(trunk, f.as_str())),
        );
    }
    files
}

/// The file names the manifest in `dir` lists, as far as it can be read:
/// plain names inside the directory only. An unreadable manifest lists nothing.
fn previously_listed(dir: &Path) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(dir.join(MANIFEST_FILE)) else {
        return Vec::new();
    };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
        return Vec::new();
    };
    let plain = |f: &str| {
        let mut c = Path::new(f).components();
        matches!(
            (c.next(), c.next()),
            (Some(std::path::Component::Normal(_)), None)
        ) && f != MANIFEST_FILE
    };
    v.get("graphs")
        .and_then(|g| g.as_array())
        .into_iter()
        .flatten()
        .filter_map(|g| g.get("file").and_then(|f| f.as_str()))
        .filter(|f| plain(f))
        .map(str::to_string)
        .collect()
}

/// Moves the files of `tmp` into the existing export `dir`: graphs first,
/// the manifest last, then removes the previously listed graphs this export
/// does not write, syncs `dir` and removes `tmp`.
fn update_in_place(tmp: &Path, dir: &Path, manifest: &Manifest) -> Result<(), ExportError> {
    let old = previously_listed(dir);
    for g in &manifest.graphs {
        let to = dir.join(&g.file);
        std::fs::rename(tmp.join(&g.file), &to).map_err(|e| ExportError::io(&to, e))?;
    }
    let to = dir.join(MANIFEST_FILE);
    std::fs::rename(tmp.join(MANIFEST_FILE), &to).map_err(|e| ExportError::io(&to, e))?;
    for f in old.iter().filter(|f| !manifest.lists_graph(f)) {
        let p = dir.join(f);
        if p.is_file() {
            std::fs::remove_file(&p).map_err(|e| ExportError::io(&p, e))?;
        }
    }
    sync_dir(dir)?;
    std::fs::remove_dir_all(tmp).map_err(|e| ExportError::io(tmp, e))?;
    Ok(())
}

/// Every convolution form a trunk graph can be written in.
pub const TRUNK_FORMS: [ConvForm; 3] = [ConvForm::Direct, ConvForm::Winograd, ConvForm::Winograd4];

/// An int8 export ([`ExportExtras::Int8`]): the calibration's activation
/// scales, where its frames came from, and the measurement of the written
/// int8 model against fp32.
pub struct Int8Export<'a> {
    /// Scale and zero point of every trunk convolution's input.
    pub scales: &'a ActivationScales,
    /// Where the calibration frames came from (recorded in the manifest).
    pub calibration_source: String,
    /// Calibration frames used.
    pub calibration_frames: usize,
    /// Where the evaluation frames came from (distinct from the calibration frames).
    pub evaluation_source: String,
    /// Measures the int8 model in the given (not yet committed) directory
    /// against the fp32 export of the same weights.
    pub evaluate: &'a mut dyn FnMut(&Path) -> Result<AccuracyFigures, ExportError>,
}

/// The manifest's account of an int8 export.
fn quantization_record(int8: &Int8Export<'_>, figures: AccuracyFigures) -> QuantizationRecord {
    QuantizationRecord {
        scope: "encoder trunk convolutions layer1-layer4 (3x3 and 1x1: ConvInteger); stem, fusion and field fp32".into(),
        weights: "int8 symmetric, one scale per output channel (max |w| / 127), BatchNorm folded first".into(),
        activations: "uint8 per tensor, scale and zero point from the min/max over the calibration crops".into(),
        calibration_source: int8.calibration_source.clone(),
        calibration_frames: int8.calibration_frames,
        evaluation_source: int8.evaluation_source.clone(),
        contract: REDUCED_PRECISION_CONTRACT,
        figures,
    }
}

/// What an export writes besides the model in `ExportOptions`' forms.
#[derive(Default)]
pub enum ExportExtras<'a> {
    /// Only the model.
    #[default]
    None,
    /// Also the split encoder's trunk graphs in each of these forms other
    /// than `opts.conv_form`, as `encoder_head.<form>.onnx` and
    /// `encoder_tail.<form>.onnx` ([`neat_models::manifest::trunk_form_file`]),
    /// listed in the manifest with their SHA-256s. Every form computes the
    /// same function (within f32 rounding); which is fastest depends on the
    /// CPU, so `neat-rt tune` measures them where they run. The plain files
    /// stay in `opts.conv_form`.
    TrunkForms(&'a [ConvForm]),
    /// The encoder trunks in int8: the graphs are written to the temporary
    /// directory, `evaluate` measures them there against fp32, and only an
    /// export within [`REDUCED_PRECISION_CONTRACT`] is committed, its figures
    /// in the manifest; otherwise nothing is written and the error carries
    /// the figures.
    Int8(Int8Export<'a>),
}

/// One export's inputs: the weights, where they came from, the
/// configuration, the forms and what else to write.
struct Job<'w, 'x> {
    weights: &'w WeightSet,
    source: WeightsSource,
    cfg: &'w NeatConfig,
    opts: ExportOptions,
    extras: ExportExtras<'x>,
}

/// Writes the graphs and the manifest of one export into `dir`; with
/// int8 extras, the trunks in int8, measured against fp32 and refused
/// ([`ExportError::AccuracyContract`]) when they miss the contract.
fn write_files(job: Job<'_, '_>, dir: &Path) -> Result<Manifest, ExportError> {
    let (weights, cfg, opts) = (job.weights, job.cfg, job.opts);
    let (trunk_forms, mut int8): (&[ConvForm], Option<Int8Export<'_>>) = match job.extras {
        ExportExtras::None => (&[], None),
        ExportExtras::TrunkForms(forms) => (forms, None),
        ExportExtras::Int8(q) => (&[], Some(q)),
    };
    let trunk = TrunkForm {
        conv: opts.conv_form,
        quant: int8
            .as_ref()
            .map_or(TrunkQuant::Fp32, |q| TrunkQuant::Int8(q.scales)),
    };
    // Int8 trunks are direct integer convolutions whatever the f32 form.
    let conv_form = if int8.is_some() {
        ConvForm::Direct
    } else {
        opts.conv_form
    };
    let encoder = build_encoder_with(weights, cfg, trunk)?;
    let field = build_field(weights, cfg, opts.field_form)?;
    let head = build_trunk_part_with(weights, cfg, trunk, TrunkPart::Head)?;
    let tail = build_trunk_part_with(weights, cfg, trunk, TrunkPart::Tail)?;
    let fusion = build_encoder_fusion(weights, cfg)?;
    let contract = ModelContract::for_config(cfg);
    if opts.verify_with_tract {
        let shapes = |specs: &[neat_models::TensorSpec]| {
            specs
                .iter()
                .map(|s| s.concrete_shape(cfg.plan_queries() + cfg.light_queries()))
                .collect::<Vec<_>>()
        };
        tract_check(&encoder, ENCODER_FILE, &shapes(&contract.encoder.inputs))?;
        tract_check(&field, FIELD_FILE, &shapes(&contract.field.inputs))?;
        if let Some(split) = &contract.split_encoder {
            tract_check(&head, ENCODER_HEAD_FILE, &shapes(&split.head.inputs))?;
            tract_check(&tail, ENCODER_TAIL_FILE, &shapes(&split.tail.inputs))?;
            tract_check(&fusion, ENCODER_FUSION_FILE, &shapes(&split.fusion.inputs))?;
        }
    }
    let mut graphs = Vec::new();
    for (file, bytes) in [
        (ENCODER_FILE, &encoder),
        (FIELD_FILE, &field),
        (ENCODER_HEAD_FILE, &head),
        (ENCODER_TAIL_FILE, &tail),
        (ENCODER_FUSION_FILE, &fusion),
    ] {
        write_atomic(&dir.join(file), bytes)?;
        graphs.push(GraphFile {
            file: file.to_string(),
            sha256: sha256_hex(bytes),
            bytes: bytes.len() as u64,
        });
    }
    // The trunks in the other forms asked for, after the export's own graphs
    // (so an export without them lists exactly what it always did).
    let split = ModelContract::for_config(cfg).split_encoder;
    for form in TRUNK_FORMS {
        if form == opts.conv_form || !trunk_forms.contains(&form) {
            continue;
        }
        let Some(split) = &split else { break };
        let head = build_trunk_part(weights, cfg, form, TrunkPart::Head)?;
        let tail = build_trunk_part(weights, cfg, form, TrunkPart::Tail)?;
        for (trunk, bytes, inputs) in [
            (ENCODER_HEAD_FILE, &head, &split.head.inputs),
            (ENCODER_TAIL_FILE, &tail, &split.tail.inputs),
        ] {
            let file = trunk_form_file(trunk, form.as_str());
            if opts.verify_with_tract {
                let shapes: Vec<Vec<usize>> = inputs.iter().map(|s| s.concrete_shape(0)).collect();
                tract_check(bytes, &file, &shapes)?;
            }
            write_atomic(&dir.join(&file), bytes)?;
            graphs.push(GraphFile {
                file,
                sha256: sha256_hex(bytes),
                bytes: bytes.len() as u64,
            });
        }
    }
    let mut manifest = Manifest::new(
        exporter_id(opts.field_form, conv_form),
        cfg.clone(),
        graphs,
        job.source,
    );
    if let Some(q) = int8.as_mut() {
        // Provisional: the int8 graphs must load for their measurement; this
        // manifest never leaves the temporary directory.
        manifest.precision = Precision::Int8;
        manifest.quantization = Some(quantization_record(
            q,
            AccuracyFigures {
                frames: 0,
                max_waypoint_deviation_m: 0.0,
                mean_waypoint_deviation_m: 0.0,
                red_light_agreement: 0.0,
                bev_argmax_agreement: 0.0,
            },
        ));
        write_atomic(&dir.join(MANIFEST_FILE), manifest.to_json().as_bytes())?;
        let figures = (q.evaluate)(dir)?;
        let violations = REDUCED_PRECISION_CONTRACT.violations(&figures);
        if !violations.is_empty() {
            return Err(ExportError::AccuracyContract {
                precision: Precision::Int8.as_str(),
                figures: figures.to_string(),
                violations: violations.join("; "),
            });
        }
        manifest.quantization = Some(quantization_record(q, figures));
    }
    write_atomic(&dir.join(MANIFEST_FILE), manifest.to_json().as_bytes())?;
    Ok(manifest)
}

/// Exports `weights` for `cfg` into the model directory `out`: created, or
/// updated in place when it holds a previous export (see the module docs for
/// what is replaced and what is kept), with `extras` beside the model.
/// Returns the manifest written.
pub fn export_model(
    weights: &WeightSet,
    source: WeightsSource,
    cfg: &NeatConfig,
    out: &Path,
    opts: ExportOptions,
    extras: ExportExtras<'_>,
) -> Result<Manifest, ExportError> {
    cfg.validate()?;
    let target = resolve_target(out)?;
    remove_stale_temporaries(&target.dir)?;
    let tmp = tmp_sibling(&target.dir, "tmp")?;
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| ExportError::io(&tmp, e))?;
    }
    std::fs::create_dir(&tmp).map_err(|e| ExportError::io(&tmp, e))?;
    let job = Job {
        weights,
        source,
        cfg,
        opts,
        extras,
    };
    let result = write_files(job, &tmp).and_then(|manifest| {
        if target.existing {
            update_in_place(&tmp, &target.dir, &manifest)?;
        } else {
            std::fs::rename(&tmp, &target.dir).map_err(|e| ExportError::io(&target.dir, e))?;
        }
        let parent = target.dir.parent().unwrap_or(Path::new("."));
        sync_dir(parent)?;
        Ok(manifest)
    });
    if result.is_err() && tmp.exists() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Where the weights of an export come from (the three CLI sources).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WeightsInput {
    /// The official `best_encoder.pth` and `best_decoder.pth`.
    Checkpoints {
        /// Encoder checkpoint.
        encoder: PathBuf,
        /// Decoder checkpoint.
        decoder: PathBuf,
    },
    /// One safetensors file with `encoder.`/`decoder.` keys.
    Safetensors(PathBuf),
    /// Seeded deterministic init.
    Seed(u64),
}

impl WeightsInput {
    /// Reads and validates the weights for `cfg`, with the manifest's source record.
    pub fn load(&self, cfg: &NeatConfig) -> Result<(WeightSet, WeightsSource), ExportError> {
        match self {
            Self::Checkpoints { encoder, decoder } => Ok((
                WeightSet::from_checkpoints(encoder, decoder, cfg)?,
                checkpoint_source(encoder, decoder)?,
            )),
            Self::Safetensors(p) => {
                Ok((WeightSet::from_safetensors(p, cfg)?, safetensors_source(p)?))
            }
            Self::Seed(seed) => Ok((
                WeightSet::seeded(*seed, cfg)?,
                WeightsSource::Seed { seed: *seed },
            )),
        }
    }
}

/// Reads the weights and exports them into `out`; on any error nothing is written.
pub fn export_from(
    input: &WeightsInput,
    cfg: &NeatConfig,
    out: &Path,
    opts: ExportOptions,
) -> Result<(WeightSet, Manifest), ExportError> {
    let (w, source) = input.load(cfg)?;
    let m = export_model(&w, source, cfg, out, opts, ExportExtras::None)?;
    Ok((w, m))
}
