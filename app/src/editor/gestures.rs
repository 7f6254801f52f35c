//! Pointer work in the viewport: painting with the brush, dragging out a box, placing the
//! drag tool's handle and target, and grabbing a region operation's gizmo; a press on
//! nothing orbits the camera.

use super::*;

/// Pointer interaction in progress in the viewport.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Gesture {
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
pub(super) const GIZMO_GRAB_PX: f32 = 12.0;

impl EditorApp {
    pub(super) fn viewport_tools(&mut self, ui: &egui::Ui, response: &egui::Response) {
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
                (Tool::Part, Some(hit)) => {
                    self.select_part_at(hit.point, shift);
                    None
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
}
