//! What several test modules share.

use std::path::PathBuf;

/// A photo of `tests/fixtures/` at the workspace root (licences in its LICENSES.md).
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures").join(name)
}
