//! The open document: the shape's history (every entry a [`DocState`]: TSDF, mesh and, once
//! the engine has encoded it, the latent), where it came from, the frame exports go back to,
//! and whether it has changes that were not saved.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use cns_edit_engine::edit::ShapeState;
use cns_edit_engine::geometry::{CanonicalFrame, TriMesh, Volume, pipeline};

use crate::history::History;

static NEXT_STATE_ID: AtomicU64 = AtomicU64::new(1);

/// One state of the shape.
#[derive(Clone, Debug)]
pub struct DocState {
    /// Unique per state (tells saved from unsaved).
    pub id: u64,
    /// The TSDF on show (canonical frame).
    pub volume: Arc<Volume>,
    /// Its surface (canonical frame), for picking and export.
    pub mesh: Arc<TriMesh>,
    /// The engine's view of the shape (latent included), once encoded; edits need it.
    pub shape: Option<Arc<ShapeState>>,
    /// The surface's bounding box (canonical frame), `None` when it is empty: measured once
    /// here, shown every frame.
    pub bounds: Option<(glam::Vec3, glam::Vec3)>,
}

impl DocState {
    /// A state from a TSDF alone (not encoded yet); the mesh is extracted here.
    pub fn from_volume(volume: Arc<Volume>) -> Self {
        let mesh = Arc::new(pipeline::surface(&volume));
        Self {
            id: NEXT_STATE_ID.fetch_add(1, Ordering::Relaxed),
            volume,
            bounds: mesh.bounds(),
            mesh,
            shape: None,
        }
    }

    /// A state from the engine's shape.
    pub fn from_shape(shape: ShapeState) -> Self {
        Self {
            id: NEXT_STATE_ID.fetch_add(1, Ordering::Relaxed),
            volume: shape.volume.clone(),
            bounds: shape.mesh.bounds(),
            mesh: shape.mesh.clone(),
            shape: Some(Arc::new(shape)),
        }
    }
}

/// The document.
#[derive(Clone, Debug)]
pub struct Document {
    /// Its states, undo/redo.
    pub history: History<DocState>,
    /// The file it was opened from, if any.
    pub source: Option<PathBuf>,
    /// Maps the source file's coordinates to the canonical frame.
    pub frame: CanonicalFrame,
    saved_id: u64,
}

impl Document {
    /// A document holding `state`, named `label` in the history.
    pub fn new(
        label: impl Into<String>,
        state: DocState,
        source: Option<PathBuf>,
        frame: CanonicalFrame,
    ) -> Self {
        let saved_id = state.id;
        Self {
            history: History::new(label, state),
            source,
            frame,
            saved_id,
        }
    }

    /// A document over a whole history (a reopened session), clean at its present entry.
    pub fn from_history(
        history: History<DocState>,
        source: Option<PathBuf>,
        frame: CanonicalFrame,
    ) -> Self {
        let saved_id = history.current().id;
        Self {
            history,
            source,
            frame,
            saved_id,
        }
    }

    /// The present state.
    pub fn current(&self) -> &DocState {
        self.history.current()
    }

    /// Whether the present state differs from the last saved (or opened) one.
    pub fn is_dirty(&self) -> bool {
        self.current().id != self.saved_id
    }

    /// Marks the present state as saved.
    pub fn mark_saved(&mut self) {
        self.saved_id = self.current().id;
    }

    /// Marks the document as holding work no file has (a restored autosave): it is dirty
    /// until saved.
    pub fn mark_unsaved(&mut self) {
        self.saved_id = u64::MAX;
    }

    /// Replaces the present state in place (the engine's encoding of the opened shape), so
    /// it does not count as a change.
    pub fn replace_current(&mut self, label: impl Into<String>, state: DocState) {
        let was_clean = !self.is_dirty();
        let index = self.history.current_index();
        if index == 0 {
            self.history.reset(label, state);
        } else {
            self.history.push(label, state);
        }
        if was_clean {
            self.mark_saved();
        }
    }

    /// The present shape's bounding-box size in the opened file's own units (the canonical
    /// surface's extent through the document's frame); `None` for an empty surface.
    pub fn size_in_input_units(&self) -> Option<glam::Vec3> {
        let (lo, hi) = self.current().bounds?;
        Some((hi - lo) / self.frame.scale)
    }

    /// A file name for exports: the source's stem, or "shape".
    pub fn export_stem(&self) -> String {
        self.source
            .as_deref()
            .and_then(|p| p.file_stem())
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "shape".to_owned())
    }
}
