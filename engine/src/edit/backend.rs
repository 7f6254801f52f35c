//! The [`EditEngine`] as the worker thread's backend: load a TSDF or a saved latent, apply an
//! edit, with progress (step, loss, preview mesh) and cancellation through the job context.

use std::sync::Arc;

use super::spec::EditSpec;
use super::{EditEngine, ShapeLatent, ShapeState};
use crate::Result;
use crate::geometry::Volume;
use crate::ops::Operation;
use crate::worker::{Backend, JobContext, JobOutput};

/// What the UI asks the engine for.
#[derive(Clone, Debug)]
pub enum EngineRequest {
    /// Encode a TSDF at the model's resolution (canonical frame).
    LoadVolume(Arc<Volume>),
    /// Decode a saved latent.
    LoadLatent(ShapeLatent),
    /// Apply operations to a shape (one optimisation, one history entry).
    Edit {
        /// The shape to edit.
        shape: Arc<ShapeState>,
        /// The operations, applied together.
        ops: Vec<Operation>,
    },
    /// Apply a full spec (operations and an optional protected region) to a shape.
    EditSpec {
        /// The shape to edit.
        shape: Arc<ShapeState>,
        /// The operations and the protected region.
        spec: EditSpec,
    },
}

/// Runs [`EngineRequest`]s on an [`EditEngine`].
pub struct EngineBackend {
    engine: EditEngine,
}

impl EngineBackend {
    /// A backend around `engine`.
    pub fn new(engine: EditEngine) -> Self {
        Self { engine }
    }

    /// The engine.
    pub fn engine(&self) -> &EditEngine {
        &self.engine
    }
}

fn output(state: ShapeState) -> JobOutput {
    JobOutput {
        volume: state.volume,
        mesh: state.mesh,
        latent: Some(Arc::new(state.latent)),
    }
}

impl Backend for EngineBackend {
    type Request = EngineRequest;

    fn run(&mut self, request: EngineRequest, ctx: &JobContext) -> Result<JobOutput> {
        let mut load_step = |done: usize, total: usize| {
            ctx.check_cancelled()?;
            if done > 1 {
                ctx.progress(done - 1, total, 0.0, None);
            }
            Ok(())
        };
        let state = match request {
            EngineRequest::LoadVolume(volume) => {
                self.engine.from_volume(&volume, &mut load_step)?
            }
            EngineRequest::LoadLatent(latent) => {
                self.engine.from_latent_with(&latent, &mut load_step)?
            }
            EngineRequest::Edit { shape, ops } => self.edit(&shape, &ops, None, ctx)?,
            EngineRequest::EditSpec { shape, spec } => {
                self.edit(&shape, &spec.operations, spec.protect.as_ref(), ctx)?
            }
        };
        Ok(output(state))
    }
}

impl EngineBackend {
    fn edit(
        &self,
        shape: &ShapeState,
        ops: &[Operation],
        protect: Option<&crate::ops::Region>,
        ctx: &JobContext,
    ) -> Result<ShapeState> {
        let (state, outcome) = self.engine.apply_detailed(shape, ops, protect, &mut |p| {
            ctx.check_cancelled()?;
            ctx.progress(p.step, p.max_steps, p.loss, p.preview);
            Ok(())
        })?;
        tracing::info!(
            job = ctx.job(),
            steps = outcome.steps,
            stop = ?outcome.stop,
            "edit done"
        );
        Ok(state)
    }
}
