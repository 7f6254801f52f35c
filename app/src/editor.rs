//! The desktop editor window (eframe): the shape in the wgpu SDF viewport
//! ([`crate::viewport`]), the tools panel ([`crate::tools`]), the history panel, a status bar
//! and toasts. Apply sends the edit to the engine thread ([`crate::engine_link`]); the UI only
//! polls it, so frames keep coming while the model runs. The region operations' viewport
//! gizmos ([`tools::Gizmo`]: the copy arrow's tip, the resize handle, the rotate ring's handle)
//! are grabbed and dragged whatever the tool; they edit the panel's values, not the history.
//!
//! Shortcuts: Ctrl+O open, Ctrl+S save as, Ctrl+Z undo, Ctrl+Shift+Z redo, Delete delete the
//! region, Esc cancel the running job, F frame the shape.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Result, anyhow};
use cns_edit_engine::edit::ShapeLatent;
use cns_edit_engine::edit::composite::{self, CompositeMode};
use cns_edit_engine::geometry::{
    CanonicalFrame, Volume, primitives,
    tsdf::{self, TsdfParams},
};
use eframe::egui;
use glam::{Vec2, Vec3};

use crate::document::{DocState, Document};
use crate::engine_link::{self, EngineLink, JobKind, JobResult, LoadedModel};
use crate::files::{self, LoadPoll, LoadTask};
use crate::notifications::{Level, Notifications};
use crate::picking::{Pick, Picker};
use crate::session;
use crate::tools::{self, Axis, DragPoints, Gizmo, RegionOp, Tool, ToolState};
use crate::viewport::{
    Marker, PreviewMesh, RegionOverlay, SdfRenderer, SdfScene, Viewport, adapter,
};

/// Resolution of the document's exact TSDF (shown, picked, exported; the model sees it
/// resampled to its own), unless `cns-edit --res` says otherwise.
pub const DEFAULT_RESOLUTION: usize = composite::DEFAULT_RESOLUTION;

const CTRL_O: egui::KeyboardShortcut =
    egui::KeyboardShortcut::new(egui::Modifiers::COMMAND, egui::Key::O);
const CTRL_S: egui::KeyboardShortcut =
    egui::KeyboardShortcut::new(egui::Modifiers::COMMAND, egui::Key::S);
const CTRL_Z: egui::KeyboardShortcut =
    egui::KeyboardShortcut::new(egui::Modifiers::COMMAND, egui::Key::Z);
const CTRL_SHIFT_Z: egui::KeyboardShortcut = egui::KeyboardShortcut::new(
    egui::Modifiers::COMMAND.plus(egui::Modifiers::SHIFT),
    egui::Key::Z,
);

const HOVER_COLOR: egui::Color32 = egui::Color32::from_rgb(250, 250, 250);
const HANDLE_COLOR: egui::Color32 = egui::Color32::from_rgb(255, 210, 40);
const TARGET_COLOR: egui::Color32 = egui::Color32::from_rgb(80, 220, 120);
const PIVOT_COLOR: egui::Color32 = egui::Color32::from_rgb(60, 200, 255);
const REGION_COLOR: egui::Color32 = egui::Color32::from_rgb(255, 120, 40);

/// Opens the editor window with the document at `resolution`^3 and blocks until it is closed.
pub fn run(resolution: usize) -> Result<()> {
    composite::check_resolution(resolution, "--res")?;
    let model_dir = engine_link::default_model_dir();
    let model = match LoadedModel::load(&model_dir) {
        Ok(model) => Some(model),
        Err(e) => {
            tracing::warn!("editing unavailable: {e:#}");
            None
        }
    };
    let init = EditorInit::with_resolution(model, resolution)?;
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("cns-edit")
            .with_inner_size([1280.0, 800.0])
            .with_drag_and_drop(true),
        renderer: eframe::Renderer::Wgpu,
        wgpu_options: adapter::wgpu_configuration(),
        ..Default::default()
    };
    eframe::run_native(
        "cns-edit",
        options,
        Box::new(move |cc| Ok(Box::new(EditorApp::new(cc, init)))),
    )
    .map_err(|e| anyhow!("could not open the editor window: {e}"))
}

/// The procedural demo shape of a model category (`primitives::demo_shape`) as an `n`^3 TSDF.
pub fn default_shape_of(category: &str, n: usize) -> Result<Volume> {
    Ok(tsdf::tsdf_from_mesh(
        &primitives::demo_shape(category),
        &TsdfParams::with_resolution(n),
    )?)
}

/// What the editor starts with.
pub struct EditorInit {
    /// The shape shown first: the model category's demo shape.
    pub volume: Volume,
    /// That category (`"bench"` without a model).
    pub category: String,
    /// The trained model, or `None` (the editor is then a viewer; Apply explains why).
    pub model: Option<LoadedModel>,
    /// Why there is no model, for the notice.
    pub model_missing: Option<String>,
}

impl EditorInit {
    /// The default shape at [`DEFAULT_RESOLUTION`].
    pub fn new(model: Option<LoadedModel>) -> Result<Self> {
        Self::with_resolution(model, DEFAULT_RESOLUTION)
    }

    /// The default shape at `n`^3 (the document's resolution).
    pub fn with_resolution(model: Option<LoadedModel>, n: usize) -> Result<Self> {
        let category = model
            .as_ref()
            .map_or_else(|| "bench".to_string(), |m| m.category().to_string());
        let model_missing = model.is_none().then(|| {
            format!(
                "No trained model at {} (set {}): editing is unavailable.",
                engine_link::default_model_dir().display(),
                engine_link::MODEL_DIR_ENV
            )
        });
        Ok(Self {
            volume: default_shape_of(&category, n)?,
            category,
            model,
            model_missing,
        })
    }
}

/// Pointer interaction in progress in the viewport.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Gesture {
    /// Painting with the brush.
    Painting,
    /// Dragging out a box from a surface point.
    Box { start: Vec3, end: Vec3 },
    /// Moving the drag tool's target.
    Dragging,
    /// Moving the handle of the region operation's gizmo, as it was when grabbed
    /// ([`ToolState::drag_gizmo`]): the copy arrow's tip, the resize handle or the rotate
    /// ring's handle.
    Gizmo(Gizmo),
}

/// How close (pixels) a press must be to a gizmo's handle to grab it.
const GIZMO_GRAB_PX: f32 = 12.0;

/// The editor's state.
pub struct EditorApp {
    viewport: Viewport,
    /// Why the viewport cannot draw, if it cannot.
    viewport_error: Option<String>,
    /// A notice about the adapter (CPU fallback), shown in the status bar.
    adapter_notice: Option<String>,
    doc: Document,
    tools: ToolState,
    picker: Option<Picker>,
    /// The document state on the viewport and in the picker.
    shown_state: Option<u64>,
    /// A scene being prepared for the state with this id.
    pending_scene: Option<(u64, std::sync::mpsc::Receiver<PreparedScene>)>,
    /// Frame the camera when the pending scene arrives.
    frame_on_show: bool,
    /// To wake the UI from helper threads.
    egui_ctx: egui::Context,
    shown_region: Option<u64>,
    hover: Option<Pick>,
    gesture: Option<Gesture>,
    notifications: Notifications,
    engine: Option<EngineLink>,
    engine_notice: Option<String>,
    /// The state id the running encode is for.
    encoding_for: Option<u64>,
    load: Option<LoadTask>,
    load_progress: Option<(String, f32)>,
    quit_prompt: bool,
    quit_confirmed: bool,
    ui_ms: f32,
    viewport_rect: Option<egui::Rect>,
    /// The engine preview on the viewport (to tell a new one).
    shown_preview: Option<Arc<cns_edit_engine::geometry::TriMesh>>,
    previews_shown: usize,
    /// What an edit's result is made of (the Result setting beside Apply).
    edit_mode: CompositeMode,
}

impl EditorApp {
    /// An editor showing `init.volume`, rendering through eframe's wgpu state in `cc`; with a
    /// model, the engine thread starts and encodes the shape.
    pub fn new(cc: &eframe::CreationContext<'_>, init: EditorInit) -> Self {
        let (encode_srgb, viewport_error, adapter_notice) = match &cc.wgpu_render_state {
            Some(render_state) => {
                let notice = adapter::adapter_notice(&render_state.adapter.get_info());
                match SdfRenderer::register(render_state) {
                    Ok(()) => (!render_state.target_format.is_srgb(), None, notice),
                    Err(e) => {
                        tracing::error!("viewport renderer: {e:#}");
                        (
                            true,
                            Some(format!("The 3D viewport failed to start: {e:#}")),
                            notice,
                        )
                    }
                }
            }
            None => (
                true,
                Some("The 3D viewport needs the wgpu renderer.".to_owned()),
                None,
            ),
        };
        let mut viewport = Viewport::new(encode_srgb);
        if adapter_notice.is_some() {
            // CPU rasteriser: half resolution per axis while the camera moves.
            viewport.settings.moving_render_scale = 0.5;
        }
        let mut notifications = Notifications::default();
        if let Some(notice) = &adapter_notice {
            notifications.push(Level::Warning, notice.clone());
        }
        let volume = Arc::new(init.volume);
        let state = DocState::from_volume(volume.clone());
        let mask_n = volume.n;
        let default_label = format!("Default {}", init.category);
        let doc = Document::new(default_label.clone(), state, None, CanonicalFrame::IDENTITY);
        let ctx = cc.egui_ctx.clone();
        let default_latent = init
            .model
            .as_ref()
            .map(|m| engine_link::default_latent_path(&m.dir, m.category()));
        let mut engine_notice = init.model_missing;
        let engine = init.model.and_then(|model| {
            match EngineLink::start(model, move || ctx.request_repaint()) {
                Ok(link) => Some(link),
                Err(e) => {
                    engine_notice = Some(format!("The engine did not start: {e:#}"));
                    None
                }
            }
        });
        let mut app = Self {
            viewport,
            viewport_error,
            adapter_notice,
            doc,
            tools: ToolState::new(mask_n),
            picker: None,
            shown_state: None,
            pending_scene: None,
            frame_on_show: false,
            egui_ctx: cc.egui_ctx.clone(),
            shown_region: None,
            hover: None,
            gesture: None,
            notifications,
            engine,
            engine_notice,
            encoding_for: None,
            load: None,
            load_progress: None,
            quit_prompt: false,
            quit_confirmed: false,
            ui_ms: 0.0,
            viewport_rect: None,
            shown_preview: None,
            previews_shown: 0,
            edit_mode: CompositeMode::default(),
        };
        let first = app.doc.current();
        let prepared = prepare_scene(first.volume.clone(), &first.mesh);
        app.frame_on_show = true;
        app.install_scene(first.id, prepared);
        app.load_default_shape(&default_label, default_latent.as_deref());
        app
    }

    /// Puts the default shape (the model category's demo shape) into the latent space, as
    /// history entry `label`: decodes the model's shipped default latent when it has one, else
    /// encodes the procedural shape on screen.
    fn load_default_shape(&mut self, label: &str, latent_path: Option<&std::path::Path>) {
        let latent = latent_path
            .filter(|p| p.is_file())
            .and_then(|p| match ShapeLatent::load(p) {
                Ok(latent) => Some(latent),
                Err(e) => {
                    tracing::warn!("default latent unusable, encoding instead: {e}");
                    None
                }
            });
        let exact = self.doc.current().volume.clone();
        if let (Some(latent), Some(engine)) = (latent, &mut self.engine) {
            match engine.decode_as(label.to_owned(), latent, exact) {
                Ok(_) => {
                    self.encoding_for = Some(self.doc.current().id);
                    return;
                }
                Err(e) => tracing::warn!("decoding the default latent did not start: {e:#}"),
            }
        }
        self.encode_current(label);
    }

    /// The document.
    pub fn document(&self) -> &Document {
        &self.doc
    }

    /// The tool settings (region, drag points, parameters).
    pub fn tools(&self) -> &ToolState {
        &self.tools
    }

    /// The tool settings, mutable (tests set parameters the panel also edits).
    pub fn tools_mut(&mut self) -> &mut ToolState {
        &mut self.tools
    }

    /// The viewport (camera, settings).
    pub fn viewport_mut(&mut self) -> &mut Viewport {
        &mut self.viewport
    }

    /// The notifications on show.
    pub fn notifications(&self) -> &Notifications {
        &self.notifications
    }

    /// Whether a file is loading or the engine is running a job.
    pub fn is_busy(&self) -> bool {
        self.load.is_some() || self.engine.as_ref().is_some_and(EngineLink::is_busy)
    }

    /// Whether edits can run (a model is loaded and the shape is encoded).
    pub fn can_edit(&self) -> bool {
        self.engine.is_some() && self.doc.current().shape.is_some()
    }

    /// The surface point under the pointer, as of the last frame.
    pub fn hover(&self) -> Option<Pick> {
        self.hover
    }

    /// Where the viewport was drawn in the last frame (points).
    pub fn viewport_rect(&self) -> Option<egui::Rect> {
        self.viewport_rect
    }

    /// Screen position (points) of world point `p` in the last frame's viewport, or `None`
    /// before the first frame or behind the camera.
    pub fn screen_position(&self, p: Vec3) -> Option<egui::Pos2> {
        let rect = self.viewport_rect?;
        let aspect = rect.width() / rect.height().max(1.0);
        crate::viewport::overlay::project(self.viewport.camera.clip_from_world(aspect), rect, p)
    }

    /// Milliseconds the last frame's UI code took (the engine runs elsewhere).
    pub fn ui_milliseconds(&self) -> f32 {
        self.ui_ms
    }

    /// The resolution new documents get: the present one's.
    fn document_resolution(&self) -> usize {
        self.doc.current().volume.n
    }

    /// Puts the document's present state on the viewport and into the picker.
    /// Puts the document's present state on the viewport and into the picker. The scene's
    /// brick map and the picking BVH (tens of ms at 64^3) are built on a helper thread; the
    /// viewport shows the previous state until they arrive ([`Self::poll_scene`]).
    fn show_current(&mut self, frame: bool) {
        let state = self.doc.current();
        self.frame_on_show |= frame;
        if self.shown_state == Some(state.id)
            || self
                .pending_scene
                .as_ref()
                .is_some_and(|(id, _)| *id == state.id)
        {
            return;
        }
        let (id, volume, mesh) = (state.id, state.volume.clone(), state.mesh.clone());
        let (tx, rx) = std::sync::mpsc::channel();
        let wake = self.egui_ctx.clone();
        let spawned = std::thread::Builder::new()
            .name("cns-scene-prep".into())
            .spawn(move || {
                // The receiver is gone when a newer state was asked for meanwhile.
                let _ = tx.send(prepare_scene(volume, &mesh));
                wake.request_repaint();
            });
        match spawned {
            Ok(_) => self.pending_scene = Some((id, rx)),
            Err(e) => {
                tracing::warn!("scene preparation thread: {e}; preparing on the UI thread");
                let prepared = prepare_scene(state.volume.clone(), &state.mesh);
                self.install_scene(id, prepared);
            }
        }
    }

    /// Installs a scene prepared by [`Self::show_current`] once it is ready.
    fn poll_scene(&mut self) {
        let Some((id, rx)) = &self.pending_scene else {
            return;
        };
        let id = *id;
        match rx.try_recv() {
            Ok(prepared) => {
                self.pending_scene = None;
                if id == self.doc.current().id {
                    self.install_scene(id, prepared);
                } else {
                    self.show_current(false);
                }
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {}
            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                self.pending_scene = None;
                self.notifications
                    .error("Preparing the shape for display failed.");
            }
        }
    }

    fn install_scene(&mut self, id: u64, (scene, picker): PreparedScene) {
        let frame = std::mem::take(&mut self.frame_on_show);
        self.viewport.set_scene(scene, frame);
        self.picker = Some(picker);
        self.shown_state = Some(id);
        self.hover = None;
    }

    /// Whether the viewport shows the document's present state.
    pub fn is_shown(&self) -> bool {
        self.shown_state == Some(self.doc.current().id)
    }

    fn encode_current(&mut self, label: &str) {
        let Some(engine) = &mut self.engine else {
            return;
        };
        let state = self.doc.current();
        if state.shape.is_some() {
            return;
        }
        match engine.encode(label.to_owned(), state.volume.clone()) {
            Ok(_) => self.encoding_for = Some(state.id),
            Err(e) => self
                .notifications
                .error(format!("Encoding failed to start: {e:#}")),
        }
    }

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
        let n = self.document_resolution();
        match LoadTask::spawn(path.to_path_buf(), n, move || ctx.request_repaint()) {
            Ok(task) => {
                self.load = Some(task);
                self.load_progress = Some(("reading".into(), 0.0));
            }
            Err(e) => self.notifications.error(format!("{e:#}")),
        }
    }

    /// Writes the present mesh to `path` (GLB/glTF/OBJ/STL by extension, in the opened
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

    fn save_as_dialog(&mut self) {
        let name = format!("{}.glb", self.doc.export_stem());
        let Some(path) = files::save_dialog(&name) else {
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
        if let Err(e) = self.save_as(&path, true) {
            self.notifications.error(format!("Save failed: {e:#}"));
        }
    }

    fn reset_tools(&mut self) {
        // The painted region lives on the document's grid, as at startup: the exact
        // proposal cuts along it at that resolution.
        self.tools.mask = tools::RegionMask::new(self.document_resolution());
        self.tools.drag = None;
        self.tools.pivot = None;
        self.gesture = None;
    }

    fn session_dialogs(&mut self, ui: &mut egui::Ui) {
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

    fn open_dialog(&mut self, ctx: &egui::Context) {
        if let Some(path) = files::open_dialog() {
            self.open_path(&path, ctx);
        }
    }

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
        if let Err(e) = engine.edit(label, shape, vec![op], self.edit_mode) {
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

    fn poll_background(&mut self, ctx: &egui::Context) {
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
                    self.doc
                        .replace_current(label, DocState::from_shape(*shape));
                    self.show_current(false);
                    self.notifications
                        .info(format!("Ready to edit ({secs:.1} s)."));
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
    fn update_preview(&mut self) {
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

    fn shortcuts(&mut self, ctx: &egui::Context) {
        let typing = ctx.egui_wants_keyboard_input();
        let (open, save, redo, undo) = ctx.input_mut(|i| {
            (
                i.consume_shortcut(&CTRL_O),
                i.consume_shortcut(&CTRL_S),
                i.consume_shortcut(&CTRL_SHIFT_Z),
                i.consume_shortcut(&CTRL_Z),
            )
        });
        if open {
            self.open_dialog(ctx);
        }
        if save {
            self.save_as_dialog();
        }
        if redo {
            self.redo();
        } else if undo {
            self.undo();
        }
        if typing {
            return;
        }
        let (escape, delete, frame) = ctx.input(|i| {
            (
                i.key_pressed(egui::Key::Escape),
                i.key_pressed(egui::Key::Delete),
                i.key_pressed(egui::Key::F),
            )
        });
        if escape {
            if self.is_busy() {
                self.cancel();
            } else {
                self.gesture = None;
            }
        }
        if delete && !self.is_busy() {
            self.tools.op = RegionOp::Delete;
            self.tools.tool = if self.tools.tool == Tool::Drag {
                Tool::Brush
            } else {
                self.tools.tool
            };
            self.apply();
        }
        if frame {
            self.viewport.request_frame();
        }
    }

    fn dropped_files(&mut self, ctx: &egui::Context) {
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

    fn menu_ui(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                let ctx = ui.ctx().clone();
                if ui
                    .add(egui::Button::new("Open…").shortcut_text(ctx.format_shortcut(&CTRL_O)))
                    .clicked()
                {
                    self.open_dialog(&ctx);
                }
                if ui
                    .add(egui::Button::new("Save As…").shortcut_text(ctx.format_shortcut(&CTRL_S)))
                    .clicked()
                {
                    self.save_as_dialog();
                }
                ui.separator();
                self.session_dialogs(ui);
                ui.separator();
                if ui.button("Quit").clicked() {
                    ctx.send_viewport_cmd(egui::ViewportCommand::Close);
                }
            });
            ui.menu_button("Edit", |ui| {
                let ctx = ui.ctx().clone();
                let undo = egui::Button::new("Undo").shortcut_text(ctx.format_shortcut(&CTRL_Z));
                if ui.add_enabled(self.doc.history.can_undo(), undo).clicked() {
                    self.undo();
                }
                let redo =
                    egui::Button::new("Redo").shortcut_text(ctx.format_shortcut(&CTRL_SHIFT_Z));
                if ui.add_enabled(self.doc.history.can_redo(), redo).clicked() {
                    self.redo();
                }
                ui.separator();
                if ui
                    .add(egui::Button::new("Delete region").shortcut_text("Del"))
                    .clicked()
                {
                    self.tools.op = RegionOp::Delete;
                    self.apply();
                }
                if ui.button("Clear region").clicked() {
                    self.tools.mask.clear();
                }
            });
            ui.menu_button("View", |ui| {
                if ui
                    .add(egui::Button::new("Frame shape").shortcut_text("F"))
                    .clicked()
                {
                    self.viewport.request_frame();
                }
                ui.checkbox(&mut self.viewport.settings.show_grid, "Ground grid");
            });
        });
    }

    fn tools_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Tools");
        ui.horizontal_wrapped(|ui| {
            for tool in Tool::ALL {
                ui.selectable_value(&mut self.tools.tool, tool, tool.label())
                    .on_hover_text(tool.help());
            }
        });
        ui.separator();
        match self.tools.tool {
            Tool::Brush | Tool::Box => {
                ui.add(egui::Slider::new(&mut self.tools.brush_radius, 0.01..=0.4).text("Radius"));
                ui.checkbox(&mut self.tools.erase, "Erase");
            }
            Tool::Drag => match self.tools.drag {
                Some(d) => {
                    ui.label(format!(
                        "Handle ({:.2}, {:.2}, {:.2}) -> target ({:.2}, {:.2}, {:.2})",
                        d.handle.x, d.handle.y, d.handle.z, d.target.x, d.target.y, d.target.z
                    ));
                    if let Some(d) = &mut self.tools.drag {
                        vec3_ui(ui, "Target", &mut d.target);
                    }
                }
                None => {
                    ui.label("Press on the surface to place a handle.");
                }
            },
            Tool::Orbit | Tool::Pivot => {}
        }
        ui.label(format!("Region: {} cells", self.tools.mask.count()));
        if ui.button("Clear region").clicked() {
            self.tools.mask.clear();
        }
        ui.separator();
        ui.heading("Operation");
        if self.tools.tool == Tool::Drag {
            ui.label("Drag: move the handle to the target.");
        } else {
            ui.horizontal_wrapped(|ui| {
                for op in RegionOp::ALL {
                    ui.selectable_value(&mut self.tools.op, op, op.label())
                        .on_hover_text(op.help());
                }
            });
            match self.tools.op {
                RegionOp::Delete => {}
                RegionOp::Copy | RegionOp::CutPaste => {
                    vec3_ui(ui, "Displacement", &mut self.tools.displacement);
                }
                RegionOp::Resize | RegionOp::Rotate => {
                    let mut pivot = self.tools.pivot_or_center().unwrap_or(Vec3::ZERO);
                    let before = pivot;
                    let name = if self.tools.op == RegionOp::Resize {
                        "Anchor"
                    } else {
                        "Pivot"
                    };
                    vec3_ui(ui, name, &mut pivot);
                    if pivot != before {
                        self.tools.pivot = Some(pivot);
                    }
                    ui.horizontal(|ui| {
                        ui.label("Axis");
                        for axis in [Axis::X, Axis::Y, Axis::Z] {
                            ui.selectable_value(&mut self.tools.axis, axis, axis.label());
                        }
                    });
                    // The gizmo edits the same value: its hint tells how.
                    let hint = self.tools.gizmo().map(Gizmo::hint);
                    let slider = if self.tools.op == RegionOp::Resize {
                        egui::Slider::new(&mut self.tools.factor, tools::FACTOR_RANGE)
                            .text("Factor")
                    } else {
                        egui::Slider::new(&mut self.tools.angle_degrees, tools::ANGLE_RANGE)
                            .text("Angle °")
                    };
                    let slider = ui.add(slider);
                    if let Some(hint) = hint {
                        slider.on_hover_text(hint);
                    }
                }
            }
        }
        ui.separator();
        let busy = self.is_busy();
        ui.add_enabled_ui(!busy, |ui| {
            ui.horizontal(|ui| {
                if ui
                    .add(egui::Button::new("Apply").min_size(egui::vec2(120.0, 28.0)))
                    .on_hover_text("Send the edit to the engine")
                    .clicked()
                {
                    self.apply();
                }
                egui::ComboBox::from_id_salt("edit_mode")
                    .selected_text(mode_label(self.edit_mode))
                    .show_ui(ui, |ui| {
                        for mode in CompositeMode::ALL {
                            ui.selectable_value(&mut self.edit_mode, mode, mode_label(mode))
                                .on_hover_text(mode_help(mode));
                        }
                    })
                    .response
                    .on_hover_text("What the result is made of");
            });
        });
        self.job_ui(ui);
    }

    fn job_ui(&mut self, ui: &mut egui::Ui) {
        if let Some((stage, fraction)) = &self.load_progress {
            ui.add(
                egui::ProgressBar::new(*fraction)
                    .text(format!("Reading: {stage}"))
                    .animate(true),
            );
        }
        let Some(job) = self.engine.as_ref().and_then(|e| e.running().cloned()) else {
            return;
        };
        let fraction = if job.max_steps > 0 {
            job.step as f32 / job.max_steps as f32
        } else {
            0.0
        };
        let what = kind_label(&job.kind);
        let loss = match (&job.kind, job.loss) {
            (JobKind::Edit(_), Some(loss)) if job.step > 0 => format!(" · loss {loss:.4}"),
            _ => String::new(),
        };
        let text = match job.kind {
            JobKind::Edit(_) if job.step == 0 && job.loss.is_some() => {
                format!("{what}: the geometric proposal, the model next")
            }
            _ => format!("{what}: step {}/{}{loss}", job.step, job.max_steps),
        };
        ui.add(egui::ProgressBar::new(fraction).text(text).animate(true));
        if let Some(preview) = self.engine.as_ref().and_then(|e| e.preview.as_ref()) {
            ui.label(format!("Preview: {} triangles", preview.triangles.len()));
        }
        let cancel = egui::Button::new(if job.cancelling {
            "Cancelling…"
        } else {
            "Cancel"
        })
        .shortcut_text("Esc");
        if ui.add_enabled(!job.cancelling, cancel).clicked() {
            self.cancel();
        }
    }

    fn history_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("History");
        let busy = self.is_busy();
        ui.horizontal(|ui| {
            let ctx = ui.ctx().clone();
            if ui
                .add_enabled(
                    !busy && self.doc.history.can_undo(),
                    egui::Button::new("Undo"),
                )
                .on_hover_text(ctx.format_shortcut(&CTRL_Z))
                .clicked()
            {
                self.undo();
            }
            if ui
                .add_enabled(
                    !busy && self.doc.history.can_redo(),
                    egui::Button::new("Redo"),
                )
                .on_hover_text(ctx.format_shortcut(&CTRL_SHIFT_Z))
                .clicked()
            {
                self.redo();
            }
        });
        ui.separator();
        let current = self.doc.history.current_index();
        let mut jump = None;
        egui::ScrollArea::vertical().show(ui, |ui| {
            for (index, entry) in self.doc.history.entries().iter().enumerate() {
                let text = format!("{}. {}", index + 1, entry.label);
                if ui
                    .add_enabled(!busy, egui::Button::selectable(index == current, text))
                    .clicked()
                {
                    jump = Some(index);
                }
            }
        });
        if let Some(index) = jump
            && self.doc.history.jump(index)
        {
            self.show_current(false);
        }
    }

    fn status_ui(&self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            ui.label(self.tools.tool.help());
            ui.separator();
            if let Some(gizmo) = self.tools.gizmo() {
                ui.label(gizmo.hint());
                ui.separator();
            }
            let state = self.doc.current();
            let encoded = if state.shape.is_some() {
                "encoded"
            } else if self.engine.is_some() {
                "not encoded"
            } else {
                "view only"
            };
            let dirty = if self.doc.is_dirty() {
                " · unsaved"
            } else {
                ""
            };
            ui.label(format!("{}³ TSDF, {encoded}{dirty}", state.volume.n));

            if let Some(notice) = &self.adapter_notice {
                ui.separator();
                ui.colored_label(ui.visuals().warn_fg_color, notice);
            }
        });
    }

    fn viewport_tools(&mut self, ui: &egui::Ui, response: &egui::Response) {
        let rect = response.rect;
        let size = Vec2::new(rect.width(), rect.height()).max(Vec2::ONE);
        let pointer = response
            .hover_pos()
            .or_else(|| self.gesture.and(ui.input(|i| i.pointer.latest_pos())));
        let ray = pointer.map(|p| {
            let local = p - rect.min;
            self.viewport.camera.ray(Vec2::new(local.x, local.y), size)
        });
        self.hover = match (&self.picker, ray) {
            (Some(picker), Some((origin, dir))) => picker.pick_ray(origin, dir),
            _ => None,
        };
        let tool = self.tools.tool;
        let (pressed, down, released, shift) = ui.input(|i| {
            (
                i.pointer.primary_pressed(),
                i.pointer.primary_down(),
                i.pointer.primary_released(),
                i.modifiers.shift,
            )
        });
        // The gizmo's handle can be grabbed whatever the tool.
        if pressed
            && response.hovered()
            && let (Some(gizmo), Some(at)) = (self.tools.gizmo(), pointer)
            && self
                .screen_position(gizmo.handle())
                .is_some_and(|px| px.distance(at) <= GIZMO_GRAB_PX)
        {
            self.gesture = Some(Gesture::Gizmo(gizmo));
        }
        let on_gizmo = matches!(self.gesture, Some(Gesture::Gizmo(_)));
        self.viewport.primary_navigates = tool == Tool::Orbit && !on_gizmo;
        if pressed && response.hovered() && tool != Tool::Orbit && !on_gizmo {
            self.gesture = match (tool, self.hover) {
                (Tool::Brush, _) => Some(Gesture::Painting),
                (Tool::Box, Some(hit)) => Some(Gesture::Box {
                    start: hit.point,
                    end: hit.point,
                }),
                (Tool::Drag, Some(hit)) => {
                    self.tools.drag = Some(DragPoints {
                        handle: hit.point,
                        target: hit.point,
                    });
                    Some(Gesture::Dragging)
                }
                (Tool::Pivot, Some(hit)) => {
                    self.tools.pivot = Some(hit.point);
                    None
                }
                _ => None,
            };
        }
        match self.gesture {
            Some(Gesture::Painting) if down => {
                if let Some(hit) = self.hover {
                    self.tools
                        .mask
                        .paint(hit.point, self.tools.brush_radius, self.tools.erase);
                }
            }
            Some(Gesture::Box { start, .. }) if down => {
                if let Some(hit) = self.hover {
                    self.gesture = Some(Gesture::Box {
                        start,
                        end: hit.point,
                    });
                }
            }
            Some(Gesture::Gizmo(gizmo)) if down => {
                if let Some((origin, dir)) = ray {
                    let (_, _, forward) = self.viewport.camera.basis();
                    self.tools.drag_gizmo(gizmo, origin, dir, forward, shift);
                }
            }
            Some(Gesture::Dragging) if down => {
                if let (Some(d), Some((origin, dir))) = (&mut self.tools.drag, ray) {
                    let (_, _, forward) = self.viewport.camera.basis();
                    if let Some(target) = tools::drag_target(d.handle, origin, dir, forward, shift)
                    {
                        d.target = target;
                    }
                }
            }
            _ => {}
        }
        if released || !down {
            if let Some(Gesture::Box { start, end }) = self.gesture {
                let (lo, hi) = tools::box_between(start, end, self.tools.brush_radius);
                self.tools.mask.fill_box(lo, hi);
            }
            self.gesture = None;
        }
        self.update_overlays();
    }

    fn update_overlays(&mut self) {
        let revision = self.tools.mask.revision();
        if self.shown_region != Some(revision) {
            self.viewport.region = (!self.tools.mask.is_empty()).then(|| {
                Arc::new(RegionOverlay::new(
                    self.tools.mask.n(),
                    self.tools.mask.texels(),
                ))
            });
            self.shown_region = Some(revision);
        }
        let mut markers = Vec::new();
        let tool = self.tools.tool;
        if let Some(hit) = self.hover
            && tool != Tool::Orbit
        {
            markers.push(Marker::Point {
                at: hit.point,
                color: HOVER_COLOR,
                radius: 3.0,
            });
            if matches!(tool, Tool::Brush | Tool::Box) {
                markers.push(Marker::Ring {
                    at: hit.point,
                    radius: self.tools.brush_radius,
                    color: if self.tools.erase {
                        egui::Color32::LIGHT_RED
                    } else {
                        HOVER_COLOR
                    },
                });
            }
        }
        if let Some(Gesture::Box { start, end }) = self.gesture {
            let (min, max) = tools::box_between(start, end, self.tools.brush_radius);
            markers.push(Marker::Box {
                min,
                max,
                color: REGION_COLOR,
            });
        }
        if tool == Tool::Drag
            && let Some(d) = self.tools.drag
        {
            markers.push(Marker::Arrow {
                from: d.handle,
                to: d.target,
                color: TARGET_COLOR,
            });
            markers.push(Marker::Point {
                at: d.handle,
                color: HANDLE_COLOR,
                radius: 6.0,
            });
            markers.push(Marker::Point {
                at: d.target,
                color: TARGET_COLOR,
                radius: 6.0,
            });
        } else if let Some(gizmo) = self.tools.gizmo() {
            let color = match gizmo {
                Gizmo::Displacement { centre, tip } => {
                    markers.push(Marker::Arrow {
                        from: centre,
                        to: tip,
                        color: REGION_COLOR,
                    });
                    REGION_COLOR
                }
                Gizmo::Resize { anchor, handle, .. } => {
                    markers.push(Marker::Arrow {
                        from: anchor,
                        to: handle,
                        color: PIVOT_COLOR,
                    });
                    markers.push(Marker::Point {
                        at: anchor,
                        color: PIVOT_COLOR,
                        radius: 6.0,
                    });
                    PIVOT_COLOR
                }
                Gizmo::Rotate {
                    pivot,
                    axis,
                    zero,
                    radius,
                    handle,
                } => {
                    markers.push(Marker::Circle {
                        at: pivot,
                        axis,
                        radius,
                        color: PIVOT_COLOR,
                    });
                    markers.push(Marker::Arrow {
                        from: pivot,
                        to: pivot + axis * radius,
                        color: PIVOT_COLOR,
                    });
                    // Angle 0, and the spoke to the handle at the angle.
                    markers.push(Marker::Line {
                        from: pivot,
                        to: pivot + zero * radius,
                        color: PIVOT_COLOR.gamma_multiply(0.5),
                    });
                    markers.push(Marker::Line {
                        from: pivot,
                        to: handle,
                        color: PIVOT_COLOR,
                    });
                    markers.push(Marker::Point {
                        at: pivot,
                        color: PIVOT_COLOR,
                        radius: 6.0,
                    });
                    PIVOT_COLOR
                }
            };
            // The grab handle.
            markers.push(Marker::Point {
                at: gizmo.handle(),
                color,
                radius: GIZMO_GRAB_PX * 0.6,
            });
        }
        self.viewport.markers = markers;
    }

    fn quit_prompt_ui(&mut self, ctx: &egui::Context) {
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
}

/// What the viewport needs of a state: the scene (brick map, bounds) and the picking BVH.
type PreparedScene = (Arc<SdfScene>, Picker);

/// Builds the [`PreparedScene`] of a state.
fn prepare_scene(volume: Arc<Volume>, mesh: &cns_edit_engine::geometry::TriMesh) -> PreparedScene {
    let scene = Arc::new(SdfScene::new(volume, TsdfParams::default().truncation));
    (scene, Picker::new(mesh))
}

/// The Result setting's name of `mode`.
fn mode_label(mode: CompositeMode) -> &'static str {
    match mode {
        CompositeMode::Composite => "Composite",
        CompositeMode::Geometry => "Geometry only",
        CompositeMode::Model => "Model (whole shape)",
    }
}

/// What `mode` does, for its tooltip.
fn mode_help(mode: CompositeMode) -> &'static str {
    match mode {
        CompositeMode::Composite => {
            "The exact geometric edit, with the model's change blended in around it; \
             the rest of the shape stays exactly as it was"
        }
        CompositeMode::Geometry => "The exact geometric edit alone (no model)",
        CompositeMode::Model => {
            "The model's decode of the whole edited shape (the paper's way; it may change \
             parts you did not touch)"
        }
    }
}

fn kind_label(kind: &JobKind) -> String {
    match kind {
        JobKind::Encode(label) => format!("Encoding ({label})"),
        JobKind::Edit(label) => label.clone(),
        JobKind::Decode(path) => format!("Decoding {}", path.display()),
    }
}

/// Three drag values for a vector.
fn vec3_ui(ui: &mut egui::Ui, label: &str, v: &mut Vec3) {
    ui.horizontal(|ui| {
        ui.label(label);
        for (c, name) in [(&mut v.x, "x"), (&mut v.y, "y"), (&mut v.z, "z")] {
            ui.add(
                egui::DragValue::new(c)
                    .speed(0.01)
                    .range(-2.0..=2.0)
                    .prefix(format!("{name} ")),
            );
        }
    });
}

impl eframe::App for EditorApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let started = Instant::now();
        let ctx = ui.ctx().clone();
        self.poll_background(&ctx);
        self.poll_scene();
        self.update_preview();
        self.dropped_files(&ctx);
        self.shortcuts(&ctx);
        egui::Panel::top("menu").show(ui, |ui| self.menu_ui(ui));
        egui::Panel::bottom("status").show(ui, |ui| self.status_ui(ui));
        egui::Panel::left("tools")
            .resizable(false)
            .exact_size(260.0)
            .show(ui, |ui| self.tools_ui(ui));
        egui::Panel::right("history")
            .resizable(false)
            .exact_size(200.0)
            .show(ui, |ui| self.history_ui(ui));
        let mut viewport_rect = None;
        egui::CentralPanel::default()
            .frame(egui::Frame::NONE)
            .show(ui, |ui| match &self.viewport_error {
                Some(error) => {
                    ui.centered_and_justified(|ui| ui.label(error));
                }
                None => {
                    let response = self.viewport.viewport_ui(ui);
                    self.viewport_tools(ui, &response);
                    viewport_rect = Some(response.rect);
                }
            });
        self.viewport_rect = viewport_rect;
        let rect = viewport_rect.unwrap_or_else(|| ctx.content_rect());
        self.notifications.notifications_ui(&ctx, rect);
        self.quit_prompt_ui(&ctx);
        self.ui_ms = started.elapsed().as_secs_f32() * 1e3;
    }
}
