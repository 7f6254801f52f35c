//! `cns-edit train`: prepares (or loads the cached) dataset, trains for a number of steps with
//! a progress bar, logs losses to CSV, checkpoints every few minutes and at the end, resumes
//! exactly with `--resume`, and exports the EMA weights as a model folder. `--init-model`
//! starts from a trained model folder, `--only detail` trains its detail decoder alone and
//! `--only diffusion` its encoder and U-Net alone, `--only unet` the U-Net alone (on the kept
//! encoder's codes, computed once per shape), `--only sketch` the sampler's sketch on those
//! codes; `--prediction v` moves an eps-model to v.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::candle_core::Device;
use cns_edit_engine::data::BenchDataset;
use cns_edit_engine::diffusion::{Prediction, TimestepSampling};
use cns_edit_engine::model::weights::{ModelConfig, RepresentationConfig, load_config};
use cns_edit_engine::model::{DetailConfig, SketchConfig};
use cns_edit_engine::train::bench_set::SplitTrainingSet;
use cns_edit_engine::train::detail_loss::DetailLoss;
use cns_edit_engine::train::{CHECKPOINT_STATE, TrainConfig, TrainNetworks, Trainer};
use indicatif::{ProgressBar, ProgressStyle};

use super::dataset::{CATEGORIES, CHECKPOINT_DIR, load_dataset};

/// Arguments of `cns-edit train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The data folder (holding `shapenet-bench/`, `modelnet10-chair/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Shape category: `bench` (ShapeNet benches) or `chair` (ModelNet10 chairs). Default:
    /// the checkpoint's with `--resume` (another one is refused), the initial model's with
    /// `--init-model`, else `bench`.
    #[arg(long)]
    pub category: Option<String>,
    /// Output folder: `checkpoint/`, `losses.csv`, and the exported `model/`.
    #[arg(long)]
    pub out: PathBuf,
    /// Folder for the preprocessed dataset cache (default: `~/.cache/cns-edit`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Train until this many steps in total (a resumed run counts its earlier steps).
    #[arg(long, default_value_t = 1000)]
    pub steps: u64,
    /// Shapes per step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Seed of all random choices.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Continue the run in `--out` where it stopped.
    #[arg(long)]
    pub resume: bool,
    /// Minutes between checkpoints.
    #[arg(long, default_value_t = 5.0)]
    pub checkpoint_minutes: f64,
    /// Peak learning rate.
    #[arg(long, default_value_t = 2e-4)]
    pub lr: f64,
    /// U-Net width (channels at the first level); default: the shipped configuration's.
    #[arg(long)]
    pub width: Option<usize>,
    /// Train the detail decoder on only this many shapes of each batch (default: all).
    /// Stored in the checkpoint; given with `--resume`, it replaces the stored value.
    #[arg(long)]
    pub detail_batch: Option<usize>,
    /// With `--resume`: restart the weights' moving average at the current weights.
    #[arg(long)]
    pub reset_ema: bool,
    /// Use only the first N shapes (quick experiments).
    #[arg(long)]
    pub max_shapes: Option<usize>,
    /// Start a new run from this model folder's weights and architecture (e.g.
    /// `assets/models/bench`) instead of a random initialisation.
    #[arg(long, conflicts_with_all = ["resume", "width"])]
    pub init_model: Option<PathBuf>,
    /// Which networks to train: `all`, `detail` (the detail decoder alone, the encoder and
    /// U-Net kept; needs `--init-model`), `diffusion` (the encoder and U-Net, the detail
    /// decoder kept; needs `--init-model`), `unet` (the U-Net alone on the kept encoder's
    /// codes, each computed once: no encoder pass per step; needs `--init-model`) or `sketch`
    /// (the sampler's sketch of the coarse volume from those codes, the model's own or a new
    /// one; the rest kept; needs `--init-model`). Stored in the checkpoint.
    #[arg(long, value_enum, default_value_t = OnlyArg::All, conflicts_with = "resume")]
    pub only: OnlyArg,
    /// Width of the detail decoder. With `--init-model`, more blocks at the model's width grow
    /// its decoder (its weights kept, the added blocks starting as the identity, so the run
    /// starts from the model's output); any other width or block count replaces it by a
    /// freshly initialised one. Train either with `--only detail`.
    #[arg(long, conflicts_with = "resume")]
    pub detail_width: Option<usize>,
    /// Residual blocks of the detail decoder (see `--detail-width`).
    #[arg(long, conflicts_with = "resume")]
    pub detail_blocks: Option<usize>,
    /// Learning-rate warm-up steps of a new run.
    #[arg(long, default_value_t = 200)]
    pub warmup: u64,
    /// The detail decoder's loss: `bands` (the normalised bands' mean squared error) or
    /// `surface` (the TSDF's error, near-surface cells weighted more). Stored in the checkpoint.
    #[arg(long, value_enum, default_value_t = DetailLossArg::Bands, conflicts_with = "resume")]
    pub detail_loss: DetailLossArg,
    /// What the U-Net predicts: `eps` or `v` (`sqrt(abar) eps - sqrt(1 - abar) x0`, usable
    /// from pure noise). Default: the initial model's (`--init-model`), else `eps`. Given with
    /// `--init-model`, an eps-model is fine-tuned to v. Stored in the model's config.
    #[arg(long, value_enum, conflicts_with = "resume")]
    pub prediction: Option<PredictionArg>,
    /// How training timesteps are drawn: `edits` (half of them at t <= 250, where edits
    /// decode, importance-weighted) or `uniform`. Stored in the checkpoint.
    #[arg(long, value_enum, default_value_t = TimestepsArg::Edits, conflicts_with = "resume")]
    pub timesteps: TimestepsArg,
}

/// `--prediction`: what the U-Net predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PredictionArg {
    /// The noise.
    Eps,
    /// v = sqrt(abar) eps - sqrt(1 - abar) x0.
    V,
}

impl From<PredictionArg> for Prediction {
    fn from(v: PredictionArg) -> Self {
        match v {
            PredictionArg::Eps => Self::Epsilon,
            PredictionArg::V => Self::V,
        }
    }
}

/// `--timesteps`: how training timesteps are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TimestepsArg {
    /// Half at t <= 250 (the edits' range), importance-weighted (the engine's default).
    Edits,
    /// Uniform over 0..T.
    Uniform,
}

/// `--detail-loss`: the detail decoder's loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DetailLossArg {
    /// Mean squared error of the normalised bands.
    Bands,
    /// TSDF error, weighted towards the surface.
    Surface,
}

impl From<DetailLossArg> for DetailLoss {
    fn from(v: DetailLossArg) -> Self {
        match v {
            DetailLossArg::Bands => Self::Bands,
            DetailLossArg::Surface => Self::Surface,
        }
    }
}

/// `--only`: the networks a run trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum OnlyArg {
    /// Encoder, U-Net and detail decoder.
    All,
    /// The detail decoder alone.
    Detail,
    /// The encoder and U-Net alone.
    Diffusion,
    /// The U-Net alone.
    Unet,
    /// The sampler's sketch alone.
    Sketch,
}

impl OnlyArg {
    /// The flag's value, as typed (clap's name for it).
    fn name(self) -> String {
        clap::ValueEnum::to_possible_value(&self)
            .map(|v| v.get_name().to_owned())
            .unwrap_or_default()
    }
}

impl From<OnlyArg> for TrainNetworks {
    fn from(v: OnlyArg) -> Self {
        match v {
            OnlyArg::All => Self::All,
            OnlyArg::Detail => Self::Detail,
            OnlyArg::Diffusion => Self::Diffusion,
            OnlyArg::Unet => Self::Unet,
            OnlyArg::Sketch => Self::Sketch,
        }
    }
}

/// The model configuration for a category (the defaults: the representation's 8 coarse
/// channels into the U-Net and the encoder, the detail decoder from the one-level-finer
/// reconstruction), optionally with another U-Net width.
pub fn model_config(category: &str, width: Option<usize>) -> ModelConfig {
    let mut cfg = ModelConfig {
        category: category.to_owned(),
        representation: RepresentationConfig::default(),
        ..ModelConfig::default()
    };
    if let Some(w) = width {
        cfg.unet.model_channels = w;
        cfg.unet.time_embed_dim = 4 * w;
    }
    cfg
}

/// `base` with the width and block count the arguments give.
fn detail_config(base: DetailConfig, args: &TrainArgs) -> DetailConfig {
    DetailConfig {
        model_channels: args.detail_width.unwrap_or(base.model_channels),
        num_res_blocks: args.detail_blocks.unwrap_or(base.num_res_blocks),
        ..base
    }
}

/// The category of a fresh run without `--category` or `--init-model`.
const DEFAULT_CATEGORY: &str = "bench";

/// The category whose shapes the run trains on: `--category` where given, else the model's
/// (a resumed run's checkpoint, or the initial model). A resumed run keeps its category: an
/// explicit other one would switch its data midway, and is refused.
fn data_category(args: &TrainArgs, model_category: &str) -> Result<String> {
    match &args.category {
        Some(category) if args.resume && category != model_category => bail!(
            "--resume: the run in {} trains on {model_category} shapes; --category {category} would switch its data midway (leave --category out, or start another run)",
            args.out.display()
        ),
        Some(category) => Ok(category.clone()),
        None => Ok(model_category.to_owned()),
    }
}

/// Runs `cns-edit train`.
pub fn train(args: &TrainArgs) -> Result<()> {
    // The detail decoder's activations at batch 16 are over glibc's largest mmap threshold.
    cns_edit_engine::allocator::tune_for_training();
    if let Some(category) = &args.category
        && !CATEGORIES.contains(&category.as_str())
    {
        bail!("unknown category {category:?}: choose one of {CATEGORIES:?}");
    }
    if args.only == OnlyArg::Detail && args.init_model.is_none() {
        bail!(
            "--only detail trains the detail decoder of a trained model: give that model with --init-model DIR"
        );
    }
    if matches!(
        args.only,
        OnlyArg::Diffusion | OnlyArg::Unet | OnlyArg::Sketch
    ) && args.init_model.is_none()
    {
        bail!(
            "--only {} keeps networks of a trained model (the detail decoder; with unet or sketch the encoder too): give that model with --init-model DIR",
            args.only.name()
        );
    }
    if args.resume && !args.out.is_dir() {
        bail!("--resume: no training run in {}", args.out.display());
    }
    // Held until the run ends: a second trainer on the same folder would interleave its
    // losses and overwrite this one's checkpoints.
    let _lock = lock_run_folder(&args.out)?;
    let checkpoint_dir = args.out.join(CHECKPOINT_DIR);
    let has_checkpoint = checkpoint_dir.join(CHECKPOINT_STATE).is_file();
    if has_checkpoint && !args.resume {
        bail!(
            "{} already holds a training run: pass --resume to continue it, or choose another --out",
            args.out.display()
        );
    }
    if args.resume && !has_checkpoint {
        bail!("--resume: no checkpoint in {}", checkpoint_dir.display());
    }
    let device = Device::Cpu;
    let mut trainer = if args.resume {
        let mut t = Trainer::resume(&checkpoint_dir, &device)?;
        println!("resumed {} at step {}", args.out.display(), t.step());
        if args.detail_batch.is_some() {
            t.config.detail_batch = args.detail_batch;
        }
        if args.reset_ema {
            t.reset_ema()?;
        }
        t
    } else {
        let cfg = TrainConfig {
            batch_size: args.batch,
            seed: args.seed,
            detail_batch: args.detail_batch,
            networks: args.only.into(),
            detail_loss: args.detail_loss.into(),
            warmup_steps: args.warmup,
            timesteps: match args.timesteps {
                TimestepsArg::Edits => TrainConfig::default().timesteps,
                TimestepsArg::Uniform => TimestepSampling::Uniform,
            },
            adamw: cns_edit_engine::nn::optim::AdamWConfig {
                lr: args.lr,
                ..Default::default()
            },
            ..TrainConfig::default()
        };
        let mut t = match &args.init_model {
            Some(dir) => {
                let starting = || format!("starting from the model in {}", dir.display());
                let shipped = load_config(dir).with_context(starting)?.detail;
                let detail = detail_config(shipped.clone(), args);
                if detail != shipped
                    && matches!(
                        args.only,
                        OnlyArg::Diffusion | OnlyArg::Unet | OnlyArg::Sketch
                    )
                {
                    bail!(
                        "--detail-width / --detail-blocks change the detail decoder, which --only {} would leave untrained",
                        args.only.name()
                    );
                }
                let t = if args.only == OnlyArg::Sketch {
                    let model = load_config(dir).with_context(starting)?;
                    let sketch = model.sketch.clone().unwrap_or_else(|| SketchConfig {
                        z_dim: model.unet.z_dim,
                        out_channels: model.unet.in_channels,
                        ..SketchConfig::default()
                    });
                    if model.sketch.is_some() {
                        println!("training the model's sketch further");
                    } else {
                        println!("a new sketch beside the model's networks");
                    }
                    Trainer::from_model_with_sketch(dir, sketch, cfg, &device)
                } else if detail == shipped {
                    Trainer::from_model(dir, cfg, &device)
                } else {
                    if detail.grows(&shipped) {
                        println!(
                            "the model's detail decoder grown from {} to {} res blocks (the added ones start as the identity)",
                            shipped.num_res_blocks, detail.num_res_blocks
                        );
                    } else {
                        println!(
                            "a new detail decoder: width {}, {} res blocks (the model's: {}, {})",
                            detail.model_channels,
                            detail.num_res_blocks,
                            shipped.model_channels,
                            shipped.num_res_blocks
                        );
                    }
                    Trainer::from_model_with_detail(dir, detail, cfg, &device)
                }
                .with_context(starting)?;
                if let Some(category) = &args.category
                    && &t.model_config.category != category
                {
                    tracing::warn!(
                        model = %t.model_config.category,
                        data = %category,
                        "the initial model was trained on another category"
                    );
                }
                println!("initialised from {}", dir.display());
                t
            }
            None => {
                let category = args.category.as_deref().unwrap_or(DEFAULT_CATEGORY);
                let mut model = model_config(category, args.width);
                model.detail = detail_config(model.detail, args);
                Trainer::new(model, cfg, &device)?
            }
        };
        if t.model_config.sketch.is_some() && matches!(args.only, OnlyArg::All | OnlyArg::Diffusion)
        {
            tracing::warn!(
                "the model's sketch is kept as it is while the encoder trains: it was fitted to the old codes, so train it again with --only sketch"
            );
        }
        if let Some(p) = args.prediction {
            let before = t.model_config.schedule.prediction;
            t.set_prediction(p.into())?;
            if before != t.model_config.schedule.prediction {
                println!("the U-Net now learns {p:?} (the initial model predicted {before:?})");
            }
        }
        t
    };
    let category = data_category(args, &trainer.model_config.category)?;
    // A fresh run makes a model of the category it trains on (an initial model of another
    // category is fine-tuned into one of this), so a resume or an export finds its data.
    trainer.model_config.category.clone_from(&category);
    let representation = trainer.model_config.representation.clone();
    let dataset = prepare_dataset(args, &category, &representation)?;
    // The model works on normalised values: its config carries the statistics it was trained
    // with, so decoding needs no dataset. A run whose networks start trained (`--init-model`,
    // or a checkpoint) keeps the statistics they were trained with: the dataset's may differ
    // (another data preparation), and switching would shift every input the networks see.
    // A fresh run takes the dataset's.
    let differs = trainer.model_config.coarse_norm.as_ref() != Some(dataset.coarse_norm())
        || trainer.model_config.fine_norm != dataset.fine_norm();
    if trainer.model_config.coarse_norm.is_none() {
        trainer.model_config.coarse_norm = Some(dataset.coarse_norm().clone());
    } else if differs {
        tracing::warn!(
            "the model's normalisation differs from this dataset's: the run keeps the model's, which its networks were trained with"
        );
    }
    if trainer.model_config.fine_norm.is_empty() {
        trainer.model_config.fine_norm = dataset.fine_norm().to_vec();
    }
    let train_set = SplitTrainingSet::new(
        dataset.train(),
        representation,
        trainer.config.networks.trains_detail(),
    )
    .normalized_by(
        trainer.model_config.coarse_norm.clone(),
        trainer.model_config.fine_norm.first().cloned(),
    );
    println!(
        "{} training / {} validation shapes, {} parameters",
        dataset.train().len(),
        dataset.validation().len(),
        trainer.parameter_count()
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let csv_path = args.out.join("losses.csv");
    if args.resume {
        drop_rows_after(&csv_path, trainer.step())?;
    }
    let new_csv = !csv_path.exists();
    let mut csv = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&csv_path)
        .with_context(|| format!("opening {}", csv_path.display()))?;
    if new_csv {
        writeln!(csv, "step,loss_eps,loss_detail,grad_norm,lr,elapsed_secs")?;
    }

    let start_step = trainer.step();
    if start_step >= args.steps {
        println!("already at step {start_step} >= --steps {}", args.steps);
    }
    let bar = ProgressBar::new(args.steps);
    bar.set_style(
        ProgressStyle::with_template("train [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_position(start_step);
    let started = Instant::now();
    let mut last_checkpoint = Instant::now();
    let mut ema_loss: Option<f32> = None;
    while trainer.step() < args.steps {
        let stats = trainer.train_step(&train_set)?;
        let elapsed = trainer.elapsed_before_secs + started.elapsed().as_secs_f64();
        writeln!(
            csv,
            "{},{},{},{},{},{:.1}",
            stats.step, stats.loss_eps, stats.loss_detail, stats.grad_norm, stats.lr, elapsed
        )?;
        let smoothed = ema_loss.map_or(stats.loss_eps, |l| 0.95 * l + 0.05 * stats.loss_eps);
        ema_loss = Some(smoothed);
        let rate = (trainer.step() - start_step) as f64 / started.elapsed().as_secs_f64();
        bar.set_position(trainer.step());
        bar.set_message(format!(
            "loss {smoothed:.4} detail {:.4} {rate:.2} steps/s",
            stats.loss_detail
        ));
        if last_checkpoint.elapsed().as_secs_f64() >= args.checkpoint_minutes * 60.0 {
            csv.flush()?;
            trainer.save_checkpoint(&checkpoint_dir, started.elapsed().as_secs_f64())?;
            tracing::info!(step = trainer.step(), "checkpoint");
            last_checkpoint = Instant::now();
        }
    }
    bar.finish_and_clear();
    csv.flush()?;
    trainer.save_checkpoint(&checkpoint_dir, started.elapsed().as_secs_f64())?;
    let model_dir = args.out.join("model");
    trainer.export(&model_dir, cns_edit_engine::candle_core::DType::F16, true)?;
    crate::cli::export_model::write_prior(&model_dir, &dataset)?;
    println!(
        "step {}: checkpoint in {}, model in {}",
        trainer.step(),
        checkpoint_dir.display(),
        model_dir.display()
    );
    Ok(())
}

/// The lock file a running `cns-edit train` holds in its `--out` folder.
pub const RUN_LOCK: &str = ".train.lock";

/// Creates the run folder `out` and takes the exclusive lock of its [`RUN_LOCK`] file (an
/// advisory lock the system drops when the process ends, however it ends); fails when
/// another trainer holds it. A run that fails after this (bad data, a model it cannot start
/// from) leaves the folder with only the lock file in it.
fn lock_run_folder(out: &Path) -> Result<std::fs::File> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(RUN_LOCK);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => bail!(
            "{} is in use: another `cns-edit train` is running there (it holds {}); wait for it or stop it, or choose another --out",
            out.display(),
            path.display()
        ),
        Err(std::fs::TryLockError::Error(e)) => {
            Err(e).with_context(|| format!("locking {}", path.display()))
        }
    }
}

/// Drops the rows of the loss log after `step`: steps a stopped run made after its last
/// checkpoint are trained again on resume, and logged again.
fn drop_rows_after(csv_path: &Path, step: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(csv_path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .filter(|line| {
            line.split(',')
                .next()
                .and_then(|s| s.parse::<u64>().ok())
                .is_none_or(|s| s <= step)
        })
        .collect();
    if kept.len() == text.lines().count() {
        return Ok(());
    }
    let mut out = kept.join("\n");
    out.push('\n');
    cns_edit_engine::geometry::atomic::write_atomic(csv_path, true, |w| w.write_all(out.as_bytes()))
        .with_context(|| format!("rewriting {}", csv_path.display()))
}

fn prepare_dataset(
    args: &TrainArgs,
    category: &str,
    representation: &RepresentationConfig,
) -> Result<BenchDataset> {
    load_dataset(
        &args.data,
        category,
        args.cache.as_deref(),
        representation,
        args.max_shapes,
    )
}
