//! The editor's engine work: Apply (the edit of the present tool), Cancel, undo and redo,
//! and polling the engine thread and the file loader for results and previews.

use super::*;

impl EditorApp {
    /// Sends the tools' edit to the engine; explains in a notification when it cannot.
    pub fn apply(&mut self) {
        let (label, op) = match self.tools.operation() {
            Ok(x) => x,
            Err(why) => {
                self.notifications.push(Level::Warning, why);
                return;
            }
        };
        let Some(engine) = &mut self.engine else {
            let why = self
                .engine_notice
                .clone()
                .unwrap_or_else(|| "No engine: editing is unavailable.".into());
            self.notifications.push(Level::Warning, why);
            return;
        };
        let Some(shape) = self.doc.current().shape.clone() else {
            self.notifications.push(
                Level::Warning,
                "The shape is still being encoded; try again when it is done.",
            );
            return;
        };
        if let Err(e) = engine.edit(label, shape, vec![op], self.edit_mode, self.symmetry) {
            self.notifications.error(format!("{e:#}"));
        }
    }

    /// Asks the running job to stop.
    pub fn cancel(&mut self) {
        if let Some(engine) = &mut self.engine {
            engine.cancel();
        }
    }

    /// Steps back in the history.
    pub fn undo(&mut self) {
        if !self.is_busy() && self.doc.history.undo() {
            self.show_current(false);
        }
    }

    /// Steps forward in the history.
    pub fn redo(&mut self) {
        if !self.is_busy() && self.doc.history.redo() {
            self.show_current(false);
        }
    }

    pub(super) fn poll_background(&mut self, ctx: &egui::Context) {
        if let Some(task) = &self.load {
            match task.poll() {
                LoadPoll::Running(stage, fraction) => self.load_progress = Some((stage, fraction)),
                LoadPoll::Finished(result) => {
                    self.load = None;
                    self.load_progress = None;
                    match result {
                        Ok(file) => {
                            let name = file.path.file_name().map_or_else(
                                || "shape".into(),
                                |s| s.to_string_lossy().into_owned(),
                            );
                            let label = format!("Open {name}");
                            let state = DocState::from_volume(Arc::new(file.volume));
                            self.settings.remember(&file.path);
                            self.doc =
                                Document::new(label.clone(), state, Some(file.path), file.frame);
                            self.reset_tools();
                            self.show_current(true);
                            self.notifications.info(format!("Opened {name}"));
                            self.encode_current(&label);
                        }
                        Err(e) => self.notifications.error(format!("Open failed: {e:#}")),
                    }
                }
            }
        }
        let Some(engine) = &mut self.engine else {
            return;
        };
        let Some(result) = engine.poll() else {
            return;
        };
        match result {
            JobResult::Done(JobKind::Encode(label), shape, secs) => {
                if self.encoding_for.take() == Some(self.doc.current().id) {
                    let (fit, unfamiliar) = engine.fit_reference().judge(&shape);
                    let category = engine.category().to_owned();
                    self.doc
                        .replace_current(label, DocState::from_shape(*shape));
                    self.show_current(false);
                    self.notifications
                        .info(format!("Ready to edit ({secs:.1} s)."));
                    tracing::info!(
                        recon_iou = fit.recon_iou,
                        code_distance = fit.code_distance,
                        denoising_error = fit.denoising_error,
                        relative_error = fit.relative_error,
                        unfamiliar = unfamiliar.is_some(),
                        "how well the model knows the shape"
                    );
                    if let Some(why) = &unfamiliar {
                        self.notifications
                            .push(Level::Warning, unfamiliar_message(&category, why));
                    }
                    self.model_fit = Some(FitReport {
                        fit,
                        unfamiliar,
                        category,
                    });
                }
            }
            JobResult::Done(JobKind::Edit(label), shape, secs) => {
                self.doc
                    .history
                    .push(label.clone(), DocState::from_shape(*shape));
                self.tools.drag = None;
                self.show_current(false);
                self.notifications
                    .info(format!("{label} done in {secs:.1} s."));
            }
            JobResult::Done(JobKind::Decode(path), shape, secs) => {
                let name = path
                    .file_name()
                    .map_or_else(|| "latent".into(), |s| s.to_string_lossy().into_owned());
                let frame = shape.latent.frame.unwrap_or(CanonicalFrame::IDENTITY);
                let state = DocState::from_shape(*shape);
                self.settings.remember(&path);
                self.doc = Document::new(format!("Open {name}"), state, Some(path), frame);
                self.reset_tools();
                self.show_current(true);
                self.notifications
                    .info(format!("Opened {name} (decoded in {secs:.1} s)."));
            }
            JobResult::Cancelled(kind) => {
                self.encoding_for = None;
                self.notifications
                    .push(Level::Warning, format!("{} cancelled.", kind_label(&kind)));
            }
            JobResult::Failed(kind, error) => {
                self.encoding_for = None;
                self.notifications
                    .error(format!("{} failed: {error}", kind_label(&kind)));
            }
        }
        ctx.request_repaint();
    }

    /// Shows the engine's newest preview mesh in the viewport's mesh mode while a job runs.
    pub(super) fn update_preview(&mut self) {
        let latest = self.engine.as_ref().and_then(|e| e.preview.clone());
        let same = match (&latest, &self.shown_preview) {
            (Some(a), Some(b)) => Arc::ptr_eq(a, b),
            (None, None) => true,
            _ => false,
        };
        if same {
            return;
        }
        self.viewport.preview = latest
            .as_deref()
            .map(|mesh| Arc::new(PreviewMesh::new(mesh)));
        if latest.is_some() {
            self.previews_shown += 1;
        }
        self.shown_preview = latest;
    }

    /// How many engine preview meshes the viewport has shown so far.
    pub fn previews_shown(&self) -> usize {
        self.previews_shown
    }
}

pub(super) fn kind_label(kind: &JobKind) -> String {
    match kind {
        JobKind::Encode(label) => format!("Encoding ({label})"),
        JobKind::Edit(label) => label.clone(),
        JobKind::Decode(path) => format!("Decoding {}", path.display()),
    }
}

/// How well the model knows the document's shape, measured when it was encoded.
#[derive(Clone, Debug)]
pub(super) struct FitReport {
    /// The measures.
    pub fit: cns_edit_engine::edit::model_fit::ModelFit,
    /// Why the shape lies outside the model's limits, when it does.
    pub unfamiliar: Option<String>,
    /// The category the model knows.
    pub category: String,
}

/// The warning shown when the model does not know the shape: what it means and the way out.
pub(super) fn unfamiliar_message(category: &str, why: &str) -> String {
    format!(
        "The {category} model does not know this shape well: {why}. Edits keep your shape \
         exactly outside the region, but what the model adds around an edit may look like a \
         {category}; the Result setting Geometry only edits without the model."
    )
}
