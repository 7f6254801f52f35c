//! The desktop editor window (eframe): the shape in the wgpu SDF viewport
//! ([`crate::viewport`]), the tools panel ([`crate::tools`]), the history panel, a status bar
//! and toasts. Apply sends the edit to the engine thread ([`crate::engine_link`]); the UI only
//! polls it, so frames keep coming while the model runs. The region operations' viewport
//! gizmos ([`tools::Gizmo`]: the copy arrow's tip, the resize handle, the rotate ring's handle)
//! are grabbed and dragged whatever the tool; they edit the panel's values, not the history.
//!
//! This module holds the app's state, its start-up and the frame loop; the rest is split by
//! job: [`commands`] (every menu command and shortcut, one list), [`panels`] (the menu bar,
//! tools, history, job and status panels), [`gestures`] (pointer work in the viewport),
//! [`overlays`] (the markers drawn for the tool state, a pure function), [`jobs`] (Apply,
//! undo, cancel and the engine's results), [`files_ui`] (open, save, sessions, drops and the
//! unsaved-changes prompt).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Result, anyhow};
use cns_edit_engine::data::representation::RepresentationConfig;
use cns_edit_engine::edit::ShapeLatent;
use cns_edit_engine::edit::composite::{self, CompositeMode};
use cns_edit_engine::geometry::{
    CanonicalFrame, Volume, primitives,
    tsdf::{self, TsdfParams},
};
use eframe::egui;
use glam::{Vec2, Vec3};

use crate::autosave::{self, Autosaver, Recoverable};
use crate::document::{DocState, Document};
use crate::engine_link::{self, EngineLink, JobKind, JobResult, LoadedModel};
use crate::files::{self, LoadPoll, LoadTask};
use crate::notifications::{Level, Notifications};
use crate::picking::{Pick, Picker};
use crate::session;
use crate::settings::Settings;
use crate::tools::{self, Axis, DragPoints, Gizmo, RegionOp, Tool, ToolState};
use crate::viewport::{
    Marker, PreviewMesh, RegionOverlay, SdfRenderer, SdfScene, Viewport, adapter,
};
use cns_edit_engine::ops::symmetry::MirrorAxis;

mod commands;
mod files_ui;
mod gestures;
mod jobs;
mod overlays;
mod palette;
mod panels;
mod part_select;
mod screenshot;

pub use commands::Command;
use gestures::{GIZMO_GRAB_PX, Gesture};
pub use palette::{Palette, matches as palette_matches};

/// Resolution of the document's exact TSDF (shown, picked, exported; the model sees it
/// resampled to its own), unless `cns-edit --res` says otherwise.
pub const DEFAULT_RESOLUTION: usize = composite::DEFAULT_RESOLUTION;

/// Opens the editor window with the document at `resolution`^3, on the demo shape or on `open`
/// (a shape, latent or session; checked to exist before the window opens), and blocks until it
/// is closed.
pub fn run(resolution: usize, open: Option<PathBuf>) -> Result<()> {
    composite::check_resolution(resolution, "--res")?;
    if let Some(path) = &open
        && !path.exists()
    {
        anyhow::bail!("{}: no such file or folder", path.display());
    }
    let model_dir = engine_link::default_model_dir();
    let model = match LoadedModel::load(&model_dir) {
        Ok(model) => Some(model),
        Err(e) => {
            tracing::warn!("editing unavailable: {e:#}");
            None
        }
    };
    let mut init = EditorInit::with_resolution(model, resolution)?;
    init.recovery_dir = autosave::default_root();
    init.open = open;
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

/// The procedural demo shape of a model category (`primitives::demo_shape`) as a TSDF with
/// `params` (the model's representation at the document's resolution).
pub fn default_shape_of(category: &str, params: &TsdfParams) -> Result<Volume> {
    Ok(tsdf::tsdf_from_mesh(
        &primitives::demo_shape(category),
        params,
    )?)
}

/// What the editor starts with.
pub struct EditorInit {
    /// The shape shown first: the model category's demo shape.
    pub volume: Volume,
    /// That category (`"bench"` without a model).
    pub category: String,
    /// How shapes become TSDFs: the model's representation (the default one without a
    /// model), at the document's resolution.
    pub representation: RepresentationConfig,
    /// The trained model, or `None` (the editor is then a viewer; Apply explains why).
    pub model: Option<LoadedModel>,
    /// Why there is no model, for the notice.
    pub model_missing: Option<String>,
    /// Where unsaved work is autosaved and looked for after a crash ([`autosave`]); `None`
    /// turns crash recovery off (the tests' default).
    pub recovery_dir: Option<PathBuf>,
    /// A file to open at start-up in place of the demo shape (`cns-edit FILE`).
    pub open: Option<PathBuf>,
    /// The settings to start with; `None` reads those eframe stored (the tests pass their own).
    pub settings: Option<Settings>,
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
        let representation = model
            .as_ref()
            .map_or_else(RepresentationConfig::default, |m| {
                m.representation().clone()
            });
        let model_missing = model.is_none().then(|| {
            format!(
                "No trained model at {} (set {}): editing is unavailable.",
                engine_link::default_model_dir().display(),
                engine_link::MODEL_DIR_ENV
            )
        });
        Ok(Self {
            volume: default_shape_of(&category, &representation.tsdf_params(n))?,
            category,
            representation,
            model,
            model_missing,
            recovery_dir: None,
            open: None,
            settings: None,
        })
    }
}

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
    /// How opened files become TSDFs (the model's representation).
    representation: RepresentationConfig,
    /// The autosave of unsaved work, when crash recovery is on.
    autosave: Option<Autosaver>,
    /// An autosave of an editor that did not close cleanly, offered back until answered.
    recovery: Option<Recoverable>,
    /// The command palette, while open.
    palette: Option<palette::Palette>,
    /// Whether the Keyboard shortcuts window is open.
    shortcuts_window: bool,
    /// A screenshot being taken.
    screenshot: Option<screenshot::PendingScreenshot>,
    /// Symmetric mode: the mirror plane edits are mirrored across, when on.
    symmetry: Option<MirrorAxis>,
    /// The document's best mirror plane and its mirror IoU, measured when it was opened.
    mirror_plane: Option<(MirrorAxis, f64)>,
    /// How well the model knows the document's shape (measured when it was encoded).
    model_fit: Option<jobs::FitReport>,
    /// The parts of the document state with this id, once the Select-part tool needed them.
    parts: Option<(u64, Arc<cns_edit_engine::geometry::parts::Parts>)>,
    /// The recent files and the last folder (the other persisted settings live in the
    /// tools, the Result setting and the viewport; [`EditorApp::settings`] gathers them).
    settings: Settings,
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
        let (autosave, recovery) = match &init.recovery_dir {
            Some(root) => match Autosaver::start(root) {
                Ok(saver) => {
                    let recovery = autosave::find_recoverable(root, Some(saver.folder()));
                    (Some(saver), recovery)
                }
                Err(e) => {
                    notifications.push(Level::Warning, format!("Crash recovery is off: {e:#}"));
                    (None, None)
                }
            },
            None => (None, None),
        };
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
            representation: init.representation.clone(),
            autosave,
            recovery,
            palette: None,
            shortcuts_window: false,
            settings: Settings::default(),
            screenshot: None,
            symmetry: None,
            mirror_plane: None,
            parts: None,
            model_fit: None,
        };
        let settings = init
            .settings
            .clone()
            .unwrap_or_else(|| Settings::load(cc.storage));
        app.apply_settings(settings);
        app.detect_symmetry();
        let first = app.doc.current();
        let prepared = prepare_scene(first.volume.clone(), &first.mesh);
        app.frame_on_show = true;
        app.install_scene(first.id, prepared);
        match &init.open {
            Some(path) => app.open_path(path, &cc.egui_ctx),
            None => app.load_default_shape(&default_label, default_latent.as_deref()),
        }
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

    /// The settings as they are now (what [`eframe::App::save`] stores).
    pub fn settings(&self) -> Settings {
        Settings {
            tool: self.tools.tool,
            brush_radius: self.tools.brush_radius,
            edit_mode: self.edit_mode,
            show_grid: self.viewport.settings.show_grid,
            ..self.settings.clone()
        }
    }

    /// Takes over `settings` (tool, brush, Result setting, grid, recent files, last folder).
    pub fn apply_settings(&mut self, settings: Settings) {
        let settings = settings.sanitized();
        self.tools.tool = settings.tool;
        self.tools.brush_radius = settings.brush_radius;
        self.edit_mode = settings.edit_mode;
        self.viewport.settings.show_grid = settings.show_grid;
        self.settings = settings;
    }

    /// Symmetric mode's mirror plane, when it is on.
    pub fn symmetry(&self) -> Option<MirrorAxis> {
        self.symmetry
    }

    /// Turns Symmetric mode on (about `axis`) or off.
    pub fn set_symmetry(&mut self, axis: Option<MirrorAxis>) {
        self.symmetry = axis;
        self.update_overlays();
    }

    /// The document's best mirror plane and its mirror IoU (measured when it was opened).
    pub fn mirror_plane(&self) -> Option<(MirrorAxis, f64)> {
        self.mirror_plane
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

    /// The model's reconstruction IoU of the document's shape and, when it falls outside the
    /// model's limits, why (measured when the shape was encoded).
    pub fn model_fit(&self) -> Option<(f64, Option<&str>)> {
        self.model_fit
            .as_ref()
            .map(|r| (r.fit.recon_iou, r.unfamiliar.as_deref()))
    }

    /// What an edit's result is made of (the Result setting beside Apply).
    pub fn edit_mode(&self) -> CompositeMode {
        self.edit_mode
    }

    /// Sets the Result setting.
    pub fn set_edit_mode(&mut self, mode: CompositeMode) {
        self.edit_mode = mode;
    }

    /// The markers the viewport draws over the shape this frame (hover point, handles,
    /// gizmos, boxes).
    pub fn markers(&self) -> &[Marker] {
        &self.viewport.markers
    }

    /// Where the viewport's camera is, world units.
    pub fn camera_eye(&self) -> Vec3 {
        self.viewport.camera.eye()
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
}

/// What the viewport needs of a state: the scene (brick map, bounds) and the picking BVH.
type PreparedScene = (Arc<SdfScene>, Picker);

/// Builds the [`PreparedScene`] of a state.
fn prepare_scene(volume: Arc<Volume>, mesh: &cns_edit_engine::geometry::TriMesh) -> PreparedScene {
    let scene = Arc::new(SdfScene::new(volume, TsdfParams::default().truncation));
    (scene, Picker::new(mesh))
}

/// The Result setting's name of `mode`.
impl eframe::App for EditorApp {
    /// The settings that survive a restart (eframe calls this now and then and on exit).
    fn save(&mut self, storage: &mut dyn eframe::Storage) {
        self.settings().store(storage);
    }

    /// A clean exit: the autosave goes (the quit prompt has asked about unsaved work).
    fn on_exit(&mut self) {
        if let Some(saver) = self.autosave.take() {
            saver.finish();
        }
    }

    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let started = Instant::now();
        let ctx = ui.ctx().clone();
        self.poll_background(&ctx);
        self.poll_scene();
        self.poll_screenshot();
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
        self.recovery_ui(&ctx);
        self.palette_ui(&ctx);
        self.shortcuts_window_ui(&ctx);
        self.quit_prompt_ui(&ctx);
        self.autosave();
        self.ui_ms = started.elapsed().as_secs_f32() * 1e3;
    }
}
