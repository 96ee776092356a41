//! Set-up shared by the root package's system tests.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `neat-rt export <args> --out <model>` and returns `model`; a failed
/// export fails the test with the exporter's stderr.
pub fn export_model<S: AsRef<OsStr>>(args: &[S], model: &Path) -> PathBuf {
    let out = Command::new(env!("CARGO_BIN_EXE_neat-rt"))
        .arg("export")
        .args(args)
        .arg("--out")
        .arg(model)
        .output()
        .expect("run neat-rt export");
    assert!(
        out.status.success(),
        "export failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    model.to_path_buf()
}
