//! Helpers shared by the end-to-end tests: where the shared data and tools are, and how a
//! test that cannot find them reports that it was skipped (or fails, in CI).

pub mod editor;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `../shared/data` beside the repository, or `None` (after printing that the test is
/// skipped). Panics when `CNS_REQUIRE_DATA` is set, so CI never skips silently.
pub fn shared_data(test: &str) -> Option<PathBuf> {
    let dir = repo_root().join("../shared/data");
    if dir.is_dir() {
        return Some(dir);
    }
    if std::env::var_os("CNS_REQUIRE_DATA").is_some() {
        panic!(
            "{test}: {} not found and CNS_REQUIRE_DATA is set",
            dir.display()
        );
    }
    eprintln!("skipped {test}: ../shared/data not found");
    None
}

/// Validates a glTF/GLB file with the Khronos validator (`tools/validate_gltf.mjs`).
///
/// Returns `None` when node or the validator is not installed (after printing that the check
/// is skipped); panics then if `CNS_REQUIRE_TOOLS` is set. Otherwise the validator's JSON
/// summary and whether it found no error.
pub fn validate_gltf(path: &Path) -> Option<(bool, String)> {
    let root = repo_root();
    let script = root.join("tools/validate_gltf.mjs");
    let installed = root.join("node_modules/gltf-validator").is_dir();
    let node_ok = Command::new("node").arg("--version").output().is_ok();
    if !(installed && node_ok && script.is_file()) {
        if std::env::var_os("CNS_REQUIRE_TOOLS").is_some() {
            panic!("glTF validator not installed (run `npm ci`) and CNS_REQUIRE_TOOLS is set");
        }
        eprintln!("skipped glTF validation: run `npm ci` to install gltf-validator");
        return None;
    }
    let out = Command::new("node")
        .arg(&script)
        .arg(path)
        .output()
        .expect("node runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Some((out.status.success(), text))
}
