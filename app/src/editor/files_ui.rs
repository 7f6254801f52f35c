//! The editor's file flows: open (dialog, path or dropped file; meshes, voxels, latents and
//! sessions), save as (mesh, latent or session, never overwriting without asking), the
//! prompt before closing with unsaved changes, and crash recovery (the autosave after every
//! change, the offer to restore one an earlier editor left).

use super::*;
use cns_edit_engine::measure::edit_quality::{SYMMETRIC_IOU, mirror_plane};

impl EditorApp {
    /// Opens a mesh or voxel file (no dialog): read and converted on a background thread,
    /// then encoded by the engine.
    pub fn open_path(&mut self, path: &Path, ctx: &egui::Context) {
        if self.is_busy() {
            self.notifications.push(
                Level::Warning,
                "Busy: cancel the running job before opening a file.",
            );
            return;
        }
        if session::is_session_path(path) {
            match session::load_session(path) {
                Ok(doc) => {
                    self.doc = doc;
                    self.settings.remember(path);
                    self.reset_tools();
                    self.show_current(true);
                    self.notifications
                        .info(format!("Opened the session {}", path.display()));
                }
                Err(e) => self.notifications.error(format!("Open failed: {e:#}")),
            }
            return;
        }
        if files::is_latent_file(path) {
            let Some(engine) = &mut self.engine else {
                self.notifications
                    .push(Level::Warning, "Opening a latent needs the trained model.");
                return;
            };
            let submitted = ShapeLatent::load_shape(path)
                .map_err(anyhow::Error::from)
                .and_then(|(latent, exact)| {
                    engine.decode(path.to_path_buf(), latent, exact.map(Arc::new))
                });
            if let Err(e) = submitted {
                self.notifications.error(format!("Open failed: {e:#}"));
            }
            return;
        }
        let ctx = ctx.clone();
        let params = self.representation.tsdf_params(self.document_resolution());
        match LoadTask::spawn(path.to_path_buf(), params, move || ctx.request_repaint()) {
            Ok(task) => {
                self.load = Some(task);
                self.load_progress = Some(("reading".into(), 0.0));
            }
            Err(e) => self.notifications.error(format!("{e:#}")),
        }
    }

    /// Writes the present mesh to `path` (GLB/glTF/OBJ/STL/PLY/3MF by extension, in the opened
    /// file's frame) without a dialog; an existing file is replaced only with `overwrite`.
    pub fn save_as(&mut self, path: &Path, overwrite: bool) -> Result<()> {
        if session::is_session_path(path) {
            session::save_session(&self.doc, path, overwrite)?;
            self.doc.mark_saved();
            self.notifications
                .info(format!("Saved the session {}", path.display()));
            return Ok(());
        }
        if files::is_latent_file(path) {
            let Some(shape) = &self.doc.current().shape else {
                return Err(anyhow!(
                    "the shape is not encoded yet: there is no latent to save"
                ));
            };
            // The latent carries the document's frame and its exact shape, so it reopens as
            // the user saw it, where it was.
            let latent = ShapeLatent {
                frame: Some(self.doc.frame),
                ..shape.latent.clone()
            };
            latent.save_shape(Some(&shape.volume), path, overwrite)?;
            self.notifications.info(format!("Saved {}", path.display()));
            return Ok(());
        }
        files::save_mesh(&self.doc.current().mesh, &self.doc.frame, path, overwrite)?;
        self.doc.mark_saved();
        self.notifications.info(format!("Saved {}", path.display()));
        Ok(())
    }

    pub(super) fn save_as_dialog(&mut self) {
        let name = format!("{}.glb", self.doc.export_stem());
        let Some(path) = files::save_dialog(&name, self.settings.last_folder.as_deref()) else {
            return;
        };
        if path.exists()
            && !files::confirm(
                "Replace the file?",
                &format!("{} exists. Replace it?", path.display()),
            )
        {
            return;
        }
        match self.save_as(&path, true) {
            Ok(()) => self.settings.remember_folder(&path),
            Err(e) => self.notifications.error(format!("Save failed: {e:#}")),
        }
    }

    pub(super) fn reset_tools(&mut self) {
        // The painted region lives on the document's grid, as at startup: the exact
        // proposal cuts along it at that resolution.
        self.tools.mask = tools::RegionMask::new(self.document_resolution());
        self.tools.drag = None;
        self.tools.pivot = None;
        self.gesture = None;
        self.model_fit = None;
        self.detect_symmetry();
    }

    /// Measures the document's best mirror plane and turns Symmetric mode on when the shape
    /// is symmetric about it (mirror IoU >= [`SYMMETRIC_IOU`]), off otherwise.
    pub(super) fn detect_symmetry(&mut self) {
        let (axis, iou) = mirror_plane(&self.doc.current().volume);
        self.mirror_plane = Some((axis, iou));
        self.symmetry = (iou >= SYMMETRIC_IOU).then_some(axis);
    }

    pub(super) fn session_dialogs(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        if ui.button("Open Session…").clicked()
            && let Some(dir) = rfd::FileDialog::new()
                .set_title("Open a session folder (.cnssession)")
                .pick_folder()
        {
            self.open_path(&dir, &ctx);
        }
        if ui.button("Save Session…").clicked()
            && let Some(dir) = rfd::FileDialog::new()
                .set_title("Save the session (latents and history)")
                .set_file_name(format!(
                    "{}.{}",
                    self.doc.export_stem(),
                    session::SESSION_EXTENSION
                ))
                .save_file()
        {
            let dir = if session::is_session_path(&dir) {
                dir
            } else {
                dir.with_extension(session::SESSION_EXTENSION)
            };
            let replace = dir.exists()
                && files::confirm(
                    "Replace the session?",
                    &format!("{} exists. Replace it?", dir.display()),
                );
            if dir.exists() && !replace {
                return;
            }
            if let Err(e) = self.save_as(&dir, replace) {
                self.notifications.error(format!("Save failed: {e:#}"));
            }
        }
    }

    pub(super) fn open_dialog(&mut self, ctx: &egui::Context) {
        if let Some(path) = files::open_dialog(self.settings.last_folder.as_deref()) {
            self.open_path(&path, ctx);
        }
    }

    /// File > Open Recent: the recent files, newest first (a file that has gone is shown
    /// greyed, with why), and Clear.
    pub(super) fn recent_menu(&mut self, ui: &mut egui::Ui) {
        ui.menu_button("Open Recent", |ui| {
            if self.settings.recent.is_empty() {
                ui.weak("No recent files");
                return;
            }
            let mut chosen = None;
            for path in &self.settings.recent {
                let name = path.file_name().map_or_else(
                    || path.display().to_string(),
                    |n| n.to_string_lossy().into_owned(),
                );
                let exists = path.exists();
                let item = ui
                    .add_enabled(exists, egui::Button::new(name))
                    .on_hover_text(path.display().to_string())
                    .on_disabled_hover_text(format!("{} is no longer there", path.display()));
                if item.clicked() {
                    chosen = Some(path.clone());
                }
            }
            ui.separator();
            if ui.button("Clear recent files").clicked() {
                self.settings.recent.clear();
            }
            if let Some(path) = chosen {
                let ctx = ui.ctx().clone();
                self.open_path(&path, &ctx);
            }
        });
    }

    pub(super) fn dropped_files(&mut self, ctx: &egui::Context) {
        let dropped: Vec<PathBuf> = ctx.input(|i| {
            i.raw
                .dropped_files
                .iter()
                .map(|f| f.path().to_path_buf())
                .filter(|p| !p.as_os_str().is_empty())
                .collect()
        });
        if let Some(path) = dropped.into_iter().next() {
            if files::is_shape_file(&path) || files::is_latent_file(&path) {
                self.open_path(&path, ctx);
            } else {
                self.notifications
                    .error(format!("{}: not a mesh or voxel file", path.display()));
            }
        }
    }

    pub(super) fn quit_prompt_ui(&mut self, ctx: &egui::Context) {
        if ctx.input(|i| i.viewport().close_requested())
            && !self.quit_confirmed
            && self.doc.is_dirty()
        {
            ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
            self.quit_prompt = true;
        }
        if !self.quit_prompt {
            return;
        }
        egui::Window::new("Unsaved changes")
            .collapsible(false)
            .resizable(false)
            .anchor(egui::Align2::CENTER_CENTER, egui::Vec2::ZERO)
            .show(ctx, |ui| {
                ui.label("The shape has changes that were not saved.");
                ui.horizontal(|ui| {
                    if ui.button("Save As…").clicked() {
                        self.quit_prompt = false;
                        self.save_as_dialog();
                    }
                    if ui.button("Quit without saving").clicked() {
                        self.quit_prompt = false;
                        self.quit_confirmed = true;
                        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
                    }
                    if ui.button("Keep editing").clicked() {
                        self.quit_prompt = false;
                    }
                });
            });
    }

    /// The autosave an earlier editor left, while it is offered.
    pub fn recovery(&self) -> Option<&Recoverable> {
        self.recovery.as_ref()
    }

    /// Restores the offered autosave as the document (unsaved: it is in no file of the
    /// user's), then removes it (this editor's autosave keeps it from now on).
    pub fn restore_recovery(&mut self) {
        let Some(found) = self.recovery.take() else {
            return;
        };
        match session::load_session(&found.folder) {
            Ok(mut doc) => {
                doc.mark_unsaved();
                self.doc = doc;
                self.encoding_for = None;
                self.reset_tools();
                self.show_current(true);
                self.notifications.info(format!(
                    "Restored the unsaved work ({} history entries).",
                    self.doc.history.entries().len()
                ));
                if let Err(e) = autosave::discard(&found.folder) {
                    tracing::warn!("{e:#}");
                }
            }
            Err(e) => self
                .notifications
                .error(format!("The autosave could not be restored: {e:#}")),
        }
    }

    /// Declines the offered autosave and removes it.
    pub fn discard_recovery(&mut self) {
        if let Some(found) = self.recovery.take()
            && let Err(e) = autosave::discard(&found.folder)
        {
            self.notifications.error(format!("{e:#}"));
        }
    }

    /// Whether the autosave has written everything queued (tests wait on it).
    pub fn autosave_idle(&self) -> bool {
        self.autosave.as_ref().is_none_or(Autosaver::is_idle)
    }

    /// Hands the document to the autosave (it writes only when the history changed).
    pub(super) fn autosave(&mut self) {
        let Some(saver) = &mut self.autosave else {
            return;
        };
        saver.note(&self.doc);
        if let Some(e) = saver.take_error() {
            self.notifications.error(e);
        }
    }

    pub(super) fn recovery_ui(&mut self, ctx: &egui::Context) {
        let Some(found) = &self.recovery else {
            return;
        };
        let age = found.modified.elapsed().map_or_else(
            |_| "just now".into(),
            |d| format!("{} min ago", d.as_secs() / 60),
        );
        let last = found.labels.last().cloned().unwrap_or_default();
        let mut choice = None;
        egui::Window::new("Restore unsaved work?")
            .collapsible(false)
            .resizable(false)
            .anchor(egui::Align2::CENTER_CENTER, egui::Vec2::ZERO)
            .show(ctx, |ui| {
                ui.label(
                    "cns-edit did not close cleanly last time. Its unsaved work was kept \
                     automatically.",
                );
                ui.label(format!(
                    "{} history entries, the last \"{last}\" (saved {age}).",
                    found.labels.len()
                ));
                ui.horizontal(|ui| {
                    if ui.button("Restore").clicked() {
                        choice = Some(true);
                    }
                    if ui.button("Discard").clicked() {
                        choice = Some(false);
                    }
                });
            });
        match choice {
            Some(true) => self.restore_recovery(),
            Some(false) => self.discard_recovery(),
            None => {}
        }
    }
}
