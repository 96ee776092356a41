//! The manifest written next to exported graphs: what was exported, from what,
//! by which exporter, for which configuration (with its SHA-256), with a
//! SHA-256 of every graph and of the source weights.
//!
//! # Integrity rules
//! - Every graph the runtime may load ([`GRAPH_FILES`], and the trunk graphs
//!   in other convolution forms, [`trunk_form_file`]) that is present in
//!   the directory must be listed; an ONNX file in the directory that the
//!   manifest does not list is refused ([`ManifestError::Unlisted`]).
//! - Every listed graph is verified (size and SHA-256) when a model is
//!   loaded, whether or not the chosen encoder mode runs it; the graphs the
//!   engine runs are parsed from the very bytes that were hashed
//!   ([`Manifest::read_graph`]), so a file swapped after the check is never run.
//! - The configuration's SHA-256 ([`config_sha256`]) and the I/O contract
//!   derived from it ([`ModelContract::for_config`]) must match what the
//!   manifest records; the runtime uses the derived contract, never the
//!   recorded shapes.
//! - Sizes are bounded before anything is read: the manifest by
//!   [`MAX_MANIFEST_BYTES`], each graph by [`MAX_GRAPH_BYTES`].

use crate::contract::{
    ModelContract, ENCODER_FILE, ENCODER_FUSION_FILE, ENCODER_HEAD_FILE, ENCODER_TAIL_FILE,
    FIELD_FILE, MANIFEST_FILE,
};
use crate::precision::{Precision, QuantizationRecord};
use crate::NeatConfig;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Manifest format version understood by this crate.
pub const MANIFEST_FORMAT: u32 = 2;
/// Largest `manifest.json` read, bytes.
pub const MAX_MANIFEST_BYTES: u64 = 1 << 20;
/// Largest graph file read, bytes (the ONNX protobuf limit, 2 GiB).
pub const MAX_GRAPH_BYTES: u64 = 2 << 30;
/// The graph files a model directory may hold, in manifest order.
pub const GRAPH_FILES: [&str; 5] = [
    ENCODER_FILE,
    FIELD_FILE,
    ENCODER_HEAD_FILE,
    ENCODER_TAIL_FILE,
    ENCODER_FUSION_FILE,
];
/// The split encoder's graph files.
pub const SPLIT_ENCODER_FILES: [&str; 3] =
    [ENCODER_HEAD_FILE, ENCODER_TAIL_FILE, ENCODER_FUSION_FILE];
/// The split encoder's trunk graphs, which an export may also write in
/// other convolution forms ([`trunk_form_file`]) for `neat-rt tune` to choose from.
pub const TRUNK_FILES: [&str; 2] = [ENCODER_HEAD_FILE, ENCODER_TAIL_FILE];
/// The convolution forms a trunk graph may be written in (the exporter's
/// `--conv-form` names).
pub const TRUNK_FORMS: [&str; 3] = ["direct", "winograd", "winograd4"];

/// The file of trunk graph `trunk` (one of [`TRUNK_FILES`]) written in the
/// alternative convolution form `form`: `encoder_head.onnx` in `direct` is
/// `encoder_head.direct.onnx`. The plain name holds the export's own form
/// (`exporter.conv_form`).
pub fn trunk_form_file(trunk: &str, form: &str) -> String {
    let stem = trunk.strip_suffix(".onnx").unwrap_or(trunk);
    format!("{stem}.{form}.onnx")
}

/// The trunk graph and form of an alternative trunk file name
/// ([`trunk_form_file`]); `None` for any other name.
pub fn parse_trunk_form_file(file: &str) -> Option<(&'static str, &'static str)> {
    TRUNK_FILES.iter().find_map(|trunk| {
        TRUNK_FORMS
            .iter()
            .find(|form| trunk_form_file(trunk, form) == file)
            .map(|form| (*trunk, *form))
    })
}

/// Whether `file` is a graph file name a model directory may hold: one of
/// [`GRAPH_FILES`] or an alternative trunk form ([`trunk_form_file`]).
pub fn is_graph_file(file: &str) -> bool {
    GRAPH_FILES.contains(&file) || parse_trunk_form_file(file).is_some()
}

/// Errors from reading, verifying or writing a manifest.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// The model directory has no manifest.
    #[error("model directory {dir} has no {MANIFEST_FILE}")]
    Missing {
        /// The directory searched.
        dir: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file concerned.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The manifest is not valid JSON of the expected form.
    #[error("{path}: invalid manifest: {message}")]
    Parse {
        /// The manifest file.
        path: String,
        /// Parser message.
        message: String,
    },
    /// The manifest was written by an incompatible exporter.
    #[error("{path}: manifest format {found}, this runtime reads format {MANIFEST_FORMAT}; re-export the model with this version of neat-rt export")]
    Format {
        /// The manifest file.
        path: String,
        /// Format found.
        found: u32,
    },
    /// A file is larger than the bound this crate reads.
    #[error("{path}: {bytes} bytes exceeds the limit of {limit} bytes ({limit_name})")]
    TooLarge {
        /// The file concerned.
        path: String,
        /// Its size.
        bytes: u64,
        /// The bound.
        limit: u64,
        /// Name of the bound.
        limit_name: &'static str,
    },
    /// The manifest's content is inconsistent (graph list, config hash, contract).
    #[error("{path}: {message}")]
    Invalid {
        /// The manifest file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// An ONNX file in the model directory is not listed in the manifest.
    #[error("{file}: ONNX file in the model directory is not listed in {MANIFEST_FILE}; the runtime loads only listed, hashed graphs (remove the file or re-export)")]
    Unlisted {
        /// The unlisted file.
        file: String,
    },
    /// A graph file's size differs from the manifest.
    #[error("{file}: {found} bytes, manifest lists {expected} bytes")]
    SizeMismatch {
        /// The graph file.
        file: String,
        /// Size recorded in the manifest.
        expected: u64,
        /// Size on disk.
        found: u64,
    },
    /// A graph file's hash differs from the manifest.
    #[error("{file}: SHA-256 {found} does not match manifest {expected}")]
    HashMismatch {
        /// The graph file.
        file: String,
        /// Hash recorded in the manifest.
        expected: String,
        /// Hash of the file on disk.
        found: String,
    },
    /// The config inside the manifest is invalid.
    #[error("manifest config: {0}")]
    Config(#[from] crate::ConfigError),
}

/// One exported graph file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraphFile {
    /// File name relative to the model directory (one of [`GRAPH_FILES`]).
    pub file: String,
    /// Lower-case hex SHA-256 of the file.
    pub sha256: String,
    /// File size in bytes.
    pub bytes: u64,
}

/// Where the exported weights came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum WeightsSource {
    /// Deterministic seeded initialisation (tests, benchmarks, demo).
    Seed {
        /// The seed.
        seed: u64,
    },
    /// The official PyTorch checkpoints.
    Checkpoint {
        /// Encoder checkpoint path as given.
        encoder: String,
        /// SHA-256 of the encoder checkpoint.
        encoder_sha256: String,
        /// Decoder checkpoint path as given.
        decoder: String,
        /// SHA-256 of the decoder checkpoint.
        decoder_sha256: String,
    },
    /// One safetensors file with the official keys.
    Safetensors {
        /// Path as given.
        file: String,
        /// SHA-256 of the file.
        sha256: String,
    },
}

/// The program that wrote a model directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Exporter {
    /// Program name, e.g. `neat-export`.
    pub name: String,
    /// Program version.
    pub version: String,
    /// Algebraic form of the field graph (`factored` or `naive`).
    pub field_form: String,
    /// Convolution form of the encoder graphs (`winograd` or `direct`).
    pub conv_form: String,
}

/// The manifest of one exported model directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Manifest format version ([`MANIFEST_FORMAT`]).
    pub format: u32,
    /// The exporter that wrote the directory.
    pub exporter: Exporter,
    /// The network configuration the graphs were built for.
    pub config: NeatConfig,
    /// SHA-256 of the configuration ([`config_sha256`]).
    pub config_sha256: String,
    /// Input/output contract of the graphs (must equal the one derived from `config`).
    pub contract: ModelContract,
    /// The graph files with their hashes.
    pub graphs: Vec<GraphFile>,
    /// Source of the weights.
    pub weights: WeightsSource,
    /// Precision of the encoder trunks (left out for fp32).
    #[serde(default, skip_serializing_if = "Precision::is_fp32")]
    pub precision: Precision,
    /// How a reduced-precision export was made and its accuracy against fp32.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantization: Option<QuantizationRecord>,
}

/// SHA-256 of a configuration: of its compact JSON serialisation, fields in
/// declaration order (deterministic: floats are written in shortest round-trip form).
pub fn config_sha256(cfg: &NeatConfig) -> String {
    // Serialising plain data with string keys cannot fail.
    sha256_hex(&serde_json::to_vec(cfg).expect("config serialises"))
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ManifestError + '_ {
    move |source| ManifestError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Opens a file and checks its size against `limit` before anything is read.
fn open_bounded(
    path: &Path,
    limit: u64,
    limit_name: &'static str,
) -> Result<(std::fs::File, u64), ManifestError> {
    let f = std::fs::File::open(path).map_err(io_err(path))?;
    let bytes = f.metadata().map_err(io_err(path))?.len();
    if bytes > limit {
        return Err(ManifestError::TooLarge {
            path: path.display().to_string(),
            bytes,
            limit,
            limit_name,
        });
    }
    Ok((f, bytes))
}

impl Manifest {
    /// Builds the manifest of an export: records the configuration's hash and
    /// the contract derived from it.
    pub fn new(
        exporter: Exporter,
        config: NeatConfig,
        graphs: Vec<GraphFile>,
        weights: WeightsSource,
    ) -> Self {
        Self {
            format: MANIFEST_FORMAT,
            exporter,
            config_sha256: config_sha256(&config),
            contract: ModelContract::for_config(&config),
            config,
            graphs,
            weights,
            precision: Precision::Fp32,
            quantization: None,
        }
    }

    /// Reads `dir/manifest.json` (at most [`MAX_MANIFEST_BYTES`]) and checks
    /// it for consistency ([`Manifest::check`]) and the directory for
    /// unlisted ONNX files. Graph hashes are not checked here.
    pub fn load(dir: &Path) -> Result<Self, ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        if !path.is_file() {
            return Err(ManifestError::Missing {
                dir: dir.display().to_string(),
            });
        }
        let (f, bytes) = open_bounded(&path, MAX_MANIFEST_BYTES, "MAX_MANIFEST_BYTES")?;
        let mut text = String::with_capacity(bytes as usize);
        f.take(MAX_MANIFEST_BYTES)
            .read_to_string(&mut text)
            .map_err(io_err(&path))?;
        let parse = |message: String| ManifestError::Parse {
            path: path.display().to_string(),
            message,
        };
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| parse(e.to_string()))?;
        // Tell an older format apart from a damaged file before the full parse.
        let found = value.get("format").and_then(|v| v.as_u64());
        if found != Some(u64::from(MANIFEST_FORMAT)) {
            return match found {
                Some(found) => Err(ManifestError::Format {
                    path: path.display().to_string(),
                    found: u32::try_from(found).unwrap_or(u32::MAX),
                }),
                None => Err(parse("no numeric field `format`".into())),
            };
        }
        let m: Manifest = serde_json::from_value(value).map_err(|e| parse(e.to_string()))?;
        m.check_no_unlisted(dir)?;
        m.check(&path)?;
        Ok(m)
    }

    /// [`Manifest::load`], then every listed graph's size and SHA-256.
    pub fn load_verified(dir: &Path) -> Result<Self, ManifestError> {
        let m = Self::load(dir)?;
        for g in &m.graphs {
            m.verify_graph(dir, &g.file)?;
        }
        Ok(m)
    }

    /// Checks the manifest's own consistency: a valid configuration whose
    /// hash matches `config_sha256`, a contract equal to the one derived from
    /// it, and a graph list of known, distinct file names holding the
    /// encoder, the field and (when the contract has it) the split encoder.
    pub fn check(&self, path: &Path) -> Result<(), ManifestError> {
        let invalid = |message: String| ManifestError::Invalid {
            path: path.display().to_string(),
            message,
        };
        self.config.validate()?;
        let hash = config_sha256(&self.config);
        if hash != self.config_sha256 {
            return Err(invalid(format!(
                "config_sha256 {} does not match the SHA-256 of its config {hash}",
                self.config_sha256
            )));
        }
        self.contract_checked()
            .map_err(|m| invalid(format!("contract: {m}")))?;
        match (self.precision, &self.quantization) {
            (Precision::Fp32, Some(_)) => {
                return Err(invalid(
                    "records a quantization but its precision is fp32".into(),
                ))
            }
            (Precision::Int8, None) => return Err(invalid(
                "precision int8 without its quantization record (calibration, accuracy figures)"
                    .into(),
            )),
            _ => {}
        }
        for (i, g) in self.graphs.iter().enumerate() {
            if !is_graph_file(&g.file) {
                return Err(invalid(format!(
                    "lists graph {:?}, not one of the model's graph files {GRAPH_FILES:?} \
                     or a trunk graph in another form (`encoder_head.direct.onnx`, ...)",
                    g.file
                )));
            }
            if let Some((trunk, form)) = parse_trunk_form_file(&g.file) {
                if form == self.exporter.conv_form {
                    return Err(invalid(format!(
                        "lists {} in conv form `{form}`, the form of {trunk} itself",
                        g.file
                    )));
                }
                if self.contract.split_encoder.is_none() {
                    return Err(invalid(format!(
                        "lists {} but its contract has no split encoder",
                        g.file
                    )));
                }
            }
            if self.graphs[..i].iter().any(|o| o.file == g.file) {
                return Err(invalid(format!("lists graph {} twice", g.file)));
            }
        }
        let mut required = vec![ENCODER_FILE, FIELD_FILE];
        if self.contract.split_encoder.is_some() {
            required.extend(SPLIT_ENCODER_FILES);
        }
        if let Some(f) = required.iter().find(|f| !self.lists_graph(f)) {
            return Err(invalid(format!("does not list the graph {f}")));
        }
        if self.contract.split_encoder.is_none() {
            if let Some(f) = SPLIT_ENCODER_FILES.iter().find(|f| self.lists_graph(f)) {
                return Err(invalid(format!(
                    "lists {f} but its contract has no split encoder"
                )));
            }
        }
        Ok(())
    }

    /// The contract derived from the configuration, with the split encoder
    /// only where the manifest records it; an error message when the recorded
    /// contract differs from it.
    pub fn contract_checked(&self) -> Result<ModelContract, String> {
        let mut derived = ModelContract::for_config(&self.config);
        if self.contract.split_encoder.is_none() {
            derived.split_encoder = None;
        }
        let recorded = &self.contract;
        let pairs = [
            ("encoder", &recorded.encoder, &derived.encoder),
            ("field", &recorded.field, &derived.field),
        ];
        let split = match (&recorded.split_encoder, &derived.split_encoder) {
            (Some(r), Some(d)) => vec![
                ("encoder head", &r.head, &d.head),
                ("encoder tail", &r.tail, &d.tail),
                ("encoder fusion", &r.fusion, &d.fusion),
            ],
            _ => vec![],
        };
        for (graph, r, d) in pairs.into_iter().chain(split) {
            if r != d {
                return Err(format!(
                    "the {graph} graph's recorded inputs/outputs differ from those its config implies: recorded {}, config implies {}",
                    describe(r),
                    describe(d)
                ));
            }
        }
        Ok(derived)
    }

    /// Refuses an ONNX file in `dir` that the manifest does not list.
    pub fn check_no_unlisted(&self, dir: &Path) -> Result<(), ManifestError> {
        let entries = std::fs::read_dir(dir).map_err(io_err(dir))?;
        for entry in entries {
            let entry = entry.map_err(io_err(dir))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            let onnx = Path::new(name.as_ref())
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("onnx"));
            if onnx && !self.lists_graph(&name) {
                return Err(ManifestError::Unlisted {
                    file: dir.join(name.as_ref()).display().to_string(),
                });
            }
        }
        Ok(())
    }

    fn entry(&self, dir: &Path, file: &str) -> Result<&GraphFile, ManifestError> {
        self.graphs
            .iter()
            .find(|g| g.file == file)
            .ok_or_else(|| ManifestError::Invalid {
                path: dir.join(MANIFEST_FILE).display().to_string(),
                message: format!("does not list the graph {file}"),
            })
    }

    /// Opens a listed graph and checks its size against the manifest.
    fn open_graph(
        &self,
        dir: &Path,
        file: &str,
    ) -> Result<(std::fs::File, PathBuf, &GraphFile), ManifestError> {
        let g = self.entry(dir, file)?;
        let path = dir.join(file);
        let (f, bytes) = open_bounded(&path, MAX_GRAPH_BYTES, "MAX_GRAPH_BYTES")?;
        if bytes != g.bytes {
            return Err(ManifestError::SizeMismatch {
                file: path.display().to_string(),
                expected: g.bytes,
                found: bytes,
            });
        }
        Ok((f, path, g))
    }

    /// Checks a listed graph's size and SHA-256 (streamed).
    pub fn verify_graph(&self, dir: &Path, file: &str) -> Result<(), ManifestError> {
        let (mut f, path, g) = self.open_graph(dir, file)?;
        let found = sha256_reader(&mut f, &path)?;
        check_hash(&path, g, found)
    }

    /// Reads a listed graph into memory and checks its size and SHA-256; the
    /// caller parses these bytes, not the file again.
    pub fn read_graph(&self, dir: &Path, file: &str) -> Result<Vec<u8>, ManifestError> {
        let (f, path, g) = self.open_graph(dir, file)?;
        let mut bytes = Vec::with_capacity(g.bytes as usize);
        f.take(g.bytes)
            .read_to_end(&mut bytes)
            .map_err(io_err(&path))?;
        if bytes.len() as u64 != g.bytes {
            return Err(ManifestError::SizeMismatch {
                file: path.display().to_string(),
                expected: g.bytes,
                found: bytes.len() as u64,
            });
        }
        check_hash(&path, g, sha256_hex(&bytes))?;
        Ok(bytes)
    }

    /// Whether `file` is one of the listed graphs.
    pub fn lists_graph(&self, file: &str) -> bool {
        self.graphs.iter().any(|g| g.file == file)
    }

    /// Whether the split encoder (trunk head, trunk tail, fusion) is in the
    /// contract and all three graphs are listed; older exports have neither.
    pub fn has_split_encoder(&self) -> bool {
        self.contract.split_encoder.is_some()
            && SPLIT_ENCODER_FILES.iter().all(|f| self.lists_graph(f))
    }

    /// The forms trunk graph `trunk` (one of [`TRUNK_FILES`]) is listed in,
    /// with their files: the export's own form (`exporter.conv_form`, the
    /// plain file) first, then the alternatives in [`TRUNK_FORMS`] order.
    /// Empty without the split encoder.
    pub fn trunk_forms(&self, trunk: &str) -> Vec<(String, String)> {
        if !self.has_split_encoder() {
            return Vec::new();
        }
        let mut forms = vec![(self.exporter.conv_form.clone(), trunk.to_string())];
        for form in TRUNK_FORMS {
            let file = trunk_form_file(trunk, form);
            if form != self.exporter.conv_form && self.lists_graph(&file) {
                forms.push((form.to_string(), file));
            }
        }
        forms
    }

    /// Path of a graph file inside `dir`.
    pub fn graph_path(dir: &Path, file: &str) -> PathBuf {
        dir.join(file)
    }

    /// Pretty JSON of the manifest.
    pub fn to_json(&self) -> String {
        // Serialising plain data with string keys cannot fail.
        serde_json::to_string_pretty(self).expect("manifest serialises")
    }
}

fn describe(g: &crate::contract::GraphContract) -> String {
    let specs = |v: &[crate::TensorSpec]| {
        v.iter()
            .map(|s| format!("{}{:?}", s.name, s.shape))
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!("[{}] -> [{}]", specs(&g.inputs), specs(&g.outputs))
}

fn check_hash(path: &Path, g: &GraphFile, found: String) -> Result<(), ManifestError> {
    if found == g.sha256 {
        Ok(())
    } else {
        Err(ManifestError::HashMismatch {
            file: path.display().to_string(),
            expected: g.sha256.clone(),
            found,
        })
    }
}

fn sha256_reader(r: &mut impl Read, path: &Path) -> Result<String, ManifestError> {
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = r.read(&mut buf).map_err(io_err(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}

/// SHA-256 of bytes, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// SHA-256 of a file, lower-case hex, streamed.
pub fn sha256_file(path: &Path) -> Result<String, ManifestError> {
    let mut f = std::fs::File::open(path).map_err(io_err(path))?;
    sha256_reader(&mut f, path)
}

/// Writes a file atomically: a temporary sibling is written, synced and renamed
/// over `path`, and the directory is synced, so readers see the old file or
/// the new one, never a part, and the rename survives a power loss.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ManifestError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io_err(path))?;
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// Syncs a directory, so that renames and removals in it are durable.
pub fn sync_dir(dir: &Path) -> Result<(), ManifestError> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}
