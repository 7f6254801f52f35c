//! The training data the commands read: the categories there is data for, the dataset of
//! one (prepared from `../shared/data` or loaded from the cache, with a progress bar) and
//! where a training run keeps its checkpoint. `train`, `export-model`, `eval`, `eval-recon`
//! and `fit-limits` share it; the last two take the same [`ValidationArgs`].

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::data::{BenchDataset, DatasetOptions};
use cns_edit_engine::model::weights::{RepresentationConfig, ShapeModel};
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

/// The arguments of the commands that run over a model's validation split (`eval-recon`,
/// `fit-limits`).
#[derive(Debug, Args)]
pub struct ValidationArgs {
    /// Model folder (default: the shipped bench model); its category picks the data.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The data folder (holding `shapenet-bench/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Dataset cache folder (default: `~/.cache/cns-edit`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Use only the first N validation shapes.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Load only the first N shapes of the dataset (quick checks; the validation split is
    /// then the validation shapes among them).
    #[arg(long)]
    pub max_shapes: Option<usize>,
}

/// A model with its category's dataset, and how many validation shapes to use.
pub struct Validation {
    /// The model's folder.
    pub dir: PathBuf,
    /// The model.
    pub model: ShapeModel,
    /// Its category's dataset (the validation split is `dataset.validation()`).
    pub dataset: BenchDataset,
    /// The first `count` validation shapes are used (at least one).
    pub count: usize,
}

impl ValidationArgs {
    /// The model's folder these arguments name.
    pub fn model_dir(&self) -> PathBuf {
        crate::assets::model_dir_for(self.model.as_deref(), "bench")
    }

    /// Loads the model and its category's dataset; fails when the validation split is empty.
    pub fn load(&self) -> Result<Validation> {
        let (dir, model) = crate::assets::load_model(self.model.as_deref(), "bench")?;
        let dataset = load_dataset(
            &self.data,
            &model.config.category,
            self.cache.as_deref(),
            &model.config.representation,
            self.max_shapes,
        )?;
        let available = dataset.validation().len();
        let count = self.limit.unwrap_or(available).min(available);
        if count == 0 {
            bail!("the validation split is empty");
        }
        Ok(Validation {
            dir,
            model,
            dataset,
            count,
        })
    }
}
