//! Writing a model directory: `encoder.onnx`, `field.onnx`, the split encoder
//! (`encoder_head.onnx`, `encoder_tail.onnx`, `encoder_fusion.onnx`) and
//! `manifest.json`.
//!
//! The directory is assembled in a temporary sibling and renamed into place
//! at the end, so a failed export leaves nothing behind and a reader never
//! sees a half-written model.

use crate::encoder::{
    build_encoder, build_encoder_fusion, build_encoder_head, build_encoder_tail, ConvForm,
};
use crate::field::{build_field, FieldForm};
use crate::weights::WeightSet;
use crate::ExportError;
use neat_models::contract::{
    ModelContract, ENCODER_FILE, ENCODER_FUSION_FILE, ENCODER_HEAD_FILE, ENCODER_TAIL_FILE,
    FIELD_FILE, MANIFEST_FILE,
};
use neat_models::manifest::{
    sha256_file, sha256_hex, write_atomic, GraphFile, WeightsSource, MANIFEST_FORMAT,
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

/// Exporter name and version recorded in the manifest, with the graph forms.
pub fn exporter_id(field: FieldForm, conv: ConvForm) -> String {
    format!(
        "neat-export {} (field form {}, conv form {})",
        env!("CARGO_PKG_VERSION"),
        field.as_str(),
        conv.as_str()
    )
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

fn check_out_dir(out: &Path) -> Result<(), ExportError> {
    let refuse = |reason: &str| ExportError::Output {
        path: out.display().to_string(),
        reason: reason.to_string(),
    };
    if !out.exists() {
        return Ok(());
    }
    if !out.is_dir() {
        return Err(refuse("exists and is not a directory"));
    }
    let mut entries = std::fs::read_dir(out).map_err(|e| ExportError::io(out, e))?;
    let empty = entries.next().is_none();
    if empty || out.join(MANIFEST_FILE).is_file() {
        Ok(())
    } else {
        Err(refuse("exists, is not empty and holds no previous export (manifest.json); refusing to replace it"))
    }
}

fn tmp_sibling(out: &Path, tag: &str) -> Result<PathBuf, ExportError> {
    let name = out.file_name().ok_or_else(|| ExportError::Output {
        path: out.display().to_string(),
        reason: "has no final path component".into(),
    })?;
    Ok(out.with_file_name(format!(
        ".{}.{tag}-{}",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Exports `weights` for `cfg` into the model directory `out` (created or
/// replaced atomically). Returns the manifest written.
pub fn export_model(
    weights: &WeightSet,
    source: WeightsSource,
    cfg: &NeatConfig,
    out: &Path,
    opts: ExportOptions,
) -> Result<Manifest, ExportError> {
    cfg.validate()?;
    check_out_dir(out)?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| ExportError::io(parent, e))?;
    }
    let tmp = tmp_sibling(out, "tmp")?;
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| ExportError::io(&tmp, e))?;
    }
    std::fs::create_dir(&tmp).map_err(|e| ExportError::io(&tmp, e))?;
    let result = (|| {
        let encoder = build_encoder(weights, cfg, opts.conv_form)?;
        let field = build_field(weights, cfg, opts.field_form)?;
        let head = build_encoder_head(weights, cfg, opts.conv_form)?;
        let tail = build_encoder_tail(weights, cfg, opts.conv_form)?;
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
            write_atomic(&tmp.join(file), bytes)?;
            graphs.push(GraphFile {
                file: file.to_string(),
                sha256: sha256_hex(bytes),
                bytes: bytes.len() as u64,
            });
        }
        let manifest = Manifest {
            format: MANIFEST_FORMAT,
            exporter: exporter_id(opts.field_form, opts.conv_form),
            config: cfg.clone(),
            contract,
            graphs,
            weights: source,
        };
        write_atomic(&tmp.join(MANIFEST_FILE), manifest.to_json().as_bytes())?;
        Ok(manifest)
    })();
    let manifest = match result {
        Ok(m) => m,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    // Swap into place: an existing export is moved aside first and removed after.
    let old = tmp_sibling(out, "old")?;
    let had_old = out.exists();
    if had_old {
        std::fs::rename(out, &old).map_err(|e| {
            let _ = std::fs::remove_dir_all(&tmp);
            ExportError::io(out, e)
        })?;
    }
    if let Err(e) = std::fs::rename(&tmp, out) {
        if had_old {
            let _ = std::fs::rename(&old, out);
        }
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(ExportError::io(out, e));
    }
    if had_old {
        let _ = std::fs::remove_dir_all(&old);
    }
    Ok(manifest)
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
    let m = export_model(&w, source, cfg, out, opts)?;
    Ok((w, m))
}
