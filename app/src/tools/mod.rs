//! The editing tools: what each does with the pointer, its settings, and how the tool state
//! becomes the engine's [`Operation`]s when the user clicks Apply.
//!
//! | module | job |
//! | --- | --- |
//! | [`mask`] | the painted voxel region (brush add/erase, box fill) |
//! | this file | the tool and operation choices, their parameters, the drag plane |

pub mod mask;

use cns_edit_engine::ops::{Operation, Region};
use glam::Vec3;

pub use mask::RegionMask;

/// What the left mouse button does in the viewport.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tool {
    /// Navigate only.
    Orbit,
    /// Paint the region on the surface.
    Brush,
    /// Drag a box on the surface to add it to the region.
    Box,
    /// Press on a surface point (the handle) and drag it to a target.
    Drag,
    /// Click on the surface to place the anchor (resize) or pivot (rotate).
    Pivot,
}

impl Tool {
    /// Every tool, in panel order.
    pub const ALL: [Tool; 5] = [Tool::Orbit, Tool::Brush, Tool::Box, Tool::Drag, Tool::Pivot];

    /// The button label.
    pub fn label(self) -> &'static str {
        match self {
            Tool::Orbit => "Orbit",
            Tool::Brush => "Brush",
            Tool::Box => "Box region",
            Tool::Drag => "Drag",
            Tool::Pivot => "Anchor / pivot",
        }
    }

    /// The one-line explanation shown in the status bar.
    pub fn help(self) -> &'static str {
        match self {
            Tool::Orbit => {
                "Orbit: drag to orbit, Shift+drag or right drag to pan, wheel to zoom, F to frame."
            }
            Tool::Brush => {
                "Brush: drag on the surface to paint the region (Erase to remove); right drag orbits."
            }
            Tool::Box => {
                "Box region: drag across the surface to add the box between the two points to the region."
            }
            Tool::Drag => {
                "Drag: press on a surface point and drag to its target (camera plane; Shift: along the main axis)."
            }
            Tool::Pivot => {
                "Anchor / pivot: click on the surface to place the resize anchor and rotation pivot."
            }
        }
    }
}

/// What Apply does with the painted region.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RegionOp {
    /// Remove the region.
    Delete,
    /// Copy the region by a displacement.
    Copy,
    /// Move the region by a displacement.
    CutPaste,
    /// Scale the region about the anchor along an axis.
    Resize,
    /// Turn the region about the pivot.
    Rotate,
}

impl RegionOp {
    /// Every operation, in panel order.
    pub const ALL: [RegionOp; 5] = [
        RegionOp::Delete,
        RegionOp::Copy,
        RegionOp::CutPaste,
        RegionOp::Resize,
        RegionOp::Rotate,
    ];

    /// The button label (also the history entry's name).
    pub fn label(self) -> &'static str {
        match self {
            RegionOp::Delete => "Delete",
            RegionOp::Copy => "Copy",
            RegionOp::CutPaste => "Cut-paste",
            RegionOp::Resize => "Resize",
            RegionOp::Rotate => "Rotate",
        }
    }

    /// A one-line explanation (tooltip).
    pub fn help(self) -> &'static str {
        match self {
            RegionOp::Delete => "Remove the painted region (Delete key).",
            RegionOp::Copy => {
                "Copy the region by the displacement (drag the arrow's tip in the viewport; Shift: along an axis)."
            }
            RegionOp::CutPaste => {
                "Move the region by the displacement (copy, then delete the source; drag the arrow's tip)."
            }
            RegionOp::Resize => "Scale the region about the anchor along the axis by the factor.",
            RegionOp::Rotate => "Turn the region about the pivot and axis by the angle.",
        }
    }
}

/// A world axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// +X.
    X,
    /// +Y (up).
    Y,
    /// +Z.
    Z,
}

impl Axis {
    /// The unit vector.
    pub fn vector(self) -> Vec3 {
        match self {
            Axis::X => Vec3::X,
            Axis::Y => Vec3::Y,
            Axis::Z => Vec3::Z,
        }
    }

    /// Its name.
    pub fn label(self) -> &'static str {
        match self {
            Axis::X => "X",
            Axis::Y => "Y",
            Axis::Z => "Z",
        }
    }
}

/// The drag tool's handle and target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DragPoints {
    /// The surface point grabbed.
    pub handle: Vec3,
    /// Where it should go.
    pub target: Vec3,
}

/// Everything the tools panel edits.
#[derive(Clone, Debug)]
pub struct ToolState {
    /// The active tool.
    pub tool: Tool,
    /// What Apply does to the region.
    pub op: RegionOp,
    /// Brush radius, world units.
    pub brush_radius: f32,
    /// The brush removes cells instead of adding them.
    pub erase: bool,
    /// The region (brush and box tools paint into it).
    pub mask: RegionMask,
    /// Copy / cut-paste displacement, world units.
    pub displacement: Vec3,
    /// Resize anchor and rotate pivot (`None`: the region's centre).
    pub pivot: Option<Vec3>,
    /// Resize / rotate axis.
    pub axis: Axis,
    /// Resize factor along the axis.
    pub factor: f32,
    /// Rotation angle, degrees.
    pub angle_degrees: f32,
    /// The drag tool's points, once a handle is placed.
    pub drag: Option<DragPoints>,
}

impl ToolState {
    /// Default settings with a region mask of `n^3` cells.
    pub fn new(mask_resolution: usize) -> Self {
        Self {
            tool: Tool::Orbit,
            op: RegionOp::Delete,
            brush_radius: 0.08,
            erase: false,
            mask: RegionMask::new(mask_resolution),
            displacement: Vec3::new(0.3, 0.0, 0.0),
            pivot: None,
            axis: Axis::Y,
            factor: 1.5,
            angle_degrees: 30.0,
            drag: None,
        }
    }

    /// The anchor/pivot in use: the placed one, else the region's centre.
    pub fn pivot_or_center(&self) -> Option<Vec3> {
        self.pivot
            .or_else(|| self.mask.bounds().map(|(lo, hi)| 0.5 * (lo + hi)))
    }

    /// The edit Apply would send, with its history label; `Err` says what is missing.
    pub fn operation(&self) -> Result<(String, Operation), String> {
        if self.tool == Tool::Drag {
            let Some(d) = self.drag else {
                return Err("Press on the surface with the drag tool to place a handle.".into());
            };
            if d.handle.distance(d.target) < 1e-3 {
                return Err("Drag the handle away from its surface point first.".into());
            }
            return Ok((
                "Drag".into(),
                Operation::Drag {
                    handle: d.handle,
                    target: d.target,
                },
            ));
        }
        if self.mask.is_empty() {
            return Err("Paint a region first (Brush or Box region tool).".into());
        }
        let region: Region = self.mask.to_region();
        let pivot = self.pivot_or_center().unwrap_or(Vec3::ZERO);
        let op = match self.op {
            RegionOp::Delete => Operation::Delete { region },
            RegionOp::Copy => Operation::Copy {
                region,
                displacement: self.displacement,
            },
            RegionOp::CutPaste => Operation::CutPaste {
                region,
                displacement: self.displacement,
            },
            RegionOp::Resize => Operation::Resize {
                region,
                anchor: pivot,
                axis: self.axis.vector(),
                factor: self.factor,
            },
            RegionOp::Rotate => Operation::Rotate {
                region,
                pivot,
                axis: self.axis.vector(),
                angle_degrees: self.angle_degrees,
            },
        };
        Ok((self.op.label().into(), op))
    }
}

/// Where the ray `(origin, dir)` meets the plane through `point` facing `normal`, if it does
/// in front of the origin.
pub fn ray_plane(origin: Vec3, dir: Vec3, point: Vec3, normal: Vec3) -> Option<Vec3> {
    let denom = dir.dot(normal);
    if denom.abs() < 1e-6 {
        return None;
    }
    let t = (point - origin).dot(normal) / denom;
    (t > 0.0).then(|| origin + dir * t)
}

/// The drag target for a pointer ray: on the camera-facing plane through the handle
/// (`view_dir` the camera's forward vector); with `constrain`, only the largest component of
/// the motion is kept (a move along one world axis).
pub fn drag_target(
    handle: Vec3,
    origin: Vec3,
    dir: Vec3,
    view_dir: Vec3,
    constrain: bool,
) -> Option<Vec3> {
    let hit = ray_plane(origin, dir, handle, view_dir)?;
    let delta = hit - handle;
    if !constrain {
        return Some(hit);
    }
    let a = delta.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        Vec3::X
    } else if a.y >= a.z {
        Vec3::Y
    } else {
        Vec3::Z
    };
    Some(handle + axis * delta.dot(axis))
}

/// The box between two surface points, grown by `margin` on every side.
pub fn box_between(a: Vec3, b: Vec3, margin: f32) -> (Vec3, Vec3) {
    (
        a.min(b) - Vec3::splat(margin),
        a.max(b) + Vec3::splat(margin),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operations_need_a_region_or_a_handle() {
        let mut s = ToolState::new(16);
        assert!(s.operation().is_err());
        s.mask.paint(Vec3::new(0.2, 0.0, 0.0), 0.15, false);
        let (label, op) = s.operation().expect("delete");
        assert_eq!(label, "Delete");
        assert!(matches!(
            op,
            Operation::Delete {
                region: Region::Mask { n: 16, .. }
            }
        ));
        s.op = RegionOp::Rotate;
        let Ok((
            _,
            Operation::Rotate {
                pivot,
                axis,
                angle_degrees,
                ..
            },
        )) = s.operation()
        else {
            panic!("rotate");
        };
        // The pivot defaults to the region's centre.
        assert!(
            (pivot - Vec3::new(0.2, 0.0, 0.0)).length() < 0.07,
            "{pivot}"
        );
        assert_eq!((axis, angle_degrees), (Vec3::Y, 30.0));
        s.tool = Tool::Drag;
        assert!(s.operation().is_err());
        s.drag = Some(DragPoints {
            handle: Vec3::ZERO,
            target: Vec3::new(0.0, 0.2, 0.0),
        });
        assert!(matches!(s.operation(), Ok((_, Operation::Drag { .. }))));
    }

    #[test]
    fn drag_target_stays_in_the_camera_plane_or_on_an_axis() {
        let handle = Vec3::new(0.1, 0.2, 0.0);
        let view = Vec3::new(0.0, 0.0, -1.0);
        let origin = Vec3::new(0.5, 0.3, 3.0);
        let dir = (Vec3::new(0.5, 0.3, 0.0) - origin).normalize();
        let free = drag_target(handle, origin, dir, view, false).expect("hits the plane");
        assert!((free - Vec3::new(0.5, 0.3, 0.0)).length() < 1e-5, "{free}");
        let axis = drag_target(handle, origin, dir, view, true).expect("hits the plane");
        assert!((axis - Vec3::new(0.5, 0.2, 0.0)).length() < 1e-5, "{axis}");
        // A ray parallel to the plane has no target.
        assert!(drag_target(handle, origin, Vec3::X, view, false).is_none());
    }
}
