//! Set-up shared by the root package's system tests.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `neat-rt export <args> --out <model>` and returns `model`; a failed
/// export fails the test with the exporter's stderr.
/// An empty folder `name` under cargo's target tmp dir, for what a test file
/// keeps for its whole run (a model shared through a `static`, which is never
/// dropped: a temporary directory there would be left behind in `/tmp`).
/// The next run of the file empties it again.
#[allow(dead_code)]
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    match std::fs::remove_dir_all(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => panic!("remove {}: {e}", dir.display()),
    }
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("create {}: {e}", dir.display()));
    dir
}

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
