//! The viewport as an egui widget: navigation input, the wgpu paint callback and the axis
//! gizmo painted over it.
//!
//! Navigation (Blender-like): left or middle drag orbits, shift + drag or right drag pans,
//! the wheel zooms towards the cursor (ctrl + wheel and pinch too), `F` frames the shape.

use std::sync::Arc;

use eframe::egui;
use eframe::egui_wgpu;
use glam::{Vec2, Vec3};

use super::camera::OrbitCamera;
use super::overlay::{self, Marker, RegionOverlay};
use super::preview::PreviewMesh;
use super::renderer::ViewportCallback;
use super::scene::SdfScene;
use super::uniforms::{ViewSettings, ViewUniforms};

/// Zoom per point of wheel scroll (distance factor `exp(-scroll * rate)`).
const ZOOM_PER_SCROLL_POINT: f32 = 0.0025;

/// The 3D viewport: camera, scene and display settings.
pub struct Viewport {
    /// The camera; free to change from outside (tools, tests).
    pub camera: OrbitCamera,
    /// Display settings.
    pub settings: ViewSettings,
    /// The painted region tinted on the surface, if any.
    pub region: Option<Arc<RegionOverlay>>,
    /// A mesh drawn instead of the raymarched TSDF (the engine's preview while an edit runs).
    pub preview: Option<Arc<PreviewMesh>>,
    /// Tool markers painted over the image.
    pub markers: Vec<Marker>,
    /// Whether a primary-button drag navigates (orbit, Shift: pan); tools that use the
    /// primary button turn it off, the right and middle buttons still navigate.
    pub primary_navigates: bool,
    scene: Option<Arc<SdfScene>>,
    encode_srgb: bool,
    frame_on_next_draw: bool,
    /// The camera of the last frame drawn, to tell a moving camera from a still one.
    last_camera: Option<OrbitCamera>,
}

impl Viewport {
    /// An empty viewport. `encode_srgb`: the render target is not an sRGB format (egui's
    /// usual `Rgba8Unorm`/`Bgra8Unorm`), see [`super::renderer::SdfRenderer::encodes_srgb`].
    pub fn new(encode_srgb: bool) -> Self {
        Self {
            camera: OrbitCamera::default(),
            settings: ViewSettings::default(),
            region: None,
            preview: None,
            markers: Vec::new(),
            primary_navigates: true,
            scene: None,
            encode_srgb,
            frame_on_next_draw: false,
            last_camera: None,
        }
    }

    /// Shows `scene`; `frame` re-aims the camera at it on the next draw.
    pub fn set_scene(&mut self, scene: Arc<SdfScene>, frame: bool) {
        self.scene = Some(scene);
        self.frame_on_next_draw |= frame;
    }

    /// Re-aims the camera at the shape on the next draw (the F key, the View menu).
    pub fn request_frame(&mut self) {
        self.frame_on_next_draw = true;
    }

    /// The scene on show.
    pub fn scene(&self) -> Option<&Arc<SdfScene>> {
        self.scene.as_ref()
    }

    /// Aims the camera at the shape's bounds (or the unit box without a shape).
    pub fn frame_shape(&mut self, aspect: f32) {
        let (min, max) = self
            .scene
            .as_ref()
            .and_then(|s| s.bounds)
            .unwrap_or((Vec3::NEG_ONE, Vec3::ONE));
        self.camera.frame(min, max, aspect);
    }

    /// The uniforms for a viewport of `width_px` x `height_px` pixels.
    pub fn uniforms(&self, width_px: f32, height_px: f32) -> ViewUniforms {
        ViewUniforms::new(
            &self.camera,
            width_px,
            height_px,
            self.scene.as_deref(),
            &self.settings,
            self.encode_srgb,
        )
        .with_region_mask(self.region.as_ref().map_or(0, |r| r.n))
    }

    /// Fills the available space with the viewport, handles navigation and draws.
    pub fn viewport_ui(&mut self, ui: &mut egui::Ui) -> egui::Response {
        let (rect, response) =
            ui.allocate_exact_size(ui.available_size(), egui::Sense::click_and_drag());
        let size = Vec2::new(rect.width(), rect.height()).max(Vec2::ONE);
        if self.frame_on_next_draw {
            self.frame_shape(size.x / size.y);
            self.frame_on_next_draw = false;
        }
        self.navigate(ui, &response, rect, size);

        let moving = self.last_camera != Some(self.camera);
        self.last_camera = Some(self.camera);
        let native = size * ui.ctx().pixels_per_point();
        let scale = self.settings.moving_render_scale.clamp(0.05, 1.0);
        let render_size = (moving && scale < 1.0).then(|| {
            let scaled = (native * scale).ceil().max(Vec2::ONE);
            [scaled.x as u32, scaled.y as u32]
        });
        if render_size.is_some() {
            // Once the camera stops, draw again at full resolution.
            ui.ctx().request_repaint();
        }
        let uniforms = match render_size {
            Some([w, h]) => self.uniforms(w as f32, h as f32),
            None => self.uniforms(native.x, native.y),
        };
        ui.painter().add(egui_wgpu::Callback::new_paint_callback(
            rect,
            ViewportCallback {
                uniforms,
                scene: self.scene.clone(),
                render_size,
                region: self.region.clone(),
                preview: self.preview.clone(),
                native_size: [native.x.max(1.0) as u32, native.y.max(1.0) as u32],
            },
        ));
        let painter = ui.painter_at(rect);
        let (right, _, _) = self.camera.basis();
        overlay::paint_markers(
            &painter,
            rect,
            self.camera.clip_from_world(size.x / size.y),
            right,
            &self.markers,
        );
        paint_axis_gizmo(&painter, rect, &self.camera);
        response
    }

    fn navigate(&mut self, ui: &egui::Ui, response: &egui::Response, rect: egui::Rect, size: Vec2) {
        let (shift, drag) = ui.input(|i| (i.modifiers.shift, i.pointer.delta()));
        let drag = Vec2::new(drag.x, drag.y);
        let orbit_drag = (self.primary_navigates
            && response.dragged_by(egui::PointerButton::Primary))
            || response.dragged_by(egui::PointerButton::Middle);
        let right_drag = response.dragged_by(egui::PointerButton::Secondary);
        if (right_drag && (shift || self.primary_navigates)) || (orbit_drag && shift) {
            self.camera.pan(drag, size.y);
        } else if orbit_drag || right_drag {
            self.camera.orbit(drag);
        }
        if response.hovered() {
            let (scroll, zoom) = ui.input(|i| (i.smooth_scroll_delta.y, i.zoom_delta()));
            let factor = (-scroll * ZOOM_PER_SCROLL_POINT).exp() / zoom.max(1e-3);
            if (factor - 1.0).abs() > 1e-6 {
                let cursor = response.hover_pos().unwrap_or(rect.center()) - rect.min;
                self.camera
                    .zoom_towards(factor, Vec2::new(cursor.x, cursor.y), size);
            }
        }
        let frame_key = response.hovered()
            && !ui.ctx().egui_wants_keyboard_input()
            && ui.input(|i| i.key_pressed(egui::Key::F));
        if frame_key {
            self.frame_shape(size.x / size.y);
        }
    }
}

/// Paints the world axes as seen by `camera` in the top-right corner of `rect`.
fn paint_axis_gizmo(painter: &egui::Painter, rect: egui::Rect, camera: &OrbitCamera) {
    let radius = 34.0;
    let centre = egui::pos2(rect.right() - radius - 14.0, rect.top() + radius + 14.0);
    painter.circle_filled(centre, radius + 8.0, egui::Color32::from_black_alpha(70));
    let (right, up, forward) = camera.basis();
    let axes = [
        (Vec3::X, "X", egui::Color32::from_rgb(230, 70, 80)),
        (Vec3::Y, "Y", egui::Color32::from_rgb(120, 200, 60)),
        (Vec3::Z, "Z", egui::Color32::from_rgb(70, 130, 240)),
    ];
    // Farthest first, so the axes pointing at the viewer are drawn on top.
    let mut order: Vec<_> = axes
        .iter()
        .map(|&(axis, label, color)| {
            let tip = egui::vec2(axis.dot(right), -axis.dot(up)) * radius;
            (axis.dot(forward), tip, label, color)
        })
        .collect();
    order.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (depth, tip, label, color) in order {
        let faded = if depth > 0.0 {
            color.gamma_multiply(0.55)
        } else {
            color
        };
        painter.line_segment([centre, centre + tip], egui::Stroke::new(2.5, faded));
        painter.circle_filled(centre + tip, 8.0, faded);
        painter.text(
            centre + tip,
            egui::Align2::CENTER_CENTER,
            label,
            egui::FontId::proportional(11.0),
            egui::Color32::BLACK,
        );
    }
}
