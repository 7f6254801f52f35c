//! The training data the commands read: the categories there is data for, the dataset of
//! one (prepared from `../shared/data` or loaded from the cache, with a progress bar) and
//! where a training run keeps its checkpoint. `train`, `export-model`, `eval` and
//! `eval-recon` share it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use cns_edit_engine::data::{BenchDataset, DatasetOptions};
use cns_edit_engine::model::weights::RepresentationConfig;
use indicatif::{ProgressBar, ProgressStyle};

/// The shape categories there is training data for.
pub const CATEGORIES: [&str; 2] = ["bench", "chair"];

/// Folder of a run's checkpoint inside `--out`.
pub const CHECKPOINT_DIR: &str = "checkpoint";

/// The dataset cache folder: `$XDG_CACHE_HOME/cns-edit`, else `~/.cache/cns-edit`.
fn default_cache() -> PathBuf {
    std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"))
        .join("cns-edit")
}

/// Prepares the dataset of a category in `data` (`shapenet-bench/` binvox solids or
/// `modelnet10-chair/chair.npy.gz`), or loads it from the cache folder (by default
/// `~/.cache/cns-edit`), with a progress bar.
pub fn load_dataset(
    data: &Path,
    category: &str,
    cache: Option<&Path>,
    representation: &RepresentationConfig,
    max_shapes: Option<usize>,
) -> Result<BenchDataset> {
    let source = match category {
        "bench" => data.join("shapenet-bench"),
        "chair" => data.join("modelnet10-chair").join("chair.npy.gz"),
        other => bail!("unknown category {other:?}: choose one of {CATEGORIES:?}"),
    };
    if !source.exists() {
        bail!(
            "{}: the data folder has no {category} data ({} is missing)",
            data.display(),
            source.display()
        );
    }
    let cache = cache.map_or_else(default_cache, Path::to_path_buf);
    let options = DatasetOptions {
        max_shapes,
        ..DatasetOptions::for_category(category)
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "dataset [{bar:30}] {pos}/{len} shapes ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let dataset = if category == "chair" {
        BenchDataset::prepare_chairs(&source, &cache, representation, &options, &progress)
    } else {
        BenchDataset::prepare_with(&source, &cache, representation, &options, &progress)
    }
    .with_context(|| format!("preparing the dataset from {}", source.display()))?;
    bar.finish_and_clear();
    if dataset.from_cache() {
        tracing::info!(folder = %dataset.cache_folder().display(), "dataset loaded from cache");
    }
    Ok(dataset)
}
