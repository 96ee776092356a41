//! Readers of the weight files: torch.save checkpoints (zip + pickle, parsed
//! with `candle_core::pickle`) and safetensors, and the check of what they
//! hold against the expected parameters of the configuration.
//!
//! # Sizes
//! A file's header claims each tensor's shape and storage; nothing is
//! allocated from those claims before they are checked:
//! - a tensor of an expected key must have exactly the expected shape, a key
//!   the network does not know is never read (it is refused by name);
//! - the element count is computed with overflow checks, and the declared
//!   storage (offset plus elements) must fit in the file's size on disk;
//! - a safetensors file is at most [`MAX_WEIGHTS_FILE_BYTES`], its header is
//!   checked by the `safetensors` crate against the file before any view.

use crate::weights::{is_ignored_key, ParamSpec, WeightTensor, DECODER_PREFIX, ENCODER_PREFIX};
use crate::ExportError;
use std::collections::BTreeMap;
use std::path::Path;

/// Largest safetensors file read, bytes (the official NEAT weights are about 0.2 GB).
pub const MAX_WEIGHTS_FILE_BYTES: u64 = 4 << 30;

/// What a file held for one key, before validation.
pub(crate) enum RawData {
    /// Float32 values, row-major.
    F32(Vec<f32>),
    /// Another element type (its name); not read.
    Dtype(String),
    /// Not read: a key the network does not use, or a shape that differs
    /// from the expected one.
    NotRead,
}

/// One tensor as found in a file, before validation.
pub(crate) struct RawTensor {
    shape: Vec<usize>,
    data: RawData,
}

/// Checks raw tensors against the specs: every key present with the right
/// shape and dtype, finite values; ignored keys dropped; unknown keys refused.
pub(crate) fn validate(
    source_file: &str,
    specs: &[ParamSpec],
    mut raw: BTreeMap<String, RawTensor>,
) -> Result<BTreeMap<String, WeightTensor>, ExportError> {
    let mut out = BTreeMap::new();
    for spec in specs {
        let Some(t) = raw.remove(&spec.key) else {
            return Err(ExportError::MissingKey {
                source_file: source_file.to_string(),
                key: spec.key.clone(),
                expected: spec.shape.clone(),
            });
        };
        if let RawData::Dtype(found) = t.data {
            return Err(ExportError::Dtype {
                source_file: source_file.to_string(),
                key: spec.key.clone(),
                found,
                shape: t.shape,
            });
        }
        if t.shape != spec.shape {
            return Err(ExportError::Shape {
                source_file: source_file.to_string(),
                key: spec.key.clone(),
                expected: spec.shape.clone(),
                found: t.shape,
            });
        }
        let RawData::F32(data) = t.data else {
            return Err(ExportError::Unreadable {
                path: source_file.to_string(),
                message: format!("tensor `{}` was not read", spec.key),
            });
        };
        if let Some(index) = data.iter().position(|v| !v.is_finite()) {
            return Err(ExportError::NonFinite {
                source_file: source_file.to_string(),
                key: spec.key.clone(),
                index,
            });
        }
        out.insert(
            spec.key.clone(),
            WeightTensor {
                shape: t.shape,
                data,
            },
        );
    }
    if let Some((key, t)) = raw.into_iter().find(|(k, _)| !is_ignored_key(k)) {
        return Err(ExportError::UnexpectedKey {
            source_file: source_file.to_string(),
            key,
            shape: t.shape,
        });
    }
    Ok(out)
}

/// Checks float32 tensors against `specs` (every key present with its shape,
/// finite values; ignored keys dropped; unknown keys refused), for callers
/// that assemble a parameter set themselves.
pub fn validate_tensors(
    source_file: &str,
    specs: &[ParamSpec],
    tensors: BTreeMap<String, WeightTensor>,
) -> Result<BTreeMap<String, WeightTensor>, ExportError> {
    let raw = tensors
        .into_iter()
        .map(|(k, t)| {
            (
                k,
                RawTensor {
                    shape: t.shape,
                    data: RawData::F32(t.data),
                },
            )
        })
        .collect();
    validate(source_file, specs, raw)
}

/// Checks a checkpoint tensor's declared size before it is read: element
/// count without overflow, and offset plus elements within the declared
/// storage, which must itself fit in the file.
fn check_storage(
    name: &str,
    key: &str,
    info: &candle_core::pickle::TensorInfo,
    file_bytes: u64,
) -> Result<(), ExportError> {
    let dims = info.layout.dims();
    let elem = info.dtype.size_in_bytes() as u64;
    let too_big = |what: String| ExportError::Unreadable {
        path: name.to_string(),
        message: format!("tensor `{key}` of shape {dims:?}: {what}"),
    };
    let elements = dims
        .iter()
        .try_fold(1u64, |n, &d| n.checked_mul(d as u64))
        .ok_or_else(|| too_big("element count overflows".into()))?;
    let storage_bytes = (info.storage_size as u64)
        .checked_mul(elem)
        .ok_or_else(|| too_big("storage size overflows".into()))?;
    let end = elements
        .checked_mul(elem)
        .and_then(|b| b.checked_add(info.layout.start_offset() as u64))
        .ok_or_else(|| too_big("size overflows".into()))?;
    if end > storage_bytes || storage_bytes > file_bytes {
        return Err(too_big(format!(
            "needs {end} bytes of a storage of {} elements ({storage_bytes} bytes), and the file holds {file_bytes} bytes",
            info.storage_size
        )));
    }
    Ok(())
}

/// Reads the tensors of a torch.save checkpoint (zip + pickle). With `specs`,
/// a tensor whose key is not expected, or whose shape differs from the
/// expected one, is not read (the validation then names it); every tensor
/// read has its storage checked against the file size first.
pub(crate) fn read_pth(
    path: &Path,
    specs: Option<&[ParamSpec]>,
) -> Result<BTreeMap<String, RawTensor>, ExportError> {
    use candle_core::DType;
    let name = path.display().to_string();
    if !path.is_file() {
        return Err(ExportError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        ));
    }
    let unreadable = |e: candle_core::Error| ExportError::Unreadable {
        path: name.clone(),
        message: e.to_string(),
    };
    // torch.save writes a zip archive since PyTorch 1.6; tell the older format
    // and a damaged file apart so the user knows what to do.
    let file_bytes;
    {
        use std::io::Read;
        let mut magic = [0u8; 4];
        let mut f = std::fs::File::open(path).map_err(|e| ExportError::io(path, e))?;
        file_bytes = f.metadata().map_err(|e| ExportError::io(path, e))?.len();
        let n = f.read(&mut magic).map_err(|e| ExportError::io(path, e))?;
        if n < 4 || &magic != b"PK\x03\x04" {
            return Err(ExportError::Unreadable {
                path: name,
                message: "not a zip-format torch.save file (legacy pre-1.6 / non-zip format?); \
                          re-save it with torch.save(..., _use_new_zipfile_serialization=True)"
                    .into(),
            });
        }
    }
    let unreadable_zip = |e: candle_core::Error| ExportError::Unreadable {
        path: name.clone(),
        message: format!("corrupt or truncated checkpoint: {e}"),
    };
    let pth = candle_core::pickle::PthTensors::new(path, None).map_err(unreadable_zip)?;
    if pth.tensor_infos().is_empty() {
        return Err(ExportError::Unreadable {
            path: name,
            message: "no tensors found (expected a state_dict saved with torch.save)".into(),
        });
    }
    let mut out = BTreeMap::new();
    let mut keys: Vec<&String> = pth.tensor_infos().keys().collect();
    keys.sort();
    for key in keys {
        let info = &pth.tensor_infos()[key];
        let shape = info.layout.dims().to_vec();
        let wanted = match specs {
            None => !is_ignored_key(key),
            Some(specs) => specs.iter().any(|s| &s.key == key && s.shape == shape),
        };
        let data = if info.dtype != DType::F32 {
            RawData::Dtype(format!("{:?}", info.dtype).to_lowercase())
        } else if !wanted {
            RawData::NotRead
        } else {
            check_storage(&name, key, info, file_bytes)?;
            let t = pth
                .get(key)
                .map_err(unreadable)?
                .ok_or_else(|| ExportError::Unreadable {
                    path: name.clone(),
                    message: format!("tensor `{key}` listed but not readable"),
                })?;
            RawData::F32(
                t.flatten_all()
                    .and_then(|t| t.to_vec1::<f32>())
                    .map_err(unreadable)?,
            )
        };
        out.insert(key.clone(), RawTensor { shape, data });
    }
    Ok(out)
}

/// Reads every float32 tensor of a torch.save checkpoint (zip format), by key.
/// Keys the network never uses ([`is_ignored_key`]) are dropped; any other
/// non-float32 tensor is refused with an error naming its key and dtype.
/// Each tensor's storage is checked against the file size before it is read.
pub fn read_checkpoint_tensors(path: &Path) -> Result<BTreeMap<String, WeightTensor>, ExportError> {
    let mut out = BTreeMap::new();
    for (key, raw) in read_pth(path, None)? {
        if is_ignored_key(&key) {
            continue;
        }
        match raw.data {
            RawData::F32(data) => {
                out.insert(
                    key,
                    WeightTensor {
                        shape: raw.shape,
                        data,
                    },
                );
            }
            RawData::Dtype(found) => {
                return Err(ExportError::Dtype {
                    source_file: path.display().to_string(),
                    key,
                    found,
                    shape: raw.shape,
                })
            }
            RawData::NotRead => {}
        }
    }
    Ok(out)
}

/// Puts the file's key (with its `encoder.`/`decoder.` prefix) back into an error.
fn prefixed(e: ExportError, prefix: &str) -> ExportError {
    let p = |key: String| format!("{prefix}{key}");
    match e {
        ExportError::MissingKey {
            source_file,
            key,
            expected,
        } => ExportError::MissingKey {
            source_file,
            key: p(key),
            expected,
        },
        ExportError::Shape {
            source_file,
            key,
            expected,
            found,
        } => ExportError::Shape {
            source_file,
            key: p(key),
            expected,
            found,
        },
        ExportError::Dtype {
            source_file,
            key,
            found,
            shape,
        } => ExportError::Dtype {
            source_file,
            key: p(key),
            found,
            shape,
        },
        ExportError::NonFinite {
            source_file,
            key,
            index,
        } => ExportError::NonFinite {
            source_file,
            key: p(key),
            index,
        },
        ExportError::UnexpectedKey {
            source_file,
            key,
            shape,
        } => ExportError::UnexpectedKey {
            source_file,
            key: p(key),
            shape,
        },
        other => other,
    }
}

type TensorMap = BTreeMap<String, WeightTensor>;

/// Reads one safetensors file with `encoder.<key>` / `decoder.<key>` names
/// and validates both halves against their specs.
pub(crate) fn read_safetensors(
    path: &Path,
    encoder_specs: &[ParamSpec],
    decoder_specs: &[ParamSpec],
) -> Result<(TensorMap, TensorMap), ExportError> {
    use std::io::Read;
    let name = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| ExportError::io(path, e))?;
    let file_bytes = f.metadata().map_err(|e| ExportError::io(path, e))?.len();
    if file_bytes > MAX_WEIGHTS_FILE_BYTES {
        return Err(ExportError::Unreadable {
            path: name,
            message: format!(
                "{file_bytes} bytes exceeds the limit of {MAX_WEIGHTS_FILE_BYTES} bytes (MAX_WEIGHTS_FILE_BYTES)"
            ),
        });
    }
    let mut bytes = Vec::with_capacity(file_bytes as usize);
    f.take(MAX_WEIGHTS_FILE_BYTES)
        .read_to_end(&mut bytes)
        .map_err(|e| ExportError::io(path, e))?;
    // The header's offsets and shapes are checked against the buffer here.
    let st =
        safetensors::SafeTensors::deserialize(&bytes).map_err(|e| ExportError::Unreadable {
            path: name.clone(),
            message: e.to_string(),
        })?;
    let mut enc = BTreeMap::new();
    let mut dec = BTreeMap::new();
    for (full, view) in st.tensors() {
        let shape = view.shape().to_vec();
        let (map, specs, key) = if let Some(k) = full.strip_prefix(ENCODER_PREFIX) {
            (&mut enc, encoder_specs, k)
        } else if let Some(k) = full.strip_prefix(DECODER_PREFIX) {
            (&mut dec, decoder_specs, k)
        } else {
            return Err(ExportError::UnexpectedKey {
                source_file: name,
                key: full,
                shape,
            });
        };
        let wanted = specs.iter().any(|s| s.key == key && s.shape == shape);
        let data = if view.dtype() != safetensors::Dtype::F32 {
            RawData::Dtype(format!("{:?}", view.dtype()).to_lowercase())
        } else if !wanted {
            RawData::NotRead
        } else {
            RawData::F32(
                view.data()
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
            )
        };
        map.insert(key.to_string(), RawTensor { shape, data });
    }
    let encoder = validate(&name, encoder_specs, enc).map_err(|e| prefixed(e, ENCODER_PREFIX))?;
    let decoder = validate(&name, decoder_specs, dec).map_err(|e| prefixed(e, DECODER_PREFIX))?;
    Ok((encoder, decoder))
}
