//! The desktop editor window (eframe): the default shape in the wgpu SDF viewport
//! ([`crate::viewport`]) and a status bar. The editing tools come next.

use std::sync::Arc;

use anyhow::{Result, anyhow};
use cns_edit_engine::geometry::{
    Volume, primitives,
    tsdf::{self, TsdfParams},
};
use eframe::egui;

use crate::viewport::{SdfRenderer, SdfScene, Viewport, adapter};

/// Resolution of the default shape's TSDF.
pub const DEFAULT_RESOLUTION: usize = 64;

/// Opens the editor window and blocks until it is closed.
pub fn run() -> Result<()> {
    let volume = default_shape_volume()?;
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("cns-edit")
            .with_inner_size([1280.0, 800.0]),
        renderer: eframe::Renderer::Wgpu,
        wgpu_options: adapter::wgpu_configuration(),
        ..Default::default()
    };
    eframe::run_native(
        "cns-edit",
        options,
        Box::new(move |cc| Ok(Box::new(EditorApp::new(cc, volume)))),
    )
    .map_err(|e| anyhow!("could not open the editor window: {e}"))
}

/// The default shape: the procedural demo bench as a 64^3 TSDF.
pub fn default_shape_volume() -> Result<Volume> {
    Ok(tsdf::tsdf_from_mesh(
        &primitives::demo_bench(),
        &TsdfParams::with_resolution(DEFAULT_RESOLUTION),
    )?)
}

/// The editor's state.
pub struct EditorApp {
    viewport: Viewport,
    /// Why the viewport cannot draw, if it cannot.
    viewport_error: Option<String>,
    /// A notice about the adapter (CPU fallback), shown in the status bar.
    adapter_notice: Option<String>,
}

impl EditorApp {
    /// An editor showing `volume`, rendering through eframe's wgpu state in `cc`.
    pub fn new(cc: &eframe::CreationContext<'_>, volume: Volume) -> Self {
        let truncation = TsdfParams::default().truncation;
        let scene = Arc::new(SdfScene::new(Arc::new(volume), truncation));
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
        viewport.set_scene(scene, true);
        Self {
            viewport,
            viewport_error,
            adapter_notice,
        }
    }

    fn status_ui(&self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            if let Some(scene) = self.viewport.scene() {
                let n = scene.volume.n;
                ui.label(format!("Default shape: {n}³ TSDF."));
            }
            ui.label("Drag: orbit · Shift+drag / right drag: pan · Wheel: zoom · F: frame");
            if let Some(notice) = &self.adapter_notice {
                ui.separator();
                ui.colored_label(ui.visuals().warn_fg_color, notice);
            }
        });
    }
}

impl eframe::App for EditorApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        egui::Panel::bottom("status").show(ui, |ui| self.status_ui(ui));
        egui::CentralPanel::default()
            .frame(egui::Frame::NONE)
            .show(ui, |ui| match &self.viewport_error {
                Some(error) => {
                    ui.centered_and_justified(|ui| ui.label(error));
                }
                None => {
                    self.viewport.viewport_ui(ui);
                }
            });
    }
}
