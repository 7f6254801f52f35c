//! Where the shipped assets live: `CNS_EDIT_ASSETS` when set, else the `assets/` folder of the
//! workspace the binary was built in (found from the executable's location, then from the
//! build-time manifest directory), so `cargo run` and the tests find the shipped model.

use std::path::{Path, PathBuf};

/// Environment variable overriding the assets folder.
pub const ASSETS_ENV: &str = "CNS_EDIT_ASSETS";

/// The assets folder (it may not exist on a clone without trained weights).
pub fn assets_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(ASSETS_ENV) {
        return PathBuf::from(dir);
    }
    // target/<profile>/cns-edit -> the workspace root two or three levels up.
    if let Ok(exe) = std::env::current_exe() {
        for ancestor in exe.ancestors().skip(1).take(4) {
            let candidate = ancestor.join("assets");
            if candidate.join("models").is_dir() {
                return candidate;
            }
        }
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets")
}

/// The shipped model folder of a category (`assets/models/<category>`).
pub fn model_dir(category: &str) -> PathBuf {
    assets_dir().join("models").join(category)
}
