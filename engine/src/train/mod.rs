//! Training of the shape model (issue 4): the encoder and the z-conditioned U-Net together
//! (DiffAE style: z = encoder(x0) conditions the denoiser, the MSE of its eps or v output, as
//! the model's [`crate::diffusion::Prediction`] says), the detail decoder on
//! its own loss in the same step, AdamW, an EMA copy of the weights, global-norm clipping,
//! deterministic batches and noise from a seed, and checkpoints that resume exactly.
//!
//! A run can also start from a trained model folder ([`Trainer::from_model`]) and train only
//! some of its networks ([`TrainNetworks::Detail`]: the detail decoder alone, the encoder and
//! U-Net kept as they are; [`TrainNetworks::Diffusion`]: the other way round;
//! [`TrainNetworks::Unet`]: the U-Net alone, on codes its kept encoder computes once per
//! shape; [`TrainNetworks::Sketch`]: the sampler's sketch of the coarse volume from those
//! codes), e.g. to train the small detail decoder further on its own, or to move a trained
//! eps-model to v ([`Trainer::set_prediction`]).

pub mod bench_set;
pub mod detail_loss;
pub mod ema;

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use crate::diffusion::{
    NoiseSchedule, Prediction, RandomSource, SeededRng, TimestepSampler, TimestepSampling,
    randn_like,
};
use crate::model::config::{DetailConfig, SketchConfig};
use crate::model::weights::{self, ModelConfig, ShapeModel};
use crate::nn::optim::{AdamW, AdamWConfig};
use crate::{Error, Result};
use detail_loss::{DetailLoss, SurfaceLoss};
use ema::Ema;

/// File names inside a checkpoint folder.
pub const CHECKPOINT_TENSORS: &str = "checkpoint.safetensors";
/// The checkpoint's JSON state.
pub const CHECKPOINT_STATE: &str = "checkpoint.json";

/// Settings of a training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Shapes per step.
    pub batch_size: usize,
    /// Optimiser settings.
    pub adamw: AdamWConfig,
    /// Linear warm-up of the learning rate over this many steps.
    pub warmup_steps: u64,
    /// Gradients are scaled down to this global norm when larger.
    pub grad_clip: f64,
    /// EMA decay per step.
    pub ema_decay: f64,
    /// Seed of every random choice (batches, timesteps, noise).
    pub seed: u64,
    /// How training timesteps are drawn.
    pub timesteps: TimestepSampling,
    /// Train the detail decoder on only the first this many shapes of each batch (it costs
    /// about as much per shape as the U-Net and learns from fewer); `None`: all of them.
    #[serde(default)]
    pub detail_batch: Option<usize>,
    /// Which networks the run trains; the others stay as they were initialised (or loaded).
    #[serde(default)]
    pub networks: TrainNetworks,
    /// The detail decoder's loss (checkpoints from before it was a setting: `bands`).
    #[serde(default)]
    pub detail_loss: DetailLoss,
}

/// The networks a run trains.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainNetworks {
    /// Encoder and U-Net on the epsilon loss, the detail decoder on its own loss (a sketch,
    /// if the model has one, kept: it would go stale with the encoder, so train it again).
    #[default]
    All,
    /// Only the detail decoder (tensor prefix `detail.`); no diffusion forward pass at all.
    Detail,
    /// The encoder and U-Net; the detail decoder (and a sketch) kept as it is (no detail pass
    /// at all).
    Diffusion,
    /// The U-Net alone; the encoder and the detail decoder kept as they are. The kept encoder's
    /// code of each training shape is computed the first time the shape is drawn and reused
    /// after that, so a step has no encoder pass (forward or backward) once the shapes have
    /// been seen: about a third less work per step than [`Self::Diffusion`].
    Unet,
    /// The sketch alone (tensor prefix `sketch.`): the mean squared error of its estimate of
    /// each shape's normalised coarse volume from the kept encoder's code (cached as for
    /// [`Self::Unet`]); no U-Net or detail pass at all.
    Sketch,
}

impl TrainNetworks {
    /// True when the tensor `name` (a weight-map key such as `detail.conv_in.weight`) is
    /// trained.
    pub fn trains(self, name: &str) -> bool {
        match self {
            // The sketch learns from the codes alone: only a sketch run trains it.
            Self::All => !name.starts_with("sketch."),
            Self::Detail => name.starts_with("detail."),
            Self::Diffusion => !name.starts_with("detail.") && !name.starts_with("sketch."),
            Self::Unet => name.starts_with("unet."),
            Self::Sketch => name.starts_with("sketch."),
        }
    }

    /// True when the detail decoder is trained (its batches need detail data).
    pub fn trains_detail(self) -> bool {
        match self {
            Self::All | Self::Detail => true,
            Self::Diffusion | Self::Unet | Self::Sketch => false,
        }
    }
}

/// True when the tensor `name` belongs to a detail-decoder residual block at index `kept` or
/// later (one that a grown decoder adds to a model's `kept` blocks).
fn added_block(name: &str, kept: usize) -> bool {
    name.strip_prefix("detail.blocks.")
        .and_then(|rest| rest.split('.').next())
        .and_then(|i| i.parse::<usize>().ok())
        .is_some_and(|i| i >= kept)
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            batch_size: 8,
            adamw: AdamWConfig::default(),
            warmup_steps: 200,
            grad_clip: 1.0,
            ema_decay: 0.999,
            seed: 0,
            timesteps: TimestepSampling::Weighted {
                small_t_max: 250,
                small_t_prob: 0.5,
            },
            detail_batch: None,
            networks: TrainNetworks::All,
            detail_loss: DetailLoss::Bands,
        }
    }
}

/// One training batch.
#[derive(Clone, Debug)]
pub struct TrainBatch {
    /// The diffused (normalised) coarse volumes `[b, c, n, n, n]`.
    pub coarse: Tensor,
    /// The detail decoder's input and target, if it is trained on this batch.
    pub detail: Option<(Tensor, Tensor)>,
}

/// What a trainer needs of a dataset.
pub trait TrainingSet {
    /// Number of shapes.
    fn len(&self) -> usize;
    /// True when there is no shape.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The batch of shapes `indices`, on `device`.
    fn batch(&self, indices: &[usize], device: &Device) -> Result<TrainBatch>;
}

/// Losses and statistics of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepStats {
    /// Step number after this step (1-based).
    pub step: u64,
    /// The diffusion loss: the MSE of the U-Net's output against its target (the noise for an
    /// eps-model, v for a v-model: [`crate::diffusion::Prediction`]); 0 in a detail-only step.
    pub loss_eps: f32,
    /// Detail-decoder MSE (0 when not trained on this batch).
    pub loss_detail: f32,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Learning rate used.
    pub lr: f64,
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    step: u64,
    rng_state: [u64; 4],
    elapsed_secs: f64,
    train: TrainConfig,
    model: ModelConfig,
}

fn cerr(e: candle_core::Error) -> Error {
    Error::from_candle("training", e)
}

/// The detail decoder's loss: the `surface` loss when given, else the bands' mean squared error.
fn detail_loss_of(
    surface: Option<&SurfaceLoss>,
    input: &Tensor,
    pred: &Tensor,
    target: &Tensor,
) -> candle_core::Result<Tensor> {
    match surface {
        Some(s) => s.loss(input, pred, target),
        None => (pred - target)?.sqr()?.mean_all(),
    }
}

/// A training run in memory.
pub struct Trainer {
    /// The model's configuration.
    pub model_config: ModelConfig,
    /// The run's settings.
    pub config: TrainConfig,
    device: Device,
    varmap: VarMap,
    model: ShapeModel,
    opt: AdamW,
    /// The weights this run does not train (see [`TrainNetworks`]), sorted by name.
    frozen: Vec<(String, Var)>,
    ema: Ema,
    rng: SeededRng,
    schedule: NoiseSchedule,
    sampler: TimestepSampler,
    /// The kept encoder's codes by training-set index ([`TrainNetworks::Unet`],
    /// [`TrainNetworks::Sketch`]), and the
    /// length of the set they came from (a set of another length empties the cache). A
    /// U-Net-only run therefore needs one fixed training set whose `batch` is deterministic:
    /// the same index, the same shape (see [`Trainer::train_step`]).
    codes: (usize, HashMap<usize, Tensor>),
    /// Training wall time before this process (from checkpoints).
    pub elapsed_before_secs: f64,
}

impl Trainer {
    /// A fresh run: weights initialised from `config.seed`.
    pub fn new(model_config: ModelConfig, config: TrainConfig, device: &Device) -> Result<Self> {
        device.set_seed(config.seed).ok();
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let model = ShapeModel::from_var_builder(vb, model_config.clone()).map_err(cerr)?;
        // candle's CPU initialisers are not seedable: re-draw every randomly initialised tensor
        // from our rng so a seed fixes the whole run. Weights get N(0, 1 / fan_in) (fan_in: all
        // but the first dimension), random biases start at zero; constant initialisations
        // (zero-initialised output layers, norm scales) are kept.
        let mut rng = SeededRng::new(config.seed);
        let mut params: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .map_err(|_| Error::Invalid("training: poisoned weight map".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        for (_, p) in &params {
            let t = p.as_tensor();
            if is_constant(t).map_err(cerr)? {
                continue;
            }
            let fresh = if t.rank() >= 2 {
                let fan_in: usize = t.dims()[1..].iter().product();
                (randn_like(t, &mut rng).map_err(cerr)? * (1.0 / (fan_in as f64).sqrt()))
                    .map_err(cerr)?
            } else {
                t.zeros_like().map_err(cerr)?
            };
            p.set(&fresh).map_err(cerr)?;
        }
        let (params, frozen): (Vec<_>, Vec<_>) = params
            .into_iter()
            .partition(|(name, _)| config.networks.trains(name));
        if params.is_empty() {
            return Err(Error::Invalid(format!(
                "training: the model has no {:?} weights to train",
                config.networks
            )));
        }
        let opt = AdamW::new(params, config.adamw).map_err(cerr)?;
        let ema = Ema::new(opt.params(), config.ema_decay).map_err(cerr)?;
        let schedule = NoiseSchedule::new(model_config.schedule)?;
        let sampler = TimestepSampler::new(config.timesteps, schedule.num_train_timesteps())?;
        Ok(Self {
            model_config,
            config,
            device: device.clone(),
            varmap,
            model,
            opt,
            frozen,
            ema,
            rng,
            schedule,
            sampler,
            codes: (0, HashMap::new()),
            elapsed_before_secs: 0.0,
        })
    }

    /// A fresh run (step 0, optimiser moments at zero) whose weights are those of the model
    /// folder `dir` (`config.json` + `model.safetensors`, see [`weights::save`]): the
    /// architecture comes from its config, and the moving average starts at its weights.
    /// Every weight the architecture has must be in the file with the same shape.
    pub fn from_model(dir: &Path, config: TrainConfig, device: &Device) -> Result<Self> {
        let model_config = weights::load_config(dir)?;
        Self::from_model_weights(dir, model_config, config, device, |_| true)
    }

    /// Like [`Self::from_model`], but with a detail decoder of architecture `detail` in place
    /// of the model's (trained with [`TrainNetworks::Detail`]); the encoder and U-Net start at
    /// the folder's weights. A decoder that [grows](DetailConfig::grows) the model's (the
    /// same width, more residual blocks) keeps the model's tensors, and the blocks past them
    /// start as the identity (their last convolution is zero), so it starts with the model's
    /// output exactly; any other architecture (e.g. a wider one) starts freshly initialised.
    pub fn from_model_with_detail(
        dir: &Path,
        detail: DetailConfig,
        config: TrainConfig,
        device: &Device,
    ) -> Result<Self> {
        let mut model_config = weights::load_config(dir)?;
        let grows = detail.grows(&model_config.detail);
        let kept_blocks = model_config.detail.num_res_blocks;
        model_config.detail = detail;
        Self::from_model_weights(dir, model_config, config, device, |name| {
            !TrainNetworks::Detail.trains(name) || (grows && !added_block(name, kept_blocks))
        })
    }

    /// Like [`Self::from_model`], with the sketch `sketch` (trained with
    /// [`TrainNetworks::Sketch`]): the model's own when it has one of this architecture (its
    /// weights kept, to train it further), else a fresh one beside the loaded networks.
    pub fn from_model_with_sketch(
        dir: &Path,
        sketch: SketchConfig,
        config: TrainConfig,
        device: &Device,
    ) -> Result<Self> {
        let mut model_config = weights::load_config(dir)?;
        let keeps = model_config.sketch.as_ref().is_some_and(|s| {
            SketchConfig {
                start_t: sketch.start_t,
                ..s.clone()
            } == sketch
        });
        model_config.sketch = Some(sketch);
        model_config.validate()?;
        Self::from_model_weights(dir, model_config, config, device, |name| {
            keeps || !TrainNetworks::Sketch.trains(name)
        })
    }

    /// A fresh run of `model_config` whose weights named as `load` says come from the model
    /// folder `dir` (the rest keep their random initialisation).
    fn from_model_weights(
        dir: &Path,
        model_config: ModelConfig,
        config: TrainConfig,
        device: &Device,
        load: impl Fn(&str) -> bool,
    ) -> Result<Self> {
        let mut trainer = Self::new(model_config, config, device)?;
        let path = dir.join(weights::WEIGHTS_FILE);
        let tensors = candle_core::safetensors::load(&path, device)
            .map_err(|e| Error::import(&path, format!("model weights: {e}")))?;
        for (name, var) in trainer.opt.params().iter().chain(&trainer.frozen) {
            if !load(name) {
                continue;
            }
            let value = tensors
                .get(name)
                .ok_or_else(|| Error::import(&path, format!("model weights lack {name}")))?;
            if value.dims() != var.as_tensor().dims() {
                return Err(Error::import(
                    &path,
                    format!(
                        "{name} has shape {:?}, the architecture in config.json needs {:?}",
                        value.dims(),
                        var.as_tensor().dims()
                    ),
                ));
            }
            let value = value
                .to_dtype(DType::F32)
                .map_err(|e| Error::import(&path, format!("{name}: {e}")))?;
            var.set(&value)
                .map_err(|e| Error::import(&path, format!("{name}: {e}")))?;
        }
        trainer.reset_ema()?;
        Ok(trainer)
    }

    /// Makes the U-Net predict `prediction` from now on (e.g. a run from an eps-model that
    /// fine-tunes it to v); the exported config says so. Only before the first step: a run's
    /// objective does not change midway ([`crate::Error::Invalid`] after it).
    pub fn set_prediction(&mut self, prediction: Prediction) -> Result<()> {
        if prediction == self.schedule.prediction() {
            return Ok(());
        }
        if self.step() > 0 {
            return Err(Error::Invalid(format!(
                "training: the run is at step {} with {:?}; the prediction is chosen before the first step",
                self.step(),
                self.schedule.prediction()
            )));
        }
        if !self.config.networks.trains("unet.") {
            return Err(Error::Invalid(format!(
                "training: a run that keeps the U-Net ({:?}) cannot change what it predicts",
                self.config.networks
            )));
        }
        self.model_config.schedule.prediction = prediction;
        self.model.config.schedule.prediction = prediction;
        self.schedule = NoiseSchedule::new(self.model_config.schedule)?;
        Ok(())
    }

    /// Steps taken so far.
    pub fn step(&self) -> u64 {
        self.opt.step_count()
    }

    /// Number of trainable scalars.
    pub fn parameter_count(&self) -> usize {
        self.opt
            .params()
            .iter()
            .map(|(_, p)| p.as_tensor().elem_count())
            .sum()
    }

    /// One optimisation step on a batch drawn from `data`. A [`TrainNetworks::Unet`] or
    /// [`TrainNetworks::Sketch`] run caches each shape's code by its index in `data`: give it the same training set at
    /// every step (a set of another length starts the cache again).
    pub fn train_step(&mut self, data: &dyn TrainingSet) -> Result<StepStats> {
        if data.is_empty() {
            return Err(Error::Invalid("training set is empty".into()));
        }
        let b = self.config.batch_size.max(1);
        let indices: Vec<usize> = (0..b)
            .map(|_| self.rng.below(data.len() as u64) as usize)
            .collect();
        let batch = data.batch(&indices, &self.device)?;
        let surface = self.surface_loss()?;
        if self.config.networks == TrainNetworks::Detail {
            return self
                .detail_step_on(&batch, surface.as_ref())
                .map_err(cerr)?;
        }
        if self.config.networks == TrainNetworks::Sketch {
            let codes = self.kept_codes(data.len(), &indices, &batch.coarse)?;
            return self.sketch_step_on(&batch, &codes).map_err(cerr)?;
        }
        let t = self.sampler.sample_batch(b, &mut self.rng);
        let weights = self.sampler.loss_weights(&t);
        let noise = randn_like(&batch.coarse, &mut self.rng).map_err(cerr)?;
        let codes = if self.config.networks == TrainNetworks::Unet {
            Some(self.kept_codes(data.len(), &indices, &batch.coarse)?)
        } else {
            None
        };
        let stats = self
            .step_on(&batch, codes, &t, &weights, &noise, surface.as_ref())
            .map_err(cerr)?;
        Ok(stats)
    }

    /// The kept encoder's codes `[b, z_dim]` of the shapes `indices` of a training set of
    /// `len` shapes (`coarse`: their batch), from the cache where it has them; the others are
    /// encoded and cached, each alone (a batch of one), so a code does not depend on which
    /// shapes shared its first batch and a resumed run gets the same codes bit for bit. No
    /// graph reaches back into the encoder.
    fn kept_codes(&mut self, len: usize, indices: &[usize], coarse: &Tensor) -> Result<Tensor> {
        if self.codes.0 != len {
            self.codes = (len, HashMap::new());
        }
        for (row, &i) in indices.iter().enumerate() {
            if self.codes.1.contains_key(&i) {
                continue;
            }
            let x0 = coarse.narrow(0, row, 1).map_err(cerr)?;
            let z = self.model.encoder.forward(&x0).map_err(cerr)?;
            let z = z.detach().squeeze(0).map_err(cerr)?;
            self.codes.1.insert(i, z);
        }
        let rows: Vec<Tensor> = indices.iter().map(|i| self.codes.1[i].clone()).collect();
        Tensor::stack(&rows, 0).map_err(cerr)
    }

    /// The `surface` loss for the model's representation and band statistics, when the run
    /// trains the detail decoder on it (built per step: the statistics are set after creation).
    fn surface_loss(&self) -> Result<Option<SurfaceLoss>> {
        if self.config.detail_loss != DetailLoss::Surface {
            return Ok(None);
        }
        let norm = self.model_config.fine_norm.first().ok_or_else(|| {
            Error::Invalid("the surface loss needs the detail bands' normalisation".into())
        })?;
        SurfaceLoss::new(&self.model_config.representation, norm, &self.device).map(Some)
    }

    /// A step of the diffusion loss (and the detail decoder's, when trained) on `batch`, with
    /// `codes` as z where given (the kept encoder's), else the encoder's output on the batch.
    fn step_on(
        &mut self,
        batch: &TrainBatch,
        codes: Option<Tensor>,
        t: &[usize],
        weights: &[f32],
        noise: &Tensor,
        surface: Option<&SurfaceLoss>,
    ) -> candle_core::Result<StepStats> {
        let b = t.len();
        let x0 = &batch.coarse;
        let z = match codes {
            Some(z) => z,
            None => self.model.encoder.forward(x0)?,
        };
        let x_t = self.schedule.q_sample(x0, t, noise)?;
        let t_f: Vec<f32> = t.iter().map(|&v| v as f32).collect();
        let t_tensor = Tensor::from_vec(t_f, b, &self.device)?;
        let output = self.model.unet.forward(&x_t, &t_tensor, &z)?;
        let target = self.schedule.target(x0, t, noise)?;
        let w = Tensor::from_vec(weights.to_vec(), (b, 1), &self.device)?;
        let per_item = (output - target)?.sqr()?.flatten_from(1)?.mean_keepdim(1)?;
        let loss_eps = per_item.broadcast_mul(&w)?.mean_all()?;
        let mut loss = loss_eps.clone();
        let mut loss_detail_value = 0.0;
        let detail = batch
            .detail
            .as_ref()
            .filter(|_| self.config.networks.trains_detail());
        if let Some((input, target)) = detail {
            let k = self.config.detail_batch.unwrap_or(b).clamp(1, b);
            let (input, target) = if k < input.dim(0)? {
                (input.narrow(0, 0, k)?, target.narrow(0, 0, k)?)
            } else {
                (input.clone(), target.clone())
            };
            let pred = self.model.detail.forward(&input)?;
            let ld = detail_loss_of(surface, &input, &pred, &target)?;
            loss_detail_value = ld.to_scalar::<f32>()?;
            loss = (loss + ld)?;
        }
        let (step, grad_norm, lr) = self.optimise(&loss)?;
        Ok(StepStats {
            step,
            loss_eps: loss_eps.to_scalar::<f32>()?,
            loss_detail: loss_detail_value,
            grad_norm,
            lr,
        })
    }

    /// A step of the detail decoder alone ([`TrainNetworks::Detail`]); the outer `Result` is
    /// candle's, the inner one says the batch has no detail data.
    fn detail_step_on(
        &mut self,
        batch: &TrainBatch,
        surface: Option<&SurfaceLoss>,
    ) -> candle_core::Result<Result<StepStats>> {
        let Some((input, target)) = &batch.detail else {
            return Ok(Err(Error::Invalid(
                "training the detail decoder alone needs batches with detail data".into(),
            )));
        };
        let pred = self.model.detail.forward(input)?;
        let loss = detail_loss_of(surface, input, &pred, target)?;
        let (step, grad_norm, lr) = self.optimise(&loss)?;
        Ok(Ok(StepStats {
            step,
            loss_eps: 0.0,
            loss_detail: loss.to_scalar::<f32>()?,
            grad_norm,
            lr,
        }))
    }

    /// A step of the sketch alone ([`TrainNetworks::Sketch`]) on the kept encoder's `codes`
    /// of `batch`; its mean squared error is reported as `loss_eps`. The outer `Result` is
    /// candle's, the inner one says the model has no sketch.
    fn sketch_step_on(
        &mut self,
        batch: &TrainBatch,
        codes: &Tensor,
    ) -> candle_core::Result<Result<StepStats>> {
        let Some(sketch) = &self.model.sketch else {
            return Ok(Err(Error::Invalid(
                "training the sketch needs a model with one".into(),
            )));
        };
        let loss = (sketch.forward(codes)? - &batch.coarse)?
            .sqr()?
            .mean_all()?;
        let (step, grad_norm, lr) = self.optimise(&loss)?;
        Ok(Ok(StepStats {
            step,
            loss_eps: loss.to_scalar::<f32>()?,
            loss_detail: 0.0,
            grad_norm,
            lr,
        }))
    }

    /// Back-propagates `loss`, clips, takes the AdamW step at the warmed-up learning rate and
    /// updates the moving average; returns (step, gradient norm before clipping, lr).
    fn optimise(&mut self, loss: &Tensor) -> candle_core::Result<(u64, f64, f64)> {
        let grads = loss.backward()?;
        let grad_norm = self.opt.grad_norm(&grads)?;
        let scale = if grad_norm > self.config.grad_clip && grad_norm > 0.0 {
            self.config.grad_clip / grad_norm
        } else {
            1.0
        };
        let step = self.opt.step_count() + 1;
        let warm = self.config.warmup_steps.max(1);
        let lr = self.config.adamw.lr * (step.min(warm) as f64 / warm as f64);
        self.opt.step(&grads, lr, scale)?;
        self.ema.update(self.opt.params(), step - 1)?;
        Ok((step, grad_norm, lr))
    }

    /// Writes a checkpoint (weights, EMA, optimiser moments, rng, step) to `dir`, atomically
    /// replacing an earlier checkpoint there.
    pub fn save_checkpoint(&self, dir: &Path, elapsed_secs: f64) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let mut tensors = self.opt.state_tensors();
        for ((name, p), e) in self.opt.params().iter().zip(self.ema.tensors()) {
            tensors.insert(format!("p.{name}"), p.as_tensor().clone());
            tensors.insert(format!("ema.{name}"), e.clone());
        }
        for (name, p) in &self.frozen {
            tensors.insert(format!("p.{name}"), p.as_tensor().clone());
        }
        let path = dir.join(CHECKPOINT_TENSORS);
        let tmp = dir.join(format!(".{CHECKPOINT_TENSORS}.tmp"));
        candle_core::safetensors::save(&tensors, &tmp)
            .map_err(|e| Error::import(&path, e.to_string()))?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
        let state = CheckpointState {
            step: self.step(),
            rng_state: self.rng.state(),
            elapsed_secs: self.elapsed_before_secs + elapsed_secs,
            train: self.config.clone(),
            model: self.model_config.clone(),
        };
        let json = serde_json::to_string_pretty(&state)
            .map_err(|e| Error::Invalid(format!("checkpoint state: {e}")))?;
        crate::geometry::atomic::write_atomic(&dir.join(CHECKPOINT_STATE), true, |w| {
            w.write_all(json.as_bytes())
        })
    }

    /// Continues the run saved in `dir`, exactly where it stopped.
    pub fn resume(dir: &Path, device: &Device) -> Result<Self> {
        let state_path = dir.join(CHECKPOINT_STATE);
        let text = std::fs::read_to_string(&state_path).map_err(|e| Error::io(&state_path, e))?;
        let state: CheckpointState = serde_json::from_str(&text)
            .map_err(|e| Error::import(&state_path, format!("checkpoint state: {e}")))?;
        let mut trainer = Self::new(state.model.clone(), state.train.clone(), device)?;
        let path = dir.join(CHECKPOINT_TENSORS);
        let tensors = candle_core::safetensors::load(&path, device)
            .map_err(|e| Error::import(&path, e.to_string()))?;
        let missing = |k: &str| Error::import(&path, format!("checkpoint lacks {k}"));
        let mut shadow = Vec::new();
        for (name, p) in trainer.opt.params() {
            let key = format!("p.{name}");
            let value = tensors.get(&key).ok_or_else(|| missing(&key))?;
            p.set(value)
                .map_err(|e| Error::import(&path, format!("{key}: {e}")))?;
            let key = format!("ema.{name}");
            shadow.push(tensors.get(&key).ok_or_else(|| missing(&key))?.clone());
        }
        trainer.ema.set(shadow);
        for (name, p) in &trainer.frozen {
            let key = format!("p.{name}");
            let value = tensors.get(&key).ok_or_else(|| missing(&key))?;
            p.set(value)
                .map_err(|e| Error::import(&path, format!("{key}: {e}")))?;
        }
        trainer
            .opt
            .load_state(&tensors, state.step)
            .map_err(|e| Error::import(&path, e.to_string()))?;
        trainer.rng = SeededRng::from_state(state.rng_state);
        trainer.elapsed_before_secs = state.elapsed_secs;
        Ok(trainer)
    }

    /// Restarts the moving average at the current weights (e.g. when resuming a run whose
    /// average still carries its random initialisation).
    pub fn reset_ema(&mut self) -> Result<()> {
        let shadow = self
            .opt
            .params()
            .iter()
            .map(|(_, p)| p.as_tensor().detach().copy())
            .collect::<candle_core::Result<Vec<_>>>()
            .map_err(cerr)?;
        self.ema.set(shadow);
        Ok(())
    }

    /// Writes the EMA weights as a model folder (see [`weights::save`]).
    pub fn export(&self, dir: &Path, dtype: DType, overwrite: bool) -> Result<()> {
        self.export_weights(dir, dtype, overwrite, WeightSource::Ema)
    }

    /// Writes the chosen weights (EMA or live) as a model folder (see [`weights::save`]).
    pub fn export_weights(
        &self,
        dir: &Path,
        dtype: DType,
        overwrite: bool,
        source: WeightSource,
    ) -> Result<()> {
        let mut tensors: HashMap<String, Tensor> = self
            .opt
            .params()
            .iter()
            .zip(self.ema.tensors())
            .map(|((name, p), e)| {
                let t = match source {
                    WeightSource::Ema => e.clone(),
                    WeightSource::Live => p.as_tensor().detach(),
                };
                (name.clone(), t)
            })
            .collect();
        for (name, p) in &self.frozen {
            tensors.insert(name.clone(), p.as_tensor().detach());
        }
        weights::save(dir, &self.model_config, &tensors, dtype, overwrite)
    }

    /// The live (non-EMA) networks, e.g. for validation during training.
    pub fn model(&self) -> &ShapeModel {
        &self.model
    }

    /// The weight map of the live networks.
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }
}

/// Which copy of the weights an export writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightSource {
    /// The exponential moving average (smoother; the default).
    #[default]
    Ema,
    /// The optimiser's current weights.
    Live,
}

/// True when every value of `t` is the same (a deterministic initialisation).
fn is_constant(t: &Tensor) -> candle_core::Result<bool> {
    let lo = t.min_all()?.to_scalar::<f32>()?;
    let hi = t.max_all()?.to_scalar::<f32>()?;
    Ok(lo == hi)
}

#[cfg(test)]
mod tests;
