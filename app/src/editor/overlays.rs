//! What the viewport draws over the shape for the tool state: the painted region's overlay
//! and the markers ([`markers`]: the hovered point and brush ring, the box being dragged,
//! the drag's handle, target and arrow, the gizmo of the region operation).

use super::*;
use cns_edit_engine::geometry::volume::mirror_index;

const HOVER_COLOR: egui::Color32 = egui::Color32::from_rgb(250, 250, 250);
const HANDLE_COLOR: egui::Color32 = egui::Color32::from_rgb(255, 210, 40);
const TARGET_COLOR: egui::Color32 = egui::Color32::from_rgb(80, 220, 120);
const PIVOT_COLOR: egui::Color32 = egui::Color32::from_rgb(60, 200, 255);
const REGION_COLOR: egui::Color32 = egui::Color32::from_rgb(255, 120, 40);

impl EditorApp {
    pub(super) fn update_overlays(&mut self) {
        // The region shown changes with the mask and with the mirror of Symmetric mode.
        let revision =
            self.tools.mask.revision() * 4 + self.symmetry.map_or(0, |a| 1 + a.index() as u64);
        if self.shown_region != Some(revision) {
            self.viewport.region = (!self.tools.mask.is_empty()).then(|| {
                let n = self.tools.mask.n();
                let mut texels = self.tools.mask.texels();
                if let Some(axis) = self.symmetry {
                    texels = mirrored_union(&texels, n, axis);
                }
                Arc::new(RegionOverlay::new(n, texels))
            });
            self.shown_region = Some(revision);
        }
        let mut drawn = markers(&self.tools, self.hover, self.gesture);
        if let Some((min, max)) = self.hovered_part_box() {
            drawn.push(Marker::Box {
                min,
                max,
                color: HOVER_COLOR,
            });
        }
        if let Some(axis) = self.symmetry {
            // The mirror side, dimmed: where the mirrored edit will act.
            let mirrored: Vec<Marker> = drawn
                .iter()
                .map(|m| dim(m.mapped(|p| axis.reflect(p), |d| axis.reflect(d))))
                .collect();
            drawn.extend(mirrored);
        }
        self.viewport.markers = drawn;
    }
}

/// The texels of an `n`^3 mask (x-major) with their mirror images across `axis`'s plane
/// added: the region Symmetric mode will act on.
fn mirrored_union(texels: &[u8], n: usize, axis: MirrorAxis) -> Vec<u8> {
    (0..texels.len())
        .map(|idx| texels[idx].max(texels[mirror_index(n, idx, axis.index())]))
        .collect()
}

/// `m` in a fainter colour (the mirrored markers of Symmetric mode).
fn dim(mut m: Marker) -> Marker {
    let color = m.color_mut();
    *color = color.gamma_multiply(0.55);
    m
}

/// The markers drawn over the viewport for the tool state: the hovered surface point (and
/// the brush's ring for the region tools), the box being dragged out, the drag tool's
/// handle, target and arrow, or the region operation's gizmo with its grab handle.
pub(super) fn markers(
    tools: &ToolState,
    hover: Option<Pick>,
    gesture: Option<Gesture>,
) -> Vec<Marker> {
    let mut markers = Vec::new();
    let tool = tools.tool;
    if let Some(hit) = hover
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
                radius: tools.brush_radius,
                color: if tools.erase {
                    egui::Color32::LIGHT_RED
                } else {
                    HOVER_COLOR
                },
            });
        }
    }
    if let Some(Gesture::Box { start, end }) = gesture {
        let (min, max) = tools::box_between(start, end, tools.brush_radius);
        markers.push(Marker::Box {
            min,
            max,
            color: REGION_COLOR,
        });
    }
    if tool == Tool::Drag
        && let Some(d) = tools.drag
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
    } else if let Some(gizmo) = tools.gizmo() {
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
    markers
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hit(at: Vec3) -> Option<Pick> {
        Some(Pick {
            point: at,
            normal: Vec3::Y,
            distance: 1.0,
        })
    }

    #[test]
    fn the_hover_shows_a_point_and_the_region_tools_their_brush() {
        let mut tools = ToolState::new(32);
        let at = Vec3::new(0.1, 0.2, 0.0);
        assert!(
            markers(&tools, hit(at), None).is_empty(),
            "orbiting marks nothing"
        );
        tools.tool = Tool::Brush;
        tools.brush_radius = 0.15;
        let drawn = markers(&tools, hit(at), None);
        assert!(matches!(drawn[0], Marker::Point { at: p, .. } if p == at));
        assert!(
            matches!(drawn[1], Marker::Ring { at: p, radius, .. } if p == at && radius == 0.15)
        );
        assert_eq!(drawn.len(), 2);
        tools.erase = true;
        let erasing = markers(&tools, hit(at), None);
        assert!(
            matches!(erasing[1], Marker::Ring { color, .. } if color == egui::Color32::LIGHT_RED)
        );
        tools.tool = Tool::Drag;
        assert_eq!(
            markers(&tools, hit(at), None).len(),
            1,
            "the drag tool: a point only"
        );
    }

    #[test]
    fn a_box_gesture_and_a_drag_are_drawn_where_they_are() {
        let mut tools = ToolState::new(32);
        tools.tool = Tool::Box;
        let (start, end) = (Vec3::ZERO, Vec3::new(0.3, 0.2, 0.1));
        let drawn = markers(&tools, None, Some(Gesture::Box { start, end }));
        let (min, max) = tools::box_between(start, end, tools.brush_radius);
        assert_eq!(
            drawn,
            vec![Marker::Box {
                min,
                max,
                color: REGION_COLOR
            }]
        );
        tools.tool = Tool::Drag;
        let (handle, target) = (Vec3::new(0.0, 0.1, 0.0), Vec3::new(0.0, 0.4, 0.0));
        tools.drag = Some(DragPoints { handle, target });
        let drawn = markers(&tools, None, None);
        assert_eq!(drawn.len(), 3);
        assert!(
            matches!(drawn[0], Marker::Arrow { from, to, .. } if from == handle && to == target)
        );
        assert!(matches!(drawn[1], Marker::Point { at, .. } if at == handle));
        assert!(matches!(drawn[2], Marker::Point { at, .. } if at == target));
    }

    #[test]
    fn a_region_operation_shows_its_gizmo_and_grab_handle() {
        let mut tools = ToolState::new(32);
        tools.tool = Tool::Brush;
        tools.mask.fill_box(Vec3::splat(-0.2), Vec3::splat(0.2));
        tools.op = RegionOp::Delete;
        assert!(
            markers(&tools, None, None).is_empty(),
            "a delete has no gizmo"
        );
        tools.op = RegionOp::Copy;
        let gizmo = tools.gizmo().expect("a copy arrow");
        let drawn = markers(&tools, None, None);
        assert!(matches!(drawn[0], Marker::Arrow { to, .. } if to == gizmo.handle()));
        assert!(
            matches!(drawn.last(), Some(Marker::Point { at, .. }) if *at == gizmo.handle()),
            "{drawn:?}"
        );
        tools.op = RegionOp::Rotate;
        let drawn = markers(&tools, None, None);
        assert!(drawn.iter().any(|m| matches!(m, Marker::Circle { .. })));
    }
}
