//! Where the tests find their data; shared by the tests crate and the CLI
//! tests of the app package (both sit one folder below the repository root).

use std::path::PathBuf;

/// A reference fixture committed in `tests/fixtures` (copied from the
/// official code's and gsplat's outputs: data, not code).
pub fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures").join(rel)
}

/// A real capture under `../shared/data` (beside the checkout; its licence
/// keeps it out of the repository). `None`, with a line saying the test is
/// skipped and why, when the folder is not there (a clone on its own).
pub fn shared_data(rel: &str) -> Option<PathBuf> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data").join(rel);
    if path.exists() {
        Some(path)
    } else {
        eprintln!(
            "skipped: {} is not there (the real capture lives beside the checkout in ../shared/data; CI has it)",
            path.display()
        );
        None
    }
}
