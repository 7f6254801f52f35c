//! The desktop editor window (eframe). For now a viewer of the default shape with an orbit
//! camera, drawn with egui's painter; the wgpu SDF viewport and the editing tools come next.

use anyhow::{Result, anyhow};
use cns_edit_engine::geometry::{
    TriMesh, pipeline, primitives, tsdf::{self, TsdfParams},
};
use eframe::egui;
use glam::{Mat3, Vec3};

/// Opens the editor window and blocks until it is closed.
pub fn run() -> Result<()> {
    let mesh = default_shape_mesh()?;
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("cns-edit")
            .with_inner_size([1280.0, 800.0]),
        ..Default::default()
    };
    eframe::run_native(
        "cns-edit",
        options,
        Box::new(move |_cc| Ok(Box::new(EditorApp::new(mesh)))),
    )
    .map_err(|e| anyhow!("could not open the editor window: {e}"))
}

/// The default shape's surface: the procedural demo bench through the TSDF pipeline.
pub fn default_shape_mesh() -> Result<TriMesh> {
    let volume = tsdf::tsdf_from_mesh(&primitives::demo_bench(), &TsdfParams::with_resolution(64))?;
    let mut mesh = pipeline::surface(&volume);
    mesh.compute_normals();
    Ok(mesh)
}

/// The editor's state.
pub struct EditorApp {
    mesh: TriMesh,
    yaw: f32,
    pitch: f32,
    zoom: f32,
}

impl EditorApp {
    /// An editor showing `mesh`.
    pub fn new(mesh: TriMesh) -> Self {
        Self {
            mesh,
            yaw: 0.6,
            pitch: 0.35,
            zoom: 1.0,
        }
    }

    fn viewport_ui(&mut self, ui: &mut egui::Ui) {
        let (rect, response) = ui.allocate_exact_size(ui.available_size(), egui::Sense::drag());
        if response.dragged() {
            let d = response.drag_delta();
            self.yaw += d.x * 0.01;
            self.pitch = (self.pitch + d.y * 0.01).clamp(-1.5, 1.5);
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            self.zoom = (self.zoom * (1.0 + scroll * 0.002)).clamp(0.2, 5.0);
        }
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, egui::Color32::from_gray(40));
        let rot = Mat3::from_rotation_x(self.pitch) * Mat3::from_rotation_y(self.yaw);
        let scale = 0.5 * rect.width().min(rect.height()) * self.zoom;
        let light = Vec3::new(0.4, 0.7, 0.6).normalize();
        let view: Vec<Vec3> = self.mesh.positions.iter().map(|&p| rot * p).collect();
        let mut order: Vec<(f32, usize)> = self
            .mesh
            .triangles
            .iter()
            .enumerate()
            .map(|(t, tri)| {
                let z = tri.iter().map(|&i| view[i as usize].z).sum::<f32>();
                (z, t)
            })
            .collect();
        // Painter's algorithm: farthest (most negative z towards the viewer at +z) first.
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut out = egui::Mesh::default();
        for (_, t) in order {
            let tri = self.mesh.triangles[t];
            let [a, b, c] = tri.map(|i| view[i as usize]);
            let n = (b - a).cross(c - a);
            if n.z <= 0.0 {
                continue;
            }
            let shade = 0.25 + 0.75 * n.normalize().dot(light).max(0.0);
            let color = egui::Color32::from_rgb(
                (200.0 * shade) as u8,
                (170.0 * shade) as u8,
                (130.0 * shade) as u8,
            );
            let base = out.vertices.len() as u32;
            for p in [a, b, c] {
                out.colored_vertex(
                    egui::pos2(rect.center().x + p.x * scale, rect.center().y - p.y * scale),
                    color,
                );
            }
            out.add_triangle(base, base + 1, base + 2);
        }
        painter.add(egui::Shape::mesh(out));
    }
}

impl eframe::App for EditorApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        egui::Panel::bottom("status").show_inside(ui, |ui| {
            ui.label(format!(
                "Default shape: {} triangles. Drag to orbit, scroll to zoom. Editing tools are on the way.",
                self.mesh.triangles.len()
            ));
        });
        egui::CentralPanel::default().show_inside(ui, |ui| self.viewport_ui(ui));
    }
}
