//! Set-up shared by the crate's unit tests.

/// A fresh temporary directory holding one file `name` with `contents`: the
/// stand-in for a kernel or recorder file a test points the code at. The
/// directory and the file go when the returned guard drops.
pub(crate) fn dir_with_file(
    name: &str,
    contents: &[u8],
) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let path = dir.path().join(name);
    std::fs::write(&path, contents).expect("a file in the temporary directory");
    (dir, path)
}
