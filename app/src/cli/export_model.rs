//! `cns-edit export-model`: turns a training run's checkpoint into a model folder (f16
//! weights + JSON config) and fits the code prior that `cns-edit sample` draws from, so a run
//! can ship while it is still training.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use cns_edit_engine::candle_core::{self, DType, Device, Tensor};
use cns_edit_engine::data::BenchDataset;
use cns_edit_engine::model::ShapeModel;
use cns_edit_engine::model::prior::LatentPrior;
use cns_edit_engine::model::weights::{WEIGHTS_FILE, load_config, save};
use cns_edit_engine::train::{CHECKPOINT_STATE, Trainer, WeightSource};
use indicatif::ProgressBar;

use crate::cli::dataset::{CHECKPOINT_DIR, load_dataset};

/// Which weights to export.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Weights {
    /// The exponential moving average.
    Ema,
    /// The optimiser's current weights.
    Live,
}

/// Arguments of `cns-edit export-model`.
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["run", "from_model"])))]
pub struct ExportArgs {
    /// The training run folder (holding `checkpoint/`).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Instead of a run: a model folder (e.g. written by `tools/gpu/train.py`), stored as
    /// f16 with a code prior fitted for it.
    #[arg(long)]
    pub from_model: Option<PathBuf>,
    /// The model folder to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The data folder, for the normalisation and the code prior.
    #[arg(long)]
    pub data: PathBuf,
    /// Dataset cache folder (default: `~/.cache/cns-edit`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Which weights to write.
    #[arg(long, value_enum, default_value_t = Weights::Ema)]
    pub weights: Weights,
    /// Fit the code prior on the first N shapes only (quick runs; the normalisation comes from
    /// the checkpoint when it has one).
    #[arg(long)]
    pub max_shapes: Option<usize>,
    /// Replace an existing model folder.
    #[arg(long)]
    pub force: bool,
}

/// Runs `cns-edit export-model`.
pub fn export_model(args: &ExportArgs) -> Result<()> {
    let Some(run) = &args.run else {
        return export_from_model(args);
    };
    let checkpoint = run.join(CHECKPOINT_DIR);
    if !checkpoint.join(CHECKPOINT_STATE).is_file() {
        bail!("{}: no checkpoint there", checkpoint.display());
    }
    let device = Device::Cpu;
    let mut trainer = Trainer::resume(&checkpoint, &device)
        .with_context(|| format!("loading {}", checkpoint.display()))?;
    let representation = trainer.model_config.representation.clone();
    let category = trainer.model_config.category.clone();
    let dataset = load_dataset(
        &args.data,
        &category,
        args.cache.as_deref(),
        &representation,
        args.max_shapes,
    )?;
    // The normalisation the run trained with is in its checkpoint (runs from before it was
    // stored there used the full dataset's).
    if trainer.model_config.coarse_norm.is_none() {
        trainer.model_config.coarse_norm = Some(dataset.coarse_norm().clone());
        trainer.model_config.fine_norm = dataset.fine_norm().to_vec();
    }
    let source = match args.weights {
        Weights::Ema => WeightSource::Ema,
        Weights::Live => WeightSource::Live,
    };
    trainer.model_config.training = serde_json::json!({
        "step": trainer.step(),
        "elapsed_secs": trainer.elapsed_before_secs,
        "weights": source,
        "batch_size": trainer.config.batch_size,
        "seed": trainer.config.seed,
        "train_shapes": dataset.train().len(),
        "validation_shapes": dataset.validation().len(),
    });
    trainer
        .export_weights(&args.out, DType::F16, args.force, source)
        .with_context(|| format!("writing {}", args.out.display()))?;
    write_prior(&args.out, &dataset)?;
    println!(
        "step {} ({:?} weights) -> {}",
        trainer.step(),
        args.weights,
        args.out.display()
    );
    Ok(())
}

/// `export-model --from-model`: re-stores a model folder's weights as f16 and fits its prior.
fn export_from_model(args: &ExportArgs) -> Result<()> {
    let Some(src) = &args.from_model else {
        bail!("pass --run or --from-model");
    };
    let config = load_config(src).with_context(|| format!("reading {}", src.display()))?;
    if config.coarse_norm.is_none() {
        bail!(
            "{}: the model config has no normalisation (coarse_norm)",
            src.display()
        );
    }
    // Loading checks every tensor against the config before anything is written.
    ShapeModel::load(src, &Device::Cpu).with_context(|| format!("loading {}", src.display()))?;
    let path = src.join(WEIGHTS_FILE);
    let tensors = candle_core::safetensors::load(&path, &Device::Cpu)
        .with_context(|| format!("reading {}", path.display()))?;
    let dataset = load_dataset(
        &args.data,
        &config.category,
        args.cache.as_deref(),
        &config.representation,
        args.max_shapes,
    )?;
    save(&args.out, &config, &tensors, DType::F16, args.force)
        .with_context(|| format!("writing {}", args.out.display()))?;
    write_prior(&args.out, &dataset)?;
    println!(
        "{} -> {} (f16, with a code prior)",
        src.display(),
        args.out.display()
    );
    Ok(())
}

/// Encodes every training shape with the model in `model_dir` and writes the code prior
/// there.
pub fn write_prior(model_dir: &Path, dataset: &BenchDataset) -> Result<()> {
    let device = Device::Cpu;
    let model = ShapeModel::load(model_dir, &device)
        .with_context(|| format!("loading {}", model_dir.display()))?;
    let train = dataset.train();
    let bar = ProgressBar::new(train.len() as u64);
    bar.set_message("encoding the training shapes for the code prior");
    let mut codes = Vec::with_capacity(train.len());
    let indices: Vec<usize> = (0..train.len()).collect();
    for chunk in indices.chunks(32) {
        let x0 = chunk
            .iter()
            .map(|&i| model.x0_from_raw(train.coarse(i), &device))
            .collect::<cns_edit_engine::Result<Vec<_>>>()?;
        let z: Tensor = model.encode(&Tensor::cat(&x0, 0)?)?;
        codes.extend(z.to_vec2::<f32>()?);
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    let prior = LatentPrior::fit(&codes, 0.1)?;
    prior.save(model_dir)?;
    tracing::info!(codes = codes.len(), "code prior written");
    Ok(())
}
