//! Finds (creating it if needed) the venv with the controller vendor's Python client; shared
//! by the client crate's and the mock's interop tests.

use std::path::PathBuf;
use std::sync::OnceLock;

pub fn repo_root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The venv's python. Without it the interop tests would prove nothing, so they fail, unless
/// `PAINTER_ALLOW_NO_VENDOR=1` says the caller knows (then None, after a loud note).
pub fn vendor_python() -> Option<PathBuf> {
    static PY: OnceLock<Option<PathBuf>> = OnceLock::new();
    PY.get_or_init(|| {
        let venv = std::env::var_os("MOTORCORTEX_VENV")
            .map(PathBuf::from)
            .unwrap_or_else(|| repo_root().join("deploy/.venv-motorcortex"));
        let status = std::process::Command::new("bash")
            .arg(repo_root().join("deploy/setup-venv.sh"))
            .arg(&venv)
            .status();
        match status {
            Ok(s) if s.success() => Some(venv.join("bin/python")),
            other => {
                let why = format!(
                    "deploy/setup-venv.sh could not create the venv with the vendor's \
                     motorcortex-python ({other:?})"
                );
                assert!(
                    std::env::var("PAINTER_ALLOW_NO_VENDOR").is_ok_and(|v| v == "1"),
                    "{why}; set PAINTER_ALLOW_NO_VENDOR=1 to skip the vendor interop tests"
                );
                eprintln!(
                    "\n!!!! SKIPPING Motorcortex vendor interop: {why}. Nothing was tested here.\n"
                );
                None
            }
        }
    })
    .clone()
}
