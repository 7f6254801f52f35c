//! Helpers shared by the end-to-end tests: where the shared data and tools are, and how a
//! test that cannot find them reports that it was skipped (or fails, in CI).
//!
//! Every such skip goes through [`skip`]: it fails the test when the matching `CNS_REQUIRE_*`
//! variable is set (CI), and otherwise records the test and the reason in the file named by
//! `CNS_TEST_SKIPS`, which `scripts/test.sh` prints after the run as "N tests skipped", so a
//! test that did nothing is never counted silently among the passed. (Tests that read
//! `../shared/data` are compiled as ignored without it, see `build/shared_data.rs`.)

pub mod editor;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// What a skipped test lacked, with the variable that turns its absence into a failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Needs {
    /// `../shared/data` (`CNS_REQUIRE_DATA`).
    Data,
    /// A tool: node and the glTF validator, python3 (`CNS_REQUIRE_TOOLS`).
    Tools,
    /// A wgpu adapter (`CNS_REQUIRE_GPU`).
    Gpu,
    /// A trained model in `assets/models` (`CNS_REQUIRE_MODEL`).
    Model,
}

impl Needs {
    /// The environment variable that makes the absence a failure.
    pub fn variable(self) -> &'static str {
        match self {
            Needs::Data => "CNS_REQUIRE_DATA",
            Needs::Tools => "CNS_REQUIRE_TOOLS",
            Needs::Gpu => "CNS_REQUIRE_GPU",
            Needs::Model => "CNS_REQUIRE_MODEL",
        }
    }
}

/// Says that `test` did not run because of `reason`: panics when `needs`' variable is set;
/// otherwise prints it and appends `test: reason` to the file `CNS_TEST_SKIPS` names (one
/// short line per skip, appended whole, so parallel tests do not interleave).
pub fn skip(test: &str, needs: Needs, reason: &str) {
    if std::env::var_os(needs.variable()).is_some() {
        panic!("{test}: {reason}, and {} is set", needs.variable());
    }
    eprintln!("skipped {test}: {reason}");
    if let Some(path) = std::env::var_os("CNS_TEST_SKIPS") {
        record_skip(Path::new(&path), test, reason);
    }
}

/// Appends `test: reason` to the skip list `path`.
fn record_skip(path: &Path, test: &str, reason: &str) {
    use std::io::Write as _;
    let line = format!("{test}: {reason}\n");
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| f.write_all(line.as_bytes()));
    if let Err(e) = written {
        eprintln!("cannot record the skip in {}: {e}", path.display());
    }
}

/// `../shared/data` beside the repository, or `None` (after [`skip`]).
pub fn shared_data(test: &str) -> Option<PathBuf> {
    let dir = repo_root().join("../shared/data");
    if dir.is_dir() {
        return Some(dir);
    }
    skip(test, Needs::Data, "../shared/data not found");
    None
}

/// Validates a glTF/GLB file with the Khronos validator (`tools/validate_gltf.mjs`).
///
/// Returns `None` when node or the validator is not installed (after [`skip`]). Otherwise the
/// validator's JSON summary and whether it found no error.
pub fn validate_gltf(path: &Path) -> Option<(bool, String)> {
    let root = repo_root();
    let script = root.join("tools/validate_gltf.mjs");
    let installed = root.join("node_modules/gltf-validator").is_dir();
    let node_ok = Command::new("node").arg("--version").output().is_ok();
    if !(installed && node_ok && script.is_file()) {
        let test = std::thread::current()
            .name()
            .unwrap_or("glTF validation")
            .to_owned();
        skip(
            &test,
            Needs::Tools,
            "the glTF validator is not installed (run `npm ci`)",
        );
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skips_are_listed_one_line_each() {
        let dir = tempfile::tempdir().expect("temp dir");
        let list = dir.path().join("skips");
        record_skip(&list, "a_test", "no wgpu adapter");
        record_skip(&list, "b_test", "no trained model in assets/models/bench");
        let text = std::fs::read_to_string(&list).expect("reads");
        assert_eq!(
            text,
            "a_test: no wgpu adapter\nb_test: no trained model in assets/models/bench\n"
        );
        assert_eq!(Needs::Gpu.variable(), "CNS_REQUIRE_GPU");
    }
}
