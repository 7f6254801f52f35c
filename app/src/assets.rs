//! Where the shipped assets live: `CNS_EDIT_ASSETS` when set, else the `assets/` folder of the
//! workspace the binary was built in (found from the executable's location, then from the
//! build-time manifest directory), so `cargo run` and the tests find the shipped model; and
//! the one rule every command and the editor follow to find their model folder
//! ([`model_dir_for`], [`load_model`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use cns_edit_engine::candle_core::Device;
use cns_edit_engine::model::weights::ShapeModel;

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

/// Environment variable naming the model folder every command and the editor use when no
/// `--model DIR` is given.
pub const MODEL_DIR_ENV: &str = "CNS_EDIT_MODEL";

/// The model folder to use: `arg` (a command's `--model DIR`) when given, else
/// `CNS_EDIT_MODEL` when set, else the shipped model of `category`.
pub fn model_dir_for(arg: Option<&Path>, category: &str) -> PathBuf {
    arg.map(Path::to_path_buf)
        .or_else(|| std::env::var_os(MODEL_DIR_ENV).map(PathBuf::from))
        .unwrap_or_else(|| model_dir(category))
}

/// Loads the model of [`model_dir_for`] on the CPU; the error names the folder and how to
/// choose another.
pub fn load_model(arg: Option<&Path>, category: &str) -> Result<(PathBuf, ShapeModel)> {
    let dir = model_dir_for(arg, category);
    let model = ShapeModel::load(&dir, &Device::Cpu).with_context(|| {
        format!(
            "loading the model from {} (pass --model DIR or set {MODEL_DIR_ENV})",
            dir.display()
        )
    })?;
    Ok((dir, model))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_argument_wins_and_the_rule_is_the_editors() {
        let given = Path::new("/somewhere/my-model");
        assert_eq!(model_dir_for(Some(given), "chair"), given);
        let expected =
            std::env::var_os(MODEL_DIR_ENV).map_or_else(|| model_dir("chair"), PathBuf::from);
        assert_eq!(model_dir_for(None, "chair"), expected);
        assert_eq!(
            crate::engine_link::default_model_dir(),
            model_dir_for(None, "bench")
        );
        let Err(err) = load_model(Some(Path::new("/no/such/model")), "bench") else {
            panic!("no model there");
        };
        let text = format!("{err:#}");
        assert!(
            text.contains("/no/such/model") && text.contains(MODEL_DIR_ENV),
            "{text}"
        );
    }
}
