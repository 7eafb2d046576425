//! Finds (creating it if needed) the venv with the controller vendor's Python client.

use std::path::PathBuf;
use std::sync::OnceLock;

pub fn repo_root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The venv's python, or None after printing loudly why the interop test cannot run.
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
                eprintln!(
                    "\n!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n\
                     SKIPPING Motorcortex vendor interop: deploy/setup-venv.sh could not create\n\
                     the venv with motorcortex-python ({other:?}). Nothing was tested here.\n\
                     !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n"
                );
                None
            }
        }
    })
    .clone()
}
