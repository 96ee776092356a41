//! The manifest's integrity rules: hashes and sizes of every listed graph,
//! unlisted ONNX files, edited shapes, config hash and graph names, bounds.

use neat_models::contract::{ENCODER_FILE, ENCODER_TAIL_FILE, FIELD_FILE, MANIFEST_FILE};
use neat_models::manifest::{
    sha256_hex, write_atomic, Exporter, GraphFile, ManifestError, WeightsSource, GRAPH_FILES,
    MAX_MANIFEST_BYTES, SPLIT_ENCODER_FILES,
};
use neat_models::{Manifest, NeatConfig};
use std::path::Path;

fn exporter() -> Exporter {
    Exporter {
        name: "test".into(),
        version: "0".into(),
        field_form: "factored".into(),
        conv_form: "direct".into(),
    }
}

/// A model directory with every graph file (dummy bytes) and its manifest.
fn sample(dir: &Path) -> Manifest {
    let graphs = GRAPH_FILES
        .iter()
        .map(|f| {
            std::fs::write(dir.join(f), f.as_bytes()).unwrap();
            GraphFile {
                file: f.to_string(),
                sha256: sha256_hex(f.as_bytes()),
                bytes: f.len() as u64,
            }
        })
        .collect();
    let m = Manifest::new(
        exporter(),
        NeatConfig::default(),
        graphs,
        WeightsSource::Seed { seed: 1 },
    );
    write_atomic(&dir.join(MANIFEST_FILE), m.to_json().as_bytes()).unwrap();
    m
}

fn rewrite(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(MANIFEST_FILE);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    write_atomic(&path, serde_json::to_string(&v).unwrap().as_bytes()).unwrap();
}

#[test]
fn round_trip_and_hash_check() {
    let dir = tempfile::tempdir().unwrap();
    let m = sample(dir.path());
    assert_eq!(Manifest::load_verified(dir.path()).unwrap(), m);
    assert!(m.has_split_encoder());
    assert_eq!(m.read_graph(dir.path(), FIELD_FILE).unwrap(), b"field.onnx");
    // A listed graph the encoder mode never runs is verified too.
    std::fs::write(dir.path().join(ENCODER_TAIL_FILE), b"encoder_tail.onnX").unwrap();
    let e = Manifest::load_verified(dir.path()).unwrap_err();
    assert!(matches!(e, ManifestError::HashMismatch { .. }), "{e}");
    assert!(e.to_string().contains(ENCODER_TAIL_FILE), "{e}");
    std::fs::write(dir.path().join(FIELD_FILE), b"tampered!!").unwrap();
    let e = m.read_graph(dir.path(), FIELD_FILE).unwrap_err();
    assert!(matches!(e, ManifestError::HashMismatch { .. }), "{e}");
    std::fs::write(dir.path().join(FIELD_FILE), b"longer tampered").unwrap();
    let e = m.verify_graph(dir.path(), FIELD_FILE).unwrap_err();
    assert!(matches!(e, ManifestError::SizeMismatch { .. }), "{e}");
    assert!(e.to_string().contains(FIELD_FILE), "{e}");
}

#[test]
fn unlisted_onnx_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    sample(dir.path());
    std::fs::write(dir.path().join("notes.txt"), b"kept").unwrap();
    Manifest::load(dir.path()).unwrap();
    std::fs::write(dir.path().join("extra.ONNX"), b"x").unwrap();
    let e = Manifest::load(dir.path()).unwrap_err();
    assert!(matches!(e, ManifestError::Unlisted { .. }), "{e}");
    assert!(e.to_string().contains("extra.ONNX"), "{e}");
    std::fs::remove_file(dir.path().join("extra.ONNX")).unwrap();
    // A graph removed from the list while its file stays is unlisted.
    rewrite(dir.path(), |v| {
        v["graphs"].as_array_mut().unwrap().remove(0);
    });
    let e = Manifest::load(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("encoder.onnx") && e.contains("not listed"),
        "{e}"
    );
    std::fs::remove_file(dir.path().join(ENCODER_FILE)).unwrap();
    let e = Manifest::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("does not list the graph encoder.onnx"), "{e}");
}

#[test]
fn edited_shapes_config_and_names_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    sample(dir.path());
    rewrite(dir.path(), |v| {
        v["contract"]["encoder"]["inputs"][0]["shape"][3] = 100000.into();
    });
    let e = Manifest::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("encoder graph") && e.contains("100000"), "{e}");

    sample(dir.path());
    rewrite(dir.path(), |v| v["config"]["light_x_steps"] = 8.into());
    let e = Manifest::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("config_sha256"), "{e}");

    sample(dir.path());
    rewrite(dir.path(), |v| {
        v["graphs"][1]["file"] = "../field.onnx".into()
    });
    std::fs::remove_file(dir.path().join(FIELD_FILE)).unwrap();
    let e = Manifest::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("../field.onnx"), "{e}");

    sample(dir.path());
    rewrite(dir.path(), |v| v["format"] = 1.into());
    let e = Manifest::load(dir.path()).unwrap_err();
    assert!(matches!(e, ManifestError::Format { found: 1, .. }), "{e}");
}

#[test]
fn oversized_manifest_is_refused_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let f = std::fs::File::create(dir.path().join(MANIFEST_FILE)).unwrap();
    f.set_len(MAX_MANIFEST_BYTES + 1).unwrap();
    let e = Manifest::load(dir.path()).unwrap_err();
    assert!(matches!(e, ManifestError::TooLarge { .. }), "{e}");
    assert!(e.to_string().contains("MAX_MANIFEST_BYTES"), "{e}");
}

#[test]
fn manifest_without_split_encoder_loads() {
    let dir = tempfile::tempdir().unwrap();
    sample(dir.path());
    rewrite(dir.path(), |v| {
        v["contract"]
            .as_object_mut()
            .unwrap()
            .remove("split_encoder");
        v["graphs"].as_array_mut().unwrap().truncate(2);
    });
    for f in SPLIT_ENCODER_FILES {
        std::fs::remove_file(dir.path().join(f)).unwrap();
    }
    let back = Manifest::load_verified(dir.path()).unwrap();
    assert_eq!(back.contract.split_encoder, None);
    assert!(!back.has_split_encoder());
    assert_eq!(back.contract_checked().unwrap(), back.contract);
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

#[test]
fn trunk_graphs_in_other_forms_are_listed_verified_and_named() {
    use neat_models::contract::ENCODER_HEAD_FILE;
    use neat_models::manifest::{parse_trunk_form_file, trunk_form_file};
    let dir = tempfile::tempdir().unwrap();
    let mut m = sample(dir.path());
    let alt = trunk_form_file(ENCODER_HEAD_FILE, "winograd4");
    assert_eq!(alt, "encoder_head.winograd4.onnx");
    assert_eq!(
        parse_trunk_form_file(&alt),
        Some((ENCODER_HEAD_FILE, "winograd4"))
    );
    assert_eq!(parse_trunk_form_file("encoder_fusion.direct.onnx"), None);
    std::fs::write(dir.path().join(&alt), b"alt").unwrap();
    // Present but not listed: refused like any unlisted graph.
    let e = Manifest::load(dir.path()).unwrap_err();
    assert!(matches!(e, ManifestError::Unlisted { .. }), "{e}");
    m.graphs.push(GraphFile {
        file: alt.clone(),
        sha256: sha256_hex(b"alt"),
        bytes: 3,
    });
    write_atomic(&dir.path().join(MANIFEST_FILE), m.to_json().as_bytes()).unwrap();
    let loaded = Manifest::load_verified(dir.path()).unwrap();
    assert_eq!(
        loaded.trunk_forms(ENCODER_HEAD_FILE),
        vec![
            ("direct".to_string(), ENCODER_HEAD_FILE.to_string()),
            ("winograd4".to_string(), alt.clone()),
        ]
    );
    std::fs::write(dir.path().join(&alt), b"ALT").unwrap();
    let e = Manifest::load_verified(dir.path()).unwrap_err();
    assert!(matches!(e, ManifestError::HashMismatch { .. }), "{e}");
    // The export's own form listed again under an alternative name is refused.
    let own = trunk_form_file(ENCODER_HEAD_FILE, "direct");
    std::fs::remove_file(dir.path().join(&alt)).unwrap();
    rewrite(dir.path(), |v| {
        v["graphs"][5]["file"] = serde_json::json!(own);
    });
    let e = Manifest::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("the form of encoder_head.onnx itself"), "{e}");
}
