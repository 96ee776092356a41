//! Re-exporting into an existing model directory replaces only what the
//! exporter owns: user files stay, a symlinked directory stays a symlink,
//! stale temporaries of killed runs are removed, graphs the old manifest
//! listed and the new export does not write are removed.

use neat_export::{export_model, ExportError, ExportExtras, ExportOptions, WeightSet};
use neat_models::contract::{FIELD_FILE, MANIFEST_FILE};
use neat_models::manifest::WeightsSource;
use neat_models::{Manifest, NeatConfig};
use std::path::Path;

fn small() -> NeatConfig {
    NeatConfig {
        crop_px: 64,
        vert_anchors: 2,
        horz_anchors: 2,
        ..NeatConfig::default()
    }
}

fn export(out: &Path, seed: u64) -> Result<Manifest, ExportError> {
    let cfg = small();
    let w = WeightSet::seeded(seed, &cfg).unwrap();
    let opts = ExportOptions {
        verify_with_tract: false,
        ..ExportOptions::default()
    };
    export_model(
        &w,
        WeightsSource::Seed { seed },
        &cfg,
        out,
        opts,
        ExportExtras::None,
    )
}

/// A process id that is not running (beyond the kernel's default pid_max).
const DEAD_PID: u32 = 4_194_305;

#[test]
fn user_files_are_kept_and_stale_temporaries_removed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model");
    export(&out, 1).unwrap();
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    std::fs::create_dir(out.join("calibration")).unwrap();
    std::fs::write(out.join("calibration/cam.json"), b"{}").unwrap();
    // Left by killed runs: a temporary sibling, an old-style one, a temp file inside.
    let stale = dir.path().join(format!(".model.tmp-{DEAD_PID}"));
    std::fs::create_dir(&stale).unwrap();
    std::fs::write(stale.join(FIELD_FILE), vec![0u8; 1024]).unwrap();
    let stale_prev = dir.path().join(format!(".model.prev.tmp-{DEAD_PID}"));
    std::fs::create_dir(&stale_prev).unwrap();
    let stale_file = out.join(format!(".manifest.json.tmp-{DEAD_PID}"));
    std::fs::write(&stale_file, b"{").unwrap();
    // A graph an older export listed that this one does not write.
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join(MANIFEST_FILE)).unwrap()).unwrap();
    m["graphs"].as_array_mut().unwrap().push(serde_json::json!({
        "file": "field_old.onnx", "sha256": "00", "bytes": 1
    }));
    std::fs::write(out.join(MANIFEST_FILE), m.to_string()).unwrap();
    std::fs::write(out.join("field_old.onnx"), b"x").unwrap();

    let m2 = export(&out, 2).unwrap();
    assert_eq!(Manifest::load_verified(&out).unwrap(), m2);
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    assert!(out.join("calibration/cam.json").is_file());
    assert!(
        !out.join("field_old.onnx").exists(),
        "old listed graph removed"
    );
    assert!(!stale.exists() && !stale_prev.exists() && !stale_file.exists());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "no temporary left behind: {names:?}");
}

#[test]
fn symlinked_model_dir_stays_a_symlink() {
    let dir = tempfile::tempdir().unwrap();
    let real = dir.path().join("store/model-v1");
    export(&real, 1).unwrap();
    let link = dir.path().join("model");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let m = export(&link, 2).unwrap();
    assert!(link.symlink_metadata().unwrap().file_type().is_symlink());
    assert_eq!(Manifest::load_verified(&real).unwrap(), m);
    assert_eq!(Manifest::load_verified(&link).unwrap(), m);
    let dangling = dir.path().join("dangling");
    std::os::unix::fs::symlink(dir.path().join("nothing"), &dangling).unwrap();
    let e = export(&dangling, 1).unwrap_err();
    assert!(matches!(e, ExportError::Output { .. }), "{e}");
    assert!(e.to_string().contains("dangling"), "{e}");
}
