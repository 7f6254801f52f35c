//! Whole edits on a trained shape model: a TSDF -> its latent (encoder, z refinement, x_t),
//! a latent -> its shape (DDIM from x_t, detail decoder, marching cubes), and a list of
//! operations -> the edited shape: the exact geometric proposal on the document's TSDF (the
//! first preview), the coupled optimisation of x_t near the edit and/or z with a preview per
//! step, the final decode, and the composite of the two ([`composite`]: the input exactly
//! outside the edit, the model's change only inside it).
//!
//! [`EditEngine`] owns the model and is what the worker thread ([`backend::EngineBackend`])
//! and `cns-edit edit` drive. Every long loop calls back once per step; an error from the
//! callback (e.g. [`Error::Cancelled`]) stops it at once.

pub mod backend;
pub mod composite;
pub mod latent;
pub mod model_fit;
pub mod session_file;
pub mod spec;

use std::sync::Arc;
use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::cns::coords::EditGrid;
use crate::cns::{CnsConfig, CnsSession, FeatureTargets, StepView, StopReason};
use crate::data::representation::{self, ShapeLayout};
use crate::diffusion::{NoiseSchedule, SeededRng, randn, respaced_timesteps};
use crate::geometry::{TriMesh, Volume, marching_cubes};
use crate::model::ShapeModel;
use crate::model::coarse_fit::CoarseFitConfig;
use crate::model::generate::RefineConfig;
use crate::ops::symmetry::MirrorAxis;
use crate::ops::{self, EditTargets, Operation, Region};
use crate::{Error, Result};
use composite::{CompositeMode, CompositeReport, CompositeSettings, Compositor};
pub use latent::{LATENT_EXTENSION, ShapeLatent};

/// How the edit's x_t is obtained from the input's coarse volume x0.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum XtMethod {
    /// `q_sample(x0, t, noise)` with noise from the config's seed.
    ForwardNoise,
    /// Deterministic DDIM inversion of x0 up to t with the refined z.
    DdimInversion,
}

/// Settings of an [`EditEngine`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EditConfig {
    /// The co-optimisation (t, lr, step budget, stop rule, seed).
    pub cns: CnsConfig,
    /// Adam steps refining the encoder's z on the input's diffusion loss (DESIGN §3; the paper
    /// uses a few hundred on a GPU).
    pub refine_steps: usize,
    /// Learning rate of the refinement.
    pub refine_lr: f64,
    /// Noised copies of x0 per refinement step (timesteps uniform in `0..=t`).
    pub refine_batch: usize,
    /// How x_t is made from the input (DDIM inversion by default: it keeps the input better).
    pub x_t_method: XtMethod,
    /// Model calls of the DDIM inversion (when [`XtMethod::DdimInversion`]).
    pub inversion_steps: usize,
    /// The load's fit of the coarse volume to the detail decoder
    /// ([`ShapeModel::fit_coarse`]; 0 steps: the shape's own coarse volume), the x0 the
    /// latent is made to decode to: the true coarse volume decodes to what the detail decoder
    /// guesses of the finest level, the fitted one to the shape.
    #[serde(default)]
    pub coarse_fit: CoarseFitConfig,
    /// Rounds correcting x_t at load: each decodes the latent, adds what the decode missed of
    /// x0 to the inversion's start and inverts again (the round trip through the U-Net keeps
    /// a fitted x0's sharpness only so; one round gets it back).
    #[serde(default = "default_inversion_rounds")]
    pub inversion_rounds: usize,
    /// Model calls of the final DDIM decode from t to the clean sample.
    pub decode_steps: usize,
    /// A preview mesh every this many optimisation steps (0: none).
    pub preview_every: usize,
    /// At least this many seconds between two of the model's previews (each costs a decode,
    /// the composite and a mesh at the document's resolution); the first comes at once.
    #[serde(default = "default_preview_interval")]
    pub preview_interval: f32,
    /// Whether previews run the detail decoder (sharper, slower) or show the coarse level.
    pub preview_detail: bool,
    /// Drag: the point counts as arrived within this many F cells of the target.
    pub drag_tolerance: f32,
    /// What the result is made of: the composite (default), the proposal alone or the
    /// model's whole-shape decode.
    #[serde(default)]
    pub composite: CompositeSettings,
}

impl EditConfig {
    /// The load's z refinement with these settings (seeded noise, timesteps in `0..=t`).
    pub fn refine_config(&self) -> RefineConfig {
        RefineConfig {
            steps: self.refine_steps,
            lr: self.refine_lr,
            batch: self.refine_batch.max(1),
            max_t: self.cns.t + 1,
            seed: self.cns.seed ^ 0x5eed_0f2e_f14e,
        }
    }
}

impl Default for EditConfig {
    fn default() -> Self {
        Self {
            cns: CnsConfig::default(),
            // Off: the edits and the reconstruction are the same without it (docs/EVAL.md,
            // session 11), and the familiarity check that needed its drifting code measures
            // the denoising error's gradient at the encoder's code instead (session 15).
            refine_steps: 0,
            refine_lr: 5e-2,
            refine_batch: 2,
            // Measured on 3 validation benches with the interim model: reconstruction IoU
            // 0.835 by DDIM inversion against 0.645 by forward noising (see the report).
            x_t_method: XtMethod::DdimInversion,
            inversion_steps: 10,
            coarse_fit: CoarseFitConfig::default(),
            inversion_rounds: default_inversion_rounds(),
            decode_steps: 10,
            preview_every: 1,
            preview_interval: default_preview_interval(),
            preview_detail: true,
            drag_tolerance: 0.5,
            composite: CompositeSettings::default(),
        }
    }
}

/// Rounds of the load's x_t correction by default (TRAINING.md, session 29: the second round
/// adds 0.0006 of IoU on the probe's 16 benches).
fn default_inversion_rounds() -> usize {
    1
}

/// Seconds between the model's previews by default: a few per second.
fn default_preview_interval() -> f32 {
    1.0
}

/// A shape as the document holds it: its exact TSDF (what the user sees, picks and exports)
/// and its place in the model's spaces.
#[derive(Clone, Debug)]
pub struct ShapeState {
    /// Where the shape sits in the model's spaces.
    pub latent: ShapeLatent,
    /// The shape: its exact TSDF at the document's resolution (canonical frame): the input's
    /// own, then each edit's composite.
    pub volume: Arc<Volume>,
    /// Its surface (canonical frame).
    pub mesh: Arc<TriMesh>,
    /// What the latent decodes to, at the model's resolution (the reconstruction edits
    /// measure the model's change against).
    pub model_volume: Arc<Volume>,
    /// The diffusion loss of the shape under the encoder's own code, measured when it was
    /// loaded ([`model_fit::FIT_TIMESTEPS`]); `None` for states made otherwise (edits,
    /// decoded latents).
    pub denoising_error: Option<f64>,
    /// How much shape the model's coarse volume of it holds, measured with the error
    /// ([`crate::model::weights::ShapeModel::shape_energy`]); `None` where the error is.
    pub shape_energy: Option<f64>,
}

impl ShapeState {
    /// A state showing `volume` (the document's TSDF) with the model's `latent` and its
    /// decode `model_volume`; the surface is extracted here.
    pub fn new(latent: ShapeLatent, volume: Arc<Volume>, model_volume: Arc<Volume>) -> Self {
        let mesh = Arc::new(marching_cubes::extract(&volume, 0.0));
        Self {
            latent,
            volume,
            mesh,
            model_volume,
            denoising_error: None,
            shape_energy: None,
        }
    }
}

/// One optimisation step of an edit, as reported to the caller.
#[derive(Clone, Debug)]
pub struct EditProgress {
    /// Step number (1-based).
    pub step: usize,
    /// The step budget.
    pub max_steps: usize,
    /// The edit's L1 loss at this step.
    pub loss: f32,
    /// The shape as this step's z predicts it (x0_hat), when a preview is due.
    pub preview: Option<Arc<TriMesh>>,
}

/// What an edit did, beside its result.
#[derive(Clone, Debug)]
pub struct EditOutcome {
    /// Optimisation steps taken.
    pub steps: usize,
    /// The edit loss of each step.
    pub losses: Vec<f32>,
    /// Why the optimisation stopped.
    pub stop: StopReason,
    /// Final tracked point of each drag (canonical frame), in the order of the operations.
    pub drag_points: Vec<Vec3>,
    /// From the start of the edit to its first preview (the exact proposal's).
    pub first_preview: Option<Duration>,
    /// What the model did to the proposal.
    pub composite: CompositeReport,
    /// Setup (F0, targets) and optimisation, previews included.
    pub optimize_time: Duration,
    /// The final decode (DDIM, detail decoder, marching cubes).
    pub decode_time: Duration,
}

/// A trained model ready to encode, decode and edit shapes.
pub struct EditEngine {
    model: ShapeModel,
    schedule: NoiseSchedule,
    config: EditConfig,
    grid: EditGrid,
    layout: ShapeLayout,
    device: Device,
}

fn cerr(context: &'static str) -> impl Fn(candle_core::Error) -> Error {
    move |e| Error::from_candle(context, e)
}

impl EditEngine {
    /// An engine around `model`, whose weights are on the CPU.
    pub fn new(model: ShapeModel, config: EditConfig) -> Result<Self> {
        Self::with_device(model, config, Device::Cpu)
    }

    /// An engine around `model`, whose weights live on `device`.
    pub fn with_device(model: ShapeModel, config: EditConfig, device: Device) -> Result<Self> {
        let schedule = NoiseSchedule::new(model.config.schedule)?;
        if config.cns.t >= schedule.num_train_timesteps() {
            return Err(Error::Invalid(format!(
                "edit timestep {} is past the schedule's {}",
                config.cns.t,
                schedule.num_train_timesteps()
            )));
        }
        if config.decode_steps == 0 {
            return Err(Error::Invalid("decode_steps must be at least 1".into()));
        }
        let layout = ShapeLayout::new(&model.config.representation)?;
        let unet = &model.config.unet;
        let stride = unet.output_block_stride(unet.feature_block);
        if stride == 0 || !layout.coarse_size.is_multiple_of(stride) {
            return Err(Error::Invalid(format!(
                "feature block stride {stride} does not divide the coarse size {}",
                layout.coarse_size
            )));
        }
        let rep = &model.config.representation;
        // Coarse cell o sits on the TSDF grid where the wavelet puts it; F cell f is coarse
        // cell f * stride (stride-2 convolutions keep the first cell's centre).
        let origin = crate::wavelet::approx_center(rep.wavelet, rep.mode, rep.levels, 0.0);
        let grid = EditGrid::with_origin(layout.resolution, layout.coarse_size / stride, origin);
        Ok(Self {
            model,
            schedule,
            config,
            grid,
            layout,
            device,
        })
    }

    /// The model.
    pub fn model(&self) -> &ShapeModel {
        &self.model
    }

    /// The settings.
    pub fn config(&self) -> &EditConfig {
        &self.config
    }

    /// Changes the settings (the model stays).
    pub fn set_config(&mut self, config: EditConfig) {
        self.config = config;
    }

    /// The coordinate mapping of the model's TSDF and feature grids.
    pub fn grid(&self) -> &EditGrid {
        &self.grid
    }

    /// The TSDF resolution the model works at.
    pub fn resolution(&self) -> usize {
        self.layout.resolution
    }

    /// Model calls [`Self::from_volume`] makes (its `on_step` total).
    pub fn load_steps(&self) -> usize {
        let inversion = match self.config.x_t_method {
            XtMethod::ForwardNoise => 0,
            XtMethod::DdimInversion => self.config.inversion_steps.min(self.config.cns.t + 1),
        };
        let rounds = self.config.inversion_rounds;
        self.config.refine_steps
            + self.config.coarse_fit.steps
            + inversion * (1 + rounds)
            + self.decode_calls() * (1 + rounds)
    }

    fn decode_calls(&self) -> usize {
        self.config.decode_steps.min(self.config.cns.t + 1)
    }

    /// Encodes a TSDF (canonical frame, any resolution: it is the document's shape, and the
    /// model sees it resampled to [`Self::resolution`]): encoder, z refinement, the coarse
    /// fit, x_t (corrected towards the fit), then the decode of that latent (the
    /// reconstruction edits measure the model's change against).
    /// The state shows `tsdf` itself. `on_step(done, total)` runs before each model call; an
    /// error from it cancels.
    pub fn from_volume(
        &self,
        tsdf: &Volume,
        on_step: &mut dyn FnMut(usize, usize) -> Result<()>,
    ) -> Result<ShapeState> {
        self.from_shared_volume(Arc::new(tsdf.clone()), on_step)
    }

    /// [`Self::from_volume`] for a TSDF the caller shares (the state keeps that `Arc`).
    pub fn from_shared_volume(
        &self,
        tsdf: Arc<Volume>,
        on_step: &mut dyn FnMut(usize, usize) -> Result<()>,
    ) -> Result<ShapeState> {
        if tsdf.n < 4 {
            return Err(Error::Invalid(format!(
                "the TSDF is {}^3, too small to encode",
                tsdf.n
            )));
        }
        let total = self.load_steps();
        let mut done = 0usize;
        let mut tick = |on_step: &mut dyn FnMut(usize, usize) -> Result<()>| {
            done += 1;
            on_step(done, total)
        };
        let model_input = tsdf.resampled(self.layout.resolution);
        let x0 = self.model.coarse_of(&model_input, &self.device)?;
        let z0 = self.model.encode(&x0)?;
        let denoising_error =
            self.model
                .denoising_error(&x0, &z0, &model_fit::FIT_TIMESTEPS, model_fit::FIT_SEED)?;
        let shape_energy = self.model.shape_energy(&x0)?;
        let z = self.refine_z(&x0, &z0, &mut || tick(on_step))?;
        let fitted = self
            .model
            .fit_coarse(&x0, &tsdf, &self.config.coarse_fit, |_, _| tick(on_step))?;
        let t = self.config.cns.t;
        let mut start = fitted.clone();
        let mut x_t = self.x_t_of(&start, &z, &mut || tick(on_step))?;
        for _ in 0..self.config.inversion_rounds {
            let decoded = self.denoise_x0(&x_t, &z, t, &mut || tick(on_step))?;
            start = (&start + (&fitted - &decoded).map_err(cerr("x_t correction"))?)
                .map_err(cerr("x_t correction"))?;
            x_t = self.x_t_of(&start, &z, &mut || tick(on_step))?;
        }
        let latent = ShapeLatent {
            model: Some(self.model.config.identity()),
            ..ShapeLatent::from_tensors(&z, &x_t, t, self.config.cns.seed)?
        };
        let model_volume = self.decode_volume(&x_t, &z, t, &mut || tick(on_step))?;
        Ok(ShapeState {
            denoising_error: Some(denoising_error),
            shape_energy: Some(shape_energy),
            ..ShapeState::new(latent, tsdf, Arc::new(model_volume))
        })
    }

    /// Decodes a saved latent; the state shows the decode (no exact shape).
    pub fn from_latent(&self, latent: &ShapeLatent) -> Result<ShapeState> {
        self.from_latent_with(latent, None, &mut |_, _| Ok(()))
    }

    /// Decodes a saved latent with a per-model-call callback (`(done, total)`; an error
    /// cancels). The state shows `exact` when given (the document's own TSDF, saved beside
    /// the latent), else the decode.
    pub fn from_latent_with(
        &self,
        latent: &ShapeLatent,
        exact: Option<Arc<Volume>>,
        on_step: &mut dyn FnMut(usize, usize) -> Result<()>,
    ) -> Result<ShapeState> {
        let (z, x_t) = self.latent_tensors(latent)?;
        let total = self.config.decode_steps.min(latent.t + 1);
        let mut done = 0;
        let model_volume = Arc::new(self.decode_volume(&x_t, &z, latent.t, &mut || {
            done += 1;
            on_step(done, total)
        })?);
        let volume = exact.unwrap_or_else(|| model_volume.clone());
        Ok(ShapeState::new(latent.clone(), volume, model_volume))
    }

    /// Checks a latent against the model (the model that made it, when it says, and the
    /// shapes) and makes its tensors.
    fn latent_tensors(&self, latent: &ShapeLatent) -> Result<(Tensor, Tensor)> {
        let ours = self.model.config.identity();
        match &latent.model {
            Some(theirs) if *theirs != ours => {
                return Err(Error::Invalid(format!(
                    "the latent was made by {theirs}, the loaded model is {ours}: open it with \
                     the model that made it (--model DIR or CNS_EDIT_MODEL)"
                )));
            }
            Some(_) => {}
            None => tracing::warn!(
                "the latent does not say which model made it (written before latents recorded \
                 it); decoding it with {ours}"
            ),
        }
        let [c, s, _, _] = self.layout.coarse_shape();
        if latent.x_t_dims != [1, c, s, s, s] {
            return Err(Error::Invalid(format!(
                "the latent's x_t is {:?}, this model needs [1, {c}, {s}, {s}, {s}]",
                latent.x_t_dims
            )));
        }
        if latent.z.len() != self.model.config.unet.z_dim {
            return Err(Error::Invalid(format!(
                "the latent's z has {} values, this model needs {}",
                latent.z.len(),
                self.model.config.unet.z_dim
            )));
        }
        if latent.t >= self.schedule.num_train_timesteps() {
            return Err(Error::Invalid(format!(
                "the latent's timestep {} is past the schedule",
                latent.t
            )));
        }
        latent.to_tensors(&self.device)
    }

    /// Checks operations against the model's grid (before any work).
    pub fn validate(&self, ops: &[Operation]) -> Result<()> {
        if ops.is_empty() {
            return Err(Error::Invalid("the edit has no operations".into()));
        }
        for (i, op) in ops.iter().enumerate() {
            ops::validate(op, &self.grid)
                .map_err(|e| Error::Invalid(format!("operation {} ({}): {e}", i + 1, op.name())))?;
        }
        Ok(())
    }

    /// Applies `ops` together (one optimisation; their targets are joined) and decodes the
    /// result. `on_step` sees every step, with a preview mesh when one is due; an error from it
    /// cancels the edit.
    pub fn apply(
        &self,
        shape: &ShapeState,
        ops: &[Operation],
        on_step: &mut dyn FnMut(EditProgress) -> Result<()>,
    ) -> Result<ShapeState> {
        self.apply_detailed(shape, ops, None, on_step)
            .map(|(state, _)| state)
    }

    /// [`Self::apply_detailed`] in Symmetric mode, or plain when `symmetry` is `None`: `ops`
    /// with their mirror images across the plane as one edit, and the result made symmetric
    /// on the cells the edit changed and their mirrors ([`crate::ops::symmetry`]); the record
    /// counts the mirrored operations' steps too.
    pub fn apply_symmetric(
        &self,
        shape: &ShapeState,
        ops: &[Operation],
        protect: Option<&Region>,
        symmetry: Option<MirrorAxis>,
        on_step: &mut dyn FnMut(EditProgress) -> Result<()>,
    ) -> Result<(ShapeState, EditOutcome)> {
        let Some(axis) = symmetry else {
            return self.apply_detailed(shape, ops, protect, on_step);
        };
        let all = crate::ops::symmetry::with_mirrors(ops, axis);
        let (state, outcome) = self.apply_detailed(shape, &all, protect, on_step)?;
        let volume = crate::ops::symmetry::symmetrize_changes(&shape.volume, &state.volume, axis);
        Ok((
            ShapeState::new(state.latent, Arc::new(volume), state.model_volume),
            outcome,
        ))
    }

    /// [`Self::apply`] with an optional protected region (F kept at F0 there, an extra L1
    /// term) and the edit's record.
    ///
    /// The first preview (step 0) is the exact proposal on the document's TSDF; the model's
    /// previews and the result are composited as the config's [`CompositeSettings`] say.
    pub fn apply_detailed(
        &self,
        shape: &ShapeState,
        ops: &[Operation],
        protect: Option<&Region>,
        on_step: &mut dyn FnMut(EditProgress) -> Result<()>,
    ) -> Result<(ShapeState, EditOutcome)> {
        let start = Instant::now();
        self.validate(ops)?;
        if let Some(region) = protect
            && region.feature_cells(&self.grid).is_empty()
        {
            return Err(Error::Invalid(
                "field `protect`: the region is empty or outside the grid".into(),
            ));
        }
        let truncation = self.model.config.representation.truncation;
        let settings = self.config.composite;
        let proposal = crate::ops::geometry::proposal(&shape.volume, ops, truncation)?;
        let max_steps = match settings.mode {
            CompositeMode::Geometry => 0,
            CompositeMode::Composite => self.config.cns.max_steps.min(settings.max_model_steps),
            CompositeMode::Model => self.config.cns.max_steps,
        };
        on_step(EditProgress {
            step: 0,
            max_steps,
            loss: 0.0,
            preview: Some(Arc::new(marching_cubes::extract(&proposal, 0.0))),
        })?;
        let first_preview = Some(start.elapsed());
        let compositor = Compositor::new(
            &shape.volume,
            &proposal,
            &shape.model_volume,
            ops,
            truncation,
            settings,
        )?;
        if settings.mode == CompositeMode::Geometry {
            // The model re-encodes the result, so later edits start from it.
            let proposal = Arc::new(proposal.clone());
            let mut state = self.from_shared_volume(proposal.clone(), &mut |_, _| Ok(()))?;
            state.latent.frame = shape.latent.frame;
            let report = compositor.finish(&state.model_volume).report;
            let optimize_time = start.elapsed();
            return Ok((
                state,
                EditOutcome {
                    steps: 0,
                    losses: Vec::new(),
                    stop: StopReason::Skipped,
                    drag_points: Vec::new(),
                    first_preview,
                    composite: report,
                    optimize_time,
                    decode_time: Duration::ZERO,
                },
            ));
        }
        let (z0, x_t) = self.latent_tensors(&shape.latent)?;
        let t = shape.latent.t;
        let cns = CnsConfig {
            t,
            max_steps,
            ..self.config.cns
        };
        let mut session = CnsSession::from_x_t(&self.model.unet, x_t, &z0, cns)?;
        let mut source = EditTargets::new(
            ops,
            &session,
            &self.grid,
            &shape.model_volume,
            truncation,
            self.config.drag_tolerance,
        )?;
        if cns.x_t_radius > 0.0 {
            session.set_x_t_support(&source.support(cns.x_t_radius))?;
        }
        if cns.x_t_start_from_operator && cns.variables != crate::cns::OptimizedVariables::Z {
            session.set_x_t_start(source.moves())?;
        }
        let protect_targets = match protect {
            Some(region) => {
                let points = region.feature_cells(&self.grid);
                Some(FeatureTargets {
                    values: session.f0_at(&points)?,
                    points,
                })
            }
            None => None,
        };
        let preview_every = self.config.preview_every;
        // Infinite (or too long): no preview after the first; negative or NaN: every step.
        let interval = Duration::try_from_secs_f32(self.config.preview_interval.max(0.0))
            .unwrap_or(Duration::MAX);
        let mut last_preview: Option<Instant> = None;
        let optimized = session.optimize_with(
            &mut source,
            protect_targets.as_ref(),
            &mut |view: &StepView<'_>| {
                let step = view.report.step;
                let due = preview_every > 0
                    && (step - 1).is_multiple_of(preview_every)
                    && last_preview.is_none_or(|at| at.elapsed() >= interval);
                let preview = if due {
                    last_preview = Some(Instant::now());
                    let model = self.preview(view, t)?;
                    let volume = compositor.preview(&model);
                    Some(Arc::new(marching_cubes::extract(&volume, 0.0)))
                } else {
                    None
                };
                on_step(EditProgress {
                    step,
                    max_steps,
                    loss: view.report.loss,
                    preview,
                })
            },
        )?;
        let optimize_time = start.elapsed();
        tracing::info!(
            steps = optimized.steps,
            stop = ?optimized.stop,
            first = optimized.losses.first().copied().unwrap_or(0.0),
            last = optimized.losses.last().copied().unwrap_or(0.0),
            secs = optimize_time.as_secs_f32(),
            "edit optimised"
        );
        let decode_start = Instant::now();
        let model_volume =
            Arc::new(self.decode_volume(&optimized.x_t, &optimized.z, t, &mut || Ok(()))?);
        let composited = compositor.finish(&model_volume);
        let decode_time = decode_start.elapsed();
        tracing::info!(report = ?composited.report, "edit composited");
        let latent = ShapeLatent {
            frame: shape.latent.frame,
            model: Some(self.model.config.identity()),
            ..ShapeLatent::from_tensors(&optimized.z, &optimized.x_t, t, shape.latent.seed)?
        };
        let drag_points = source
            .drag_points()
            .into_iter()
            .map(|c| self.grid.world_from_feature(c))
            .collect();
        Ok((
            ShapeState::new(latent, Arc::new(composited.volume), model_volume),
            EditOutcome {
                steps: optimized.steps,
                losses: optimized.losses,
                stop: optimized.stop,
                drag_points,
                first_preview,
                composite: composited.report,
                optimize_time,
                decode_time,
            },
        ))
    }

    /// The preview of one optimisation step: x0_hat from the step's own noise prediction,
    /// decoded (with or without the detail decoder) and meshed.
    fn preview(&self, view: &StepView<'_>, t: usize) -> Result<Volume> {
        let c = cerr("edit preview");
        let output = self.model.unet.finish(view.cut).map_err(&c)?.detach();
        let x_t = view.x_t.detach();
        let eps = self
            .schedule
            .eps_from_output(&x_t, &[t], &output)
            .map_err(&c)?;
        let x0_hat = self.schedule.x0_from_eps(&x_t, &[t], &eps).map_err(&c)?;
        if self.config.preview_detail {
            self.model.decode(&x0_hat)
        } else {
            self.decode_coarse(&x0_hat)
        }
    }

    /// A normalised coarse volume -> TSDF with every finer detail zeroed (no network).
    fn decode_coarse(&self, x0: &Tensor) -> Result<Volume> {
        let norm =
            self.model.config.coarse_norm.as_ref().ok_or_else(|| {
                Error::Invalid("the model config has no coarse normalisation".into())
            })?;
        let raw = norm
            .denormalize_tensor(x0)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(cerr("coarse decode"))?;
        representation::decode(&raw, None, &self.model.config.representation)
    }

    /// Adam on z against the diffusion loss of x0 (seeded noise, timesteps in `0..=t`): the
    /// model's [`ShapeModel::refine_code`] with this engine's settings.
    fn refine_z(
        &self,
        x0: &Tensor,
        z0: &Tensor,
        tick: &mut dyn FnMut() -> Result<()>,
    ) -> Result<Tensor> {
        let config = self.config.refine_config();
        self.model.refine_code(x0, z0, &config, |_, _| tick())
    }

    /// x_t of x0 by the configured method.
    fn x_t_of(
        &self,
        x0: &Tensor,
        z: &Tensor,
        tick: &mut dyn FnMut() -> Result<()>,
    ) -> Result<Tensor> {
        let c = cerr("x_t");
        let t = self.config.cns.t;
        match self.config.x_t_method {
            XtMethod::ForwardNoise => {
                let mut rng = SeededRng::new(self.config.cns.seed);
                let noise = randn(&mut rng, x0.dims(), x0.dtype(), &self.device).map_err(&c)?;
                self.schedule.q_sample(x0, &[t], &noise).map_err(&c)
            }
            XtMethod::DdimInversion => {
                let timesteps = respaced_timesteps(
                    self.schedule.num_train_timesteps(),
                    self.config.inversion_steps.max(1),
                    t,
                )?;
                let mut x = x0.clone();
                let mut current: Option<usize> = None;
                for &t_next in timesteps.iter().rev() {
                    tick()?;
                    // The model at the current point and level (InversionTimestep::Current).
                    let eps = self.eps(&x, current.unwrap_or(0), z)?;
                    x = self
                        .schedule
                        .ddim_invert_step(&x, current, t_next, &eps)
                        .map_err(&c)?
                        .sample;
                    current = Some(t_next);
                }
                Ok(x)
            }
        }
    }

    /// The U-Net's noise prediction at one timestep (a v-model's output converted).
    fn eps(&self, x: &Tensor, t: usize, z: &Tensor) -> Result<Tensor> {
        let c = cerr("U-Net");
        let tt = Tensor::new(&[t as f32], &self.device).map_err(&c)?;
        let output = self.model.unet.forward(x, &tt, z).map_err(&c)?.detach();
        self.schedule.eps_from_output(x, &[t], &output).map_err(&c)
    }

    /// Deterministic DDIM from x_t at `t` to the clean sample with z, then the detail decoder.
    fn decode_volume(
        &self,
        x_t: &Tensor,
        z: &Tensor,
        t: usize,
        tick: &mut dyn FnMut() -> Result<()>,
    ) -> Result<Volume> {
        self.model.decode(&self.denoise_x0(x_t, z, t, tick)?)
    }

    /// The clean coarse volume of `x_t` at `t`: the final decode's DDIM steps.
    fn denoise_x0(
        &self,
        x_t: &Tensor,
        z: &Tensor,
        t: usize,
        tick: &mut dyn FnMut() -> Result<()>,
    ) -> Result<Tensor> {
        let c = cerr("decode");
        let timesteps = respaced_timesteps(
            self.schedule.num_train_timesteps(),
            self.config.decode_steps,
            t,
        )?;
        let mut rng = SeededRng::new(self.config.cns.seed);
        let mut x = x_t.clone();
        for (i, &step_t) in timesteps.iter().enumerate() {
            tick()?;
            let eps = self.eps(&x, step_t, z)?;
            let prev = timesteps.get(i + 1).copied();
            x = self
                .schedule
                .ddim_step(&x, step_t, prev, &eps, 0.0, &mut rng)
                .map_err(&c)?
                .sample;
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests;
