//! What the viewport overlays on the shape: the painted region as a voxel mask (uploaded as
//! a 3D texture and tinted in the raymarch, `shaders/lib/overlay.wgsl`) and the tool markers
//! (hover point, brush circle, handle, target, arrows, anchor, the rotate gizmo's ring) painted
//! with egui over the image after projecting their world positions.

use std::sync::atomic::{AtomicU64, Ordering};

use eframe::egui;
use glam::{Mat4, Vec3};

static NEXT_GENERATION: AtomicU64 = AtomicU64::new(1);

/// A painted region ready for upload: one byte per cell (255 = painted), x-major.
#[derive(Debug)]
pub struct RegionOverlay {
    /// Cells per axis.
    pub n: usize,
    /// `n^3` bytes.
    pub texels: Vec<u8>,
    /// Unique per overlay, so the renderer uploads each once.
    pub generation: u64,
}

impl RegionOverlay {
    /// An overlay of `n^3` mask bytes.
    pub fn new(n: usize, texels: Vec<u8>) -> Self {
        Self {
            n,
            texels,
            generation: NEXT_GENERATION.fetch_add(1, Ordering::Relaxed),
        }
    }
}

/// A marker drawn over the viewport.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Marker {
    /// A dot at a world point.
    Point {
        /// Where.
        at: Vec3,
        /// Its colour.
        color: egui::Color32,
        /// Radius in points.
        radius: f32,
    },
    /// A circle of world radius `radius` about `at`, facing the camera (the brush).
    Ring {
        /// Centre.
        at: Vec3,
        /// World radius.
        radius: f32,
        /// Its colour.
        color: egui::Color32,
    },
    /// A circle of world radius `radius` about `at` in the plane perpendicular to `axis` (the
    /// rotate gizmo's ring), drawn as [`CIRCLE_SEGMENTS`] line segments.
    Circle {
        /// Centre.
        at: Vec3,
        /// Unit normal of the circle's plane.
        axis: Vec3,
        /// World radius.
        radius: f32,
        /// Its colour.
        color: egui::Color32,
    },
    /// A line between two world points.
    Line {
        /// One end.
        from: Vec3,
        /// The other end.
        to: Vec3,
        /// Its colour.
        color: egui::Color32,
    },
    /// An arrow between two world points.
    Arrow {
        /// Tail.
        from: Vec3,
        /// Head.
        to: Vec3,
        /// Its colour.
        color: egui::Color32,
    },
    /// The outline of an axis-aligned box.
    Box {
        /// Lower corner.
        min: Vec3,
        /// Upper corner.
        max: Vec3,
        /// Its colour.
        color: egui::Color32,
    },
}

impl Marker {
    /// Its colour.
    pub fn color_mut(&mut self) -> &mut egui::Color32 {
        match self {
            Marker::Point { color, .. }
            | Marker::Ring { color, .. }
            | Marker::Circle { color, .. }
            | Marker::Line { color, .. }
            | Marker::Arrow { color, .. }
            | Marker::Box { color, .. } => color,
        }
    }

    /// The marker with every point mapped by `point` and every direction by `direction`
    /// (Symmetric mode draws the tool's markers again through the mirror).
    pub fn mapped(&self, point: impl Fn(Vec3) -> Vec3, direction: impl Fn(Vec3) -> Vec3) -> Self {
        match *self {
            Marker::Point { at, color, radius } => Marker::Point {
                at: point(at),
                color,
                radius,
            },
            Marker::Ring { at, radius, color } => Marker::Ring {
                at: point(at),
                radius,
                color,
            },
            Marker::Circle {
                at,
                axis,
                radius,
                color,
            } => Marker::Circle {
                at: point(at),
                axis: direction(axis),
                radius,
                color,
            },
            Marker::Line { from, to, color } => Marker::Line {
                from: point(from),
                to: point(to),
                color,
            },
            Marker::Arrow { from, to, color } => Marker::Arrow {
                from: point(from),
                to: point(to),
                color,
            },
            Marker::Box { min, max, color } => {
                let (a, b) = (point(min), point(max));
                Marker::Box {
                    min: a.min(b),
                    max: a.max(b),
                    color,
                }
            }
        }
    }
}

/// How many line segments draw a [`Marker::Circle`].
pub const CIRCLE_SEGMENTS: usize = 64;

/// Screen position (points) of world point `p` under `clip_from_world` in `rect`, or `None`
/// behind the camera.
pub fn project(clip_from_world: Mat4, rect: egui::Rect, p: Vec3) -> Option<egui::Pos2> {
    let clip = clip_from_world * p.extend(1.0);
    if clip.w <= 1e-6 {
        return None;
    }
    let ndc = clip.truncate() / clip.w;
    Some(egui::pos2(
        rect.left() + (ndc.x * 0.5 + 0.5) * rect.width(),
        rect.top() + (0.5 - ndc.y * 0.5) * rect.height(),
    ))
}

/// Paints `markers` over the viewport `rect`; `right` is the camera's right vector (for the
/// brush ring's screen radius).
pub fn paint_markers(
    painter: &egui::Painter,
    rect: egui::Rect,
    clip_from_world: Mat4,
    right: Vec3,
    markers: &[Marker],
) {
    let proj = |p: Vec3| project(clip_from_world, rect, p);
    let outline = egui::Stroke::new(1.5, egui::Color32::BLACK);
    for marker in markers {
        match *marker {
            Marker::Point { at, color, radius } => {
                if let Some(c) = proj(at) {
                    painter.circle(c, radius, color, outline);
                }
            }
            Marker::Ring { at, radius, color } => {
                if let (Some(c), Some(edge)) = (proj(at), proj(at + right * radius)) {
                    painter.circle_stroke(c, c.distance(edge), egui::Stroke::new(1.5, color));
                }
            }
            Marker::Circle {
                at,
                axis,
                radius,
                color,
            } => {
                let (u, v) = axis.any_orthonormal_pair();
                let point = |i: usize| {
                    let (s, c) =
                        (i as f32 / CIRCLE_SEGMENTS as f32 * std::f32::consts::TAU).sin_cos();
                    proj(at + (u * c + v * s) * radius)
                };
                for i in 0..CIRCLE_SEGMENTS {
                    if let (Some(p), Some(q)) = (point(i), point(i + 1)) {
                        painter.line_segment([p, q], egui::Stroke::new(2.0, color));
                    }
                }
            }
            Marker::Line { from, to, color } => {
                if let (Some(a), Some(b)) = (proj(from), proj(to)) {
                    painter.line_segment([a, b], egui::Stroke::new(1.5, color));
                }
            }
            Marker::Arrow { from, to, color } => {
                if let (Some(a), Some(b)) = (proj(from), proj(to)) {
                    painter.arrow(a, b - a, egui::Stroke::new(2.5, color));
                }
            }
            Marker::Box { min, max, color } => {
                let corner = |c: usize| {
                    Vec3::new(
                        if c & 1 == 0 { min.x } else { max.x },
                        if c & 2 == 0 { min.y } else { max.y },
                        if c & 4 == 0 { min.z } else { max.z },
                    )
                };
                for a in 0..8usize {
                    for bit in [1usize, 2, 4] {
                        if a & bit == 0
                            && let (Some(p), Some(q)) = (proj(corner(a)), proj(corner(a | bit)))
                        {
                            painter.line_segment([p, q], egui::Stroke::new(1.5, color));
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::viewport::OrbitCamera;

    #[test]
    fn projection_puts_the_target_at_the_centre() {
        let camera = OrbitCamera::default();
        let rect = egui::Rect::from_min_size(egui::pos2(10.0, 20.0), egui::vec2(200.0, 100.0));
        let m = camera.clip_from_world(2.0);
        let c = project(m, rect, camera.target).expect("in front");
        assert!((c - rect.center()).length() < 1e-3, "{c:?}");
        let behind = camera.eye() + camera.backward();
        assert!(project(m, rect, behind).is_none());
        // Up in the world is up on screen.
        let up = project(m, rect, camera.target + Vec3::Y * 0.1).expect("in front");
        assert!(up.y < c.y);
    }
}
