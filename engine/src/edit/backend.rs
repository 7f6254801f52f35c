//! The [`EditEngine`] as the worker thread's backend: encode a TSDF or decode a saved latent,
//! apply an edit, with progress (step, loss, preview mesh) and cancellation through the job
//! context. Every job produces the shape itself ([`ShapeState`]).

use std::sync::Arc;

use super::composite::CompositeMode;
use super::{EditEngine, ShapeLatent, ShapeState};
use crate::Result;
use crate::geometry::Volume;
use crate::ops::Operation;
use crate::ops::symmetry::MirrorAxis;
use crate::worker::{Backend, JobContext};

/// What the UI asks the engine for.
#[derive(Clone, Debug)]
pub enum EngineRequest {
    /// Encode a TSDF (canonical frame, the document's resolution): the state shows it exactly.
    Encode(Arc<Volume>),
    /// Decode a saved latent; the state shows `exact` when the file carried the exact shape.
    Decode {
        /// The latent.
        latent: ShapeLatent,
        /// The document's TSDF saved with it, if any.
        exact: Option<Arc<Volume>>,
    },
    /// Apply operations to a shape (one optimisation, one history entry).
    Edit {
        /// The shape to edit.
        shape: Arc<ShapeState>,
        /// The operations, applied together.
        ops: Vec<Operation>,
        /// What the result is made of.
        mode: CompositeMode,
        /// Symmetric mode's mirror plane, if on.
        symmetry: Option<MirrorAxis>,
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

impl Backend for EngineBackend {
    type Request = EngineRequest;
    type Output = ShapeState;

    fn run(&mut self, request: EngineRequest, ctx: &JobContext<ShapeState>) -> Result<ShapeState> {
        let mut load_step = |done: usize, total: usize| {
            ctx.check_cancelled()?;
            if done > 1 {
                ctx.progress(done - 1, total, 0.0, None);
            }
            Ok(())
        };
        match request {
            EngineRequest::Encode(volume) => self.engine.from_shared_volume(volume, &mut load_step),
            EngineRequest::Decode { latent, exact } => {
                self.engine.from_latent_with(&latent, exact, &mut load_step)
            }
            EngineRequest::Edit {
                shape,
                ops,
                mode,
                symmetry,
            } => {
                let mut config = self.engine.config().clone();
                config.composite.mode = mode;
                self.engine.set_config(config);
                self.edit(&shape, &ops, symmetry, ctx)
            }
        }
    }
}

impl EngineBackend {
    fn edit(
        &self,
        shape: &ShapeState,
        ops: &[Operation],
        symmetry: Option<MirrorAxis>,
        ctx: &JobContext<ShapeState>,
    ) -> Result<ShapeState> {
        let (state, outcome) =
            self.engine
                .apply_symmetric(shape, ops, None, symmetry, &mut |p| {
                    ctx.check_cancelled()?;
                    ctx.progress(p.step, p.max_steps, p.loss, p.preview);
                    Ok(())
                })?;
        tracing::info!(
            job = ctx.job(),
            steps = outcome.steps,
            stop = ?outcome.stop,
            composite = ?outcome.composite,
            "edit done"
        );
        Ok(state)
    }
}
