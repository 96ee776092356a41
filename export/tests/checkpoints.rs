//! The torch.save checkpoint reader on real `.pth` fixtures (made by the
//! PyTorch reference, tests/fixtures/pth/README.md) and its errors.

use neat_export::weights::read_checkpoint_tensors;
use neat_export::{ExportError, WeightSet};
use neat_models::NeatConfig;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/pth")
        .join(name)
}

fn expected(name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(fixture(name)).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn sha256_le(v: &[f32]) -> String {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    neat_models::manifest::sha256_hex(&bytes)
}

fn check_against_json(
    tensors: &std::collections::BTreeMap<String, neat_export::WeightTensor>,
    json: &str,
) {
    let exp = expected(json);
    let exp = exp.as_object().unwrap();
    let mut checked = 0;
    for (key, e) in exp {
        if e["dtype"] != "float32" || neat_export::weights::is_ignored_key(key) {
            assert!(!tensors.contains_key(key), "{key} must be dropped");
            continue;
        }
        let t = tensors.get(key).unwrap_or_else(|| panic!("{key} not read"));
        let shape: Vec<usize> = e["shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(t.shape, shape, "{key}");
        assert_eq!(
            sha256_le(&t.data),
            e["sha256_le"].as_str().unwrap(),
            "{key} bytes"
        );
        let head: Vec<f32> = e["head"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(&t.data[..head.len()], &head[..], "{key}");
        checked += 1;
    }
    assert!(checked > 0);
    assert_eq!(tensors.len(), checked, "no extra tensors");
}

#[test]
fn reads_float32_tensors_bit_exactly_and_drops_ignored_keys() {
    let t = read_checkpoint_tensors(&fixture("encoder_small.pth")).unwrap();
    check_against_json(&t, "encoder_small.json");
    assert!(!t.contains_key("img_emb.features.bn1.num_batches_tracked"));
    assert!(!t.keys().any(|k| k.starts_with("img_emb.features.fc.")));
    assert_eq!(t["vel_emb.weight"].shape, vec![8, 1]);
}

#[test]
fn honours_storage_offsets_of_views() {
    let t = read_checkpoint_tensors(&fixture("encoder_small_views.pth")).unwrap();
    let w: Vec<f32> = (0..8).map(|i| 1.0 + 0.25 * i as f32).collect();
    let b: Vec<f32> = (0..8).map(|i| 3.0 + 0.25 * i as f32).collect();
    assert_eq!(t["vel_emb.weight"].data, w);
    assert_eq!(t["vel_emb.bias"].data, b);
    assert_eq!(t["pos_emb"].data[..3], [0.0, 0.25, 0.5]);
    check_against_json(&t, "encoder_small_views.json");
}

#[test]
fn float64_tensor_is_refused_naming_key_and_dtype() {
    let e = read_checkpoint_tensors(&fixture("encoder_small_float64.pth")).unwrap_err();
    assert!(matches!(e, ExportError::Dtype { .. }), "{e}");
    let s = e.to_string();
    assert!(
        s.contains("vel_emb.weight") && s.contains("f64") && s.contains("[8, 1]"),
        "{s}"
    );
}

#[test]
fn truncated_and_legacy_files_are_refused_by_name() {
    let p = fixture("encoder_small_truncated.pth");
    let e = read_checkpoint_tensors(&p).unwrap_err();
    assert!(matches!(e, ExportError::Unreadable { .. }), "{e}");
    let s = e.to_string();
    assert!(
        s.contains("encoder_small_truncated.pth") && s.contains("truncated"),
        "{s}"
    );

    let e = read_checkpoint_tensors(&fixture("encoder_small_legacy.pth")).unwrap_err();
    let s = e.to_string();
    assert!(s.contains("legacy") && s.contains("non-zip"), "{s}");

    let e = read_checkpoint_tensors(&fixture("does_not_exist.pth")).unwrap_err();
    assert!(
        matches!(e, ExportError::Io { .. }) && e.to_string().contains("does_not_exist.pth"),
        "{e}"
    );
}

fn tiny_cfg() -> NeatConfig {
    NeatConfig::from_file(&fixture("tiny.toml")).unwrap()
}

#[test]
fn tiny_decoder_checkpoint_matches_the_config() {
    let t = read_checkpoint_tensors(&fixture("decoder_tiny.pth")).unwrap();
    check_against_json(&t, "decoder_tiny.json");
    // Every expected decoder key of tiny.toml is present with its shape, nothing else.
    let specs = neat_export::weights::decoder_specs(&tiny_cfg());
    assert_eq!(specs.len(), t.len());
    for s in &specs {
        assert_eq!(t[&s.key].shape, s.shape, "{}", s.key);
    }
}

/// Runs the full checkpoint path with a seeded, saved encoder so that decoder errors surface.
fn load_with_decoder(decoder: &str) -> Result<WeightSet, ExportError> {
    // The encoder fixture is partial: the full reader must name its first missing key.
    WeightSet::from_checkpoints(
        &fixture("encoder_small.pth"),
        &fixture(decoder),
        &tiny_cfg(),
    )
}

#[test]
fn small_encoder_checkpoint_is_refused_with_key_and_both_shapes() {
    let e = load_with_decoder("decoder_tiny.pth").unwrap_err();
    assert!(matches!(e, ExportError::Shape { .. }), "{e}");
    let s = e.to_string();
    assert!(
        s.contains("encoder_small.pth")
            && s.contains("img_emb.features.conv1.weight")
            && s.contains("[64, 3, 7, 7]")
            && s.contains("[4, 3, 3, 3]"),
        "{s}"
    );
}

#[test]
fn decoder_missing_key_and_bad_shape_are_named() {
    let specs = neat_export::weights::decoder_specs(&tiny_cfg());
    let check = |file: &str| {
        let t = read_checkpoint_tensors(&fixture(file)).unwrap();
        let raw = t.into_iter().collect();
        neat_export::weights::validate_tensors(file, &specs, raw)
    };
    check("decoder_tiny.pth").unwrap();
    let e = check("decoder_tiny_missing_key.pth").unwrap_err();
    assert!(matches!(e, ExportError::MissingKey { .. }), "{e}");
    assert!(
        e.to_string().contains("blocks.0.bn_1.conv_beta.weight"),
        "{e}"
    );
    assert!(e.to_string().contains("[8, 512, 1]"), "{e}");
    let e = check("decoder_tiny_bad_shape.pth").unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, ExportError::Shape { .. }), "{e}");
    assert!(
        s.contains("fc_att.weight") && s.contains("[1, 8, 1]") && s.contains("[2, 8, 1]"),
        "{s}"
    );
}

#[test]
fn export_from_a_bad_checkpoint_writes_nothing() {
    use neat_export::export::{export_from, WeightsInput};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model");
    let input = WeightsInput::Checkpoints {
        encoder: fixture("encoder_small_truncated.pth"),
        decoder: fixture("decoder_tiny.pth"),
    };
    let e = export_from(&input, &tiny_cfg(), &out, Default::default()).unwrap_err();
    assert!(e.to_string().contains("encoder_small_truncated.pth"), "{e}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written"
    );
}
