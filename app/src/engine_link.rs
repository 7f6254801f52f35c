//! The editor's link to the engine thread: the trained model is loaded once, an
//! [`EngineBackend`] runs it on a [`Worker`], and the editor submits encode and edit jobs
//! and polls their events each frame. Nothing here blocks the UI: submitting is a bounded
//! `try_send`, polling a `try_recv`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context as _, Result, anyhow};
use cns_edit_engine::candle_core::Device;
use cns_edit_engine::data::representation::RepresentationConfig;
use cns_edit_engine::edit::backend::{EngineBackend, EngineRequest};
use cns_edit_engine::edit::composite::CompositeMode;
use cns_edit_engine::edit::model_fit::{FitLimits, ModelFit};
use cns_edit_engine::edit::{EditConfig, EditEngine, ShapeLatent, ShapeState};
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::model::prior::LatentPrior;
use cns_edit_engine::model::weights::ShapeModel;
use cns_edit_engine::ops::Operation;
use cns_edit_engine::ops::symmetry::MirrorAxis;
use cns_edit_engine::worker::{Event, JobId, Worker};

pub use crate::assets::MODEL_DIR_ENV;

/// The model the editor uses: `CNS_EDIT_MODEL` when set, else the shipped bench model (the
/// commands' rule, [`crate::assets::model_dir_for`], without a `--model`).
pub fn default_model_dir() -> PathBuf {
    crate::assets::model_dir_for(None, "bench")
}

/// The shipped default latent of a model folder: the code of its category's demo shape
/// (`latents/demo_bench.cnslatent`, `latents/demo_chair.cnslatent`), decoded at startup
/// instead of encoding the procedural shape (a decode is several times faster).
pub fn default_latent_path(model_dir: &Path, category: &str) -> PathBuf {
    model_dir
        .join("latents")
        .join(format!("demo_{category}.cnslatent"))
}

/// A loaded model, ready to start a worker around (loading takes a moment: do it once).
pub struct LoadedModel {
    engine: EditEngine,
    /// The folder it came from.
    pub dir: PathBuf,
    /// What opened shapes are judged by (the code prior and the validation split's limits).
    pub fit: FitReference,
}

/// How the editor tells whether the model knows an opened shape: the model's code prior and
/// the limits measured on its validation split (`cns-edit fit-limits`), each when the model
/// folder has them.
#[derive(Clone, Debug, Default)]
pub struct FitReference {
    /// The code prior (`prior.safetensors`).
    pub prior: Option<LatentPrior>,
    /// The limits (`fit_limits.json`).
    pub limits: Option<FitLimits>,
}

impl FitReference {
    /// Reads what `dir` has; a missing or unreadable file leaves its part out (logged).
    pub fn load(dir: &Path) -> Self {
        let prior = LatentPrior::load(dir)
            .inspect_err(|e| tracing::warn!("no code prior for the fit check: {e}"))
            .ok();
        let limits = FitLimits::load(dir)
            .inspect_err(|e| tracing::warn!("no fit limits: {e}"))
            .ok()
            .flatten();
        Self { prior, limits }
    }

    /// How well the model knows `state` (just loaded), and why it falls outside the limits
    /// when it does.
    pub fn judge(&self, state: &ShapeState) -> (ModelFit, Option<String>) {
        let fit = ModelFit::of(state, self.prior.as_ref());
        let why = self.limits.as_ref().and_then(|l| l.judge(&fit));
        (fit, why)
    }
}

impl LoadedModel {
    /// Loads the model in `dir` with the default edit settings.
    pub fn load(dir: &Path) -> Result<Self> {
        Self::load_with(dir, EditConfig::default())
    }

    /// Loads the model in `dir` with edit settings `config` (e.g. fewer steps, for tests).
    pub fn load_with(dir: &Path, config: EditConfig) -> Result<Self> {
        let model = ShapeModel::load(dir, &Device::Cpu)
            .with_context(|| format!("loading the model in {}", dir.display()))?;
        let engine = EditEngine::new(model, config)?;
        Ok(Self {
            engine,
            dir: dir.to_path_buf(),
            fit: FitReference::load(dir),
        })
    }

    /// The TSDF resolution the model works at.
    pub fn resolution(&self) -> usize {
        self.engine.resolution()
    }

    /// The model's shape representation (its TSDF truncation among it).
    pub fn representation(&self) -> &RepresentationConfig {
        &self.engine.model().config.representation
    }

    /// The shape category the model was trained on (`"bench"`, `"chair"`).
    pub fn category(&self) -> &str {
        &self.engine.model().config.category
    }
}

/// What the running job is for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum JobKind {
    /// Encoding a shape into the latent space; the label names it in the history.
    Encode(String),
    /// An edit; the label names it in the history.
    Edit(String),
    /// Decoding a saved latent (a new document from that file).
    Decode(PathBuf),
}

/// The job in flight and its last progress.
#[derive(Clone, Debug)]
pub struct RunningJob {
    /// Its id.
    pub id: JobId,
    /// What it is for.
    pub kind: JobKind,
    /// Last step reported (0 before the first).
    pub step: usize,
    /// Steps at most.
    pub max_steps: usize,
    /// Loss at the last step.
    pub loss: Option<f32>,
    /// When it was submitted.
    pub started: std::time::Instant,
    /// Whether the user asked to cancel.
    pub cancelling: bool,
}

/// What a finished job left.
pub enum JobResult {
    /// It produced a shape, after this many seconds.
    Done(JobKind, Box<ShapeState>, f32),
    /// The user cancelled it.
    Cancelled(JobKind),
    /// It failed (the message says why).
    Failed(JobKind, String),
}

/// The worker and its job.
pub struct EngineLink {
    worker: Worker<EngineRequest, ShapeState>,
    resolution: usize,
    category: String,
    fit: FitReference,
    running: Option<RunningJob>,
    /// The newest preview mesh of the running edit.
    pub preview: Option<Arc<cns_edit_engine::geometry::TriMesh>>,
}

impl EngineLink {
    /// Starts the engine thread around `model`; `wake` runs after each event (the UI passes
    /// `ctx.request_repaint()`).
    pub fn start(model: LoadedModel, wake: impl Fn() + Send + Sync + 'static) -> Result<Self> {
        let resolution = model.resolution();
        let category = model.category().to_owned();
        let fit = model.fit;
        let worker = Worker::spawn(EngineBackend::new(model.engine), wake)?;
        Ok(Self {
            worker,
            resolution,
            category,
            fit,
            running: None,
            preview: None,
        })
    }

    /// The TSDF resolution the model works at.
    pub fn resolution(&self) -> usize {
        self.resolution
    }

    /// The shape category the model was trained on.
    pub fn category(&self) -> &str {
        &self.category
    }

    /// What opened shapes are judged by.
    pub fn fit_reference(&self) -> &FitReference {
        &self.fit
    }

    /// The job in flight.
    pub fn running(&self) -> Option<&RunningJob> {
        self.running.as_ref()
    }

    /// Whether a job is in flight.
    pub fn is_busy(&self) -> bool {
        self.running.is_some()
    }

    fn submit(&mut self, kind: JobKind, request: EngineRequest) -> Result<JobId> {
        if self.running.is_some() {
            return Err(anyhow!(
                "the engine is busy: wait for the running job or cancel it"
            ));
        }
        let id = self.worker.submit(request)?;
        self.preview = None;
        self.running = Some(RunningJob {
            id,
            kind,
            step: 0,
            max_steps: 0,
            loss: None,
            started: std::time::Instant::now(),
            cancelling: false,
        });
        Ok(id)
    }

    /// Encodes `volume` (the document's TSDF, any resolution: the state keeps showing it);
    /// `label` names the result in the history.
    pub fn encode(&mut self, label: String, volume: Arc<Volume>) -> Result<JobId> {
        self.submit(JobKind::Encode(label), EngineRequest::Encode(volume))
    }

    /// Decodes `latent` in place of encoding the current shape `exact` (a shipped default
    /// latent of the shape on screen): the result replaces the current state like an
    /// [`Self::encode`] does, still showing `exact`.
    pub fn decode_as(
        &mut self,
        label: String,
        latent: ShapeLatent,
        exact: Arc<Volume>,
    ) -> Result<JobId> {
        let request = EngineRequest::Decode {
            latent,
            exact: Some(exact),
        };
        self.submit(JobKind::Encode(label), request)
    }

    /// Decodes the latent read from `path` (with the exact TSDF saved in it, if any) into a
    /// new document.
    pub fn decode(
        &mut self,
        path: PathBuf,
        latent: ShapeLatent,
        exact: Option<Arc<Volume>>,
    ) -> Result<JobId> {
        self.submit(
            JobKind::Decode(path),
            EngineRequest::Decode { latent, exact },
        )
    }

    /// Runs `ops` on `shape` in `mode` (mirrored across `symmetry`'s plane when given);
    /// `label` names the result in the history.
    pub fn edit(
        &mut self,
        label: String,
        shape: Arc<ShapeState>,
        ops: Vec<Operation>,
        mode: CompositeMode,
        symmetry: Option<MirrorAxis>,
    ) -> Result<JobId> {
        self.submit(
            JobKind::Edit(label),
            EngineRequest::Edit {
                shape,
                ops,
                mode,
                symmetry,
            },
        )
    }

    /// Asks the running job to stop at its next step.
    pub fn cancel(&mut self) {
        if let Some(job) = &mut self.running {
            job.cancelling = true;
            self.worker.cancel();
        }
    }

    /// Reads the waiting events: progress updates the running job, a final event ends it
    /// and is returned.
    pub fn poll(&mut self) -> Option<JobResult> {
        while let Some(event) = self.worker.try_recv() {
            let Some(job) = &mut self.running else {
                continue;
            };
            match event {
                Event::Progress {
                    job: id,
                    step,
                    max_steps,
                    loss,
                    preview,
                } if id == job.id => {
                    job.step = step;
                    job.max_steps = max_steps;
                    job.loss = Some(loss);
                    if preview.is_some() {
                        self.preview = preview;
                    }
                }
                Event::Done { job: id, output } if id == job.id => {
                    let kind = job.kind.clone();
                    let secs = job.started.elapsed().as_secs_f32();
                    self.running = None;
                    self.preview = None;
                    return Some(JobResult::Done(kind, Box::new(output), secs));
                }
                Event::Cancelled { job: id } if id == job.id => {
                    let kind = job.kind.clone();
                    self.running = None;
                    self.preview = None;
                    return Some(JobResult::Cancelled(kind));
                }
                Event::Failed { job: id, error } if id == job.id => {
                    let kind = job.kind.clone();
                    self.running = None;
                    self.preview = None;
                    return Some(JobResult::Failed(kind, error));
                }
                other => tracing::debug!(?other, "event of an earlier job ignored"),
            }
        }
        None
    }
}
