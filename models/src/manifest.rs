//! The manifest written next to exported graphs: what was exported, from what,
//! by which exporter, with a SHA-256 of every graph and of the source weights.
//! The runtime refuses a model directory whose graphs do not match it.

use crate::contract::{ModelContract, MANIFEST_FILE};
use crate::NeatConfig;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Manifest format version understood by this crate.
pub const MANIFEST_FORMAT: u32 = 1;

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
    #[error("{path}: manifest format {found}, this runtime reads format {MANIFEST_FORMAT}")]
    Format {
        /// The manifest file.
        path: String,
        /// Format found.
        found: u32,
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
    /// File name relative to the model directory.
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

/// The manifest of one exported model directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Manifest format version ([`MANIFEST_FORMAT`]).
    pub format: u32,
    /// Name and version of the exporter that wrote the directory.
    pub exporter: String,
    /// The network configuration the graphs were built for.
    pub config: NeatConfig,
    /// Input/output contract of the graphs.
    pub contract: ModelContract,
    /// The graph files with their hashes.
    pub graphs: Vec<GraphFile>,
    /// Source of the weights.
    pub weights: WeightsSource,
}

impl Manifest {
    /// Reads `dir/manifest.json` and checks every graph's SHA-256 against it.
    pub fn load_verified(dir: &Path) -> Result<Self, ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        if !path.is_file() {
            return Err(ManifestError::Missing {
                dir: dir.display().to_string(),
            });
        }
        let text = std::fs::read_to_string(&path).map_err(|source| ManifestError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| ManifestError::Parse {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        if m.format != MANIFEST_FORMAT {
            return Err(ManifestError::Format {
                path: path.display().to_string(),
                found: m.format,
            });
        }
        m.config.validate()?;
        for g in &m.graphs {
            let file = dir.join(&g.file);
            let found = sha256_file(&file)?;
            if found != g.sha256 {
                return Err(ManifestError::HashMismatch {
                    file: file.display().to_string(),
                    expected: g.sha256.clone(),
                    found,
                });
            }
        }
        Ok(m)
    }

    /// Whether `file` is one of the listed (and, after [`Manifest::load_verified`], hash-checked) graphs.
    pub fn lists_graph(&self, file: &str) -> bool {
        self.graphs.iter().any(|g| g.file == file)
    }

    /// Whether the split encoder (trunk head, trunk tail, fusion) is in the
    /// contract and all three graphs are listed; older exports have neither.
    pub fn has_split_encoder(&self) -> bool {
        use crate::contract::{ENCODER_FUSION_FILE, ENCODER_HEAD_FILE, ENCODER_TAIL_FILE};
        self.contract.split_encoder.is_some()
            && [ENCODER_HEAD_FILE, ENCODER_TAIL_FILE, ENCODER_FUSION_FILE]
                .iter()
                .all(|f| self.lists_graph(f))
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

/// SHA-256 of bytes, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// SHA-256 of a file, lower-case hex, streamed.
pub fn sha256_file(path: &Path) -> Result<String, ManifestError> {
    let io = |source| ManifestError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}

/// Writes a file atomically: a temporary sibling is written, synced and renamed
/// over `path`, so readers see the old file or the new one, never a part.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ManifestError> {
    let io = |source| ManifestError::Io {
        path: path.display().to_string(),
        source,
    };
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
    result.map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::FIELD_FILE;

    fn sample(dir: &Path) -> Manifest {
        std::fs::write(dir.join(FIELD_FILE), b"graph").unwrap();
        let cfg = NeatConfig::default();
        Manifest {
            format: MANIFEST_FORMAT,
            exporter: "test".into(),
            contract: ModelContract::for_config(&cfg),
            config: cfg,
            graphs: vec![GraphFile {
                file: FIELD_FILE.into(),
                sha256: sha256_hex(b"graph"),
                bytes: 5,
            }],
            weights: WeightsSource::Seed { seed: 1 },
        }
    }

    #[test]
    fn round_trip_and_hash_check() {
        let dir = tempfile::tempdir().unwrap();
        let m = sample(dir.path());
        write_atomic(&dir.path().join(MANIFEST_FILE), m.to_json().as_bytes()).unwrap();
        assert_eq!(Manifest::load_verified(dir.path()).unwrap(), m);
        std::fs::write(dir.path().join(FIELD_FILE), b"tampered").unwrap();
        let e = Manifest::load_verified(dir.path()).unwrap_err();
        assert!(matches!(e, ManifestError::HashMismatch { .. }), "{e}");
        assert!(e.to_string().contains(FIELD_FILE));
    }

    #[test]
    fn manifest_without_split_encoder_loads() {
        let dir = tempfile::tempdir().unwrap();
        let m = sample(dir.path());
        assert!(!m.has_split_encoder(), "split graphs are not listed");
        let mut v = serde_json::to_value(&m).unwrap();
        v["contract"]
            .as_object_mut()
            .unwrap()
            .remove("split_encoder");
        write_atomic(
            &dir.path().join(MANIFEST_FILE),
            serde_json::to_string(&v).unwrap().as_bytes(),
        )
        .unwrap();
        let back = Manifest::load_verified(dir.path()).unwrap();
        assert_eq!(back.contract.split_encoder, None);
        assert!(!back.has_split_encoder());
    }

    #[test]
    fn missing_manifest_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let e = Manifest::load_verified(dir.path()).unwrap_err();
        assert!(e.to_string().contains("manifest.json"), "{e}");
    }

    #[test]
    fn sha256_known_vector() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
