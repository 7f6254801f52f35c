//! The editing tools: what each does with the pointer, its settings, and how the tool state
//! becomes the engine's [`Operation`]s when the user clicks Apply.
//!
//! | module | job |
//! | --- | --- |
//! | [`mask`] | the painted voxel region (brush add/erase, box fill) |
//! | this file | the tool and operation choices, their parameters, the drag plane, the viewport gizmos |

pub mod mask;

use std::ops::RangeInclusive;

use cns_edit_engine::ops::{Operation, Region};
use glam::{Quat, Vec3};

pub use mask::RegionMask;

/// What the left mouse button does in the viewport.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Tool {
    /// Navigate only.
    Orbit,
    /// Paint the region on the surface.
    Brush,
    /// Drag a box on the surface to add it to the region.
    Box,
    /// Click a part (a leg, a slat, the seat) to select it as the region.
    Part,
    /// Press on a surface point (the handle) and drag it to a target.
    Drag,
    /// Click on the surface to place the anchor (resize) or pivot (rotate).
    Pivot,
}

impl Tool {
    /// Every tool, in panel order.
    pub const ALL: [Tool; 6] = [
        Tool::Orbit,
        Tool::Brush,
        Tool::Box,
        Tool::Part,
        Tool::Drag,
        Tool::Pivot,
    ];

    /// The button label.
    pub fn label(self) -> &'static str {
        match self {
            Tool::Orbit => "Orbit",
            Tool::Brush => "Brush",
            Tool::Box => "Box region",
            Tool::Part => "Select part",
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
            Tool::Part => {
                "Select part: click a part to make it the region (Shift+click adds, Erase removes); Select similar parts adds the parts alike it."
            }
            Tool::Drag => {
                "Drag: press on a surface point and drag to its target (camera plane; Shift: along the main axis)."
            }
            Tool::Pivot => {
                "Anchor / pivot: click on the surface to place the resize anchor and rotation pivot; drag the gizmo's handle to set the factor or angle."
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
            RegionOp::Resize => {
                "Scale the region about the anchor along the axis by the factor (drag the handle on the axis in the viewport)."
            }
            RegionOp::Rotate => {
                "Turn the region about the pivot and axis by the angle (drag the handle around the ring in the viewport; Shift: 5° steps)."
            }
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

    /// The direction the rotate gizmo measures angles from, perpendicular to the axis: the
    /// next axis (X -> Y -> Z -> X), so a positive angle turns it towards the one after.
    pub fn zero_direction(self) -> Vec3 {
        match self {
            Axis::X => Vec3::Y,
            Axis::Y => Vec3::Z,
            Axis::Z => Vec3::X,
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

/// The resize factors the panel and the viewport handle allow (always > 0).
pub const FACTOR_RANGE: RangeInclusive<f32> = 0.25..=3.0;

/// The rotation angles (degrees) the panel and the viewport ring allow.
pub const ANGLE_RANGE: RangeInclusive<f32> = -180.0..=180.0;

/// The step (degrees) a Shift-drag of the rotate ring's handle snaps to.
pub const ANGLE_SNAP_DEGREES: f32 = 5.0;

/// The region operation's viewport gizmo ([`ToolState::gizmo`]): what is drawn, and the
/// handle that a press grabs and a drag moves ([`ToolState::drag_gizmo`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gizmo {
    /// Copy / cut-paste: the arrow from the region's centre to its tip (the handle), `tip -
    /// centre` being the displacement.
    Displacement {
        /// The region's centre.
        centre: Vec3,
        /// The arrow's tip.
        tip: Vec3,
    },
    /// Resize: the handle on the axis through the anchor, `reach * factor` from it.
    Resize {
        /// The anchor in use (placed, or the region's centre).
        anchor: Vec3,
        /// Unit axis of the scaling.
        axis: Vec3,
        /// The handle's distance from the anchor at factor 1 (the region's half-extent).
        reach: f32,
        /// The handle.
        handle: Vec3,
    },
    /// Rotate: a ring about the pivot in the plane perpendicular to the axis, the handle on it
    /// at the angle from `zero`, counter-clockwise about the axis.
    Rotate {
        /// The pivot in use (placed, or the region's centre).
        pivot: Vec3,
        /// Unit rotation axis.
        axis: Vec3,
        /// Unit direction of angle 0 ([`Axis::zero_direction`]).
        zero: Vec3,
        /// The ring's radius.
        radius: f32,
        /// The handle.
        handle: Vec3,
    },
}

impl Gizmo {
    /// The point a press grabs.
    pub fn handle(self) -> Vec3 {
        match self {
            Gizmo::Displacement { tip, .. } => tip,
            Gizmo::Resize { handle, .. } | Gizmo::Rotate { handle, .. } => handle,
        }
    }

    /// How to use it, for the status bar.
    pub fn hint(self) -> String {
        match self {
            Gizmo::Displacement { .. } => {
                "Drag the arrow's tip to set the displacement (Shift: along an axis).".into()
            }
            Gizmo::Resize { .. } => {
                "Drag the handle along the axis to set the resize factor.".into()
            }
            Gizmo::Rotate { .. } => format!(
                "Drag the handle around the ring to set the angle (Shift: {ANGLE_SNAP_DEGREES}° steps)."
            ),
        }
    }
}

/// How far the resize and rotate gizmos reach from the anchor for a region `extent` wide: half
/// of it, at least 0.1 so that the handle stays clear of the anchor on a thin region.
fn gizmo_reach(extent: f32) -> f32 {
    0.5 * extent.max(0.2)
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

    /// The operation's viewport gizmo, once there is a region (none for Delete, nor with the
    /// drag tool, which shows its own handle).
    pub fn gizmo(&self) -> Option<Gizmo> {
        if self.tool == Tool::Drag {
            return None;
        }
        let (lo, hi) = self.mask.bounds()?;
        let centre = 0.5 * (lo + hi);
        let pivot = self.pivot.unwrap_or(centre);
        let axis = self.axis.vector();
        match self.op {
            RegionOp::Delete => None,
            RegionOp::Copy | RegionOp::CutPaste => Some(Gizmo::Displacement {
                centre,
                tip: centre + self.displacement,
            }),
            RegionOp::Resize => {
                let reach = gizmo_reach((hi - lo).dot(axis));
                Some(Gizmo::Resize {
                    anchor: pivot,
                    axis,
                    reach,
                    handle: pivot + axis * (reach * self.factor),
                })
            }
            RegionOp::Rotate => {
                let zero = self.axis.zero_direction();
                let radius = gizmo_reach((hi - lo).max_element());
                let turn = Quat::from_axis_angle(axis, self.angle_degrees.to_radians());
                Some(Gizmo::Rotate {
                    pivot,
                    axis,
                    zero,
                    radius,
                    handle: pivot + turn * zero * radius,
                })
            }
        }
    }

    /// Follows the pointer ray `(origin, dir)` dragging `gizmo`'s handle (the gizmo as it was
    /// grabbed): the displacement's tip moves in the camera plane through where it was grabbed
    /// (`view_dir` the camera's forward; `shift`: along an axis, as [`drag_target`]); the
    /// factor is where the ray passes the axis ([`ray_line`]) over the reach; the angle is
    /// where the ray meets the ring's plane ([`ray_angle`]; `shift`: in
    /// [`ANGLE_SNAP_DEGREES`] steps). Factor and angle stay within [`FACTOR_RANGE`] and
    /// [`ANGLE_RANGE`], as in the panel. A ray that gives no point leaves the value as it is.
    pub fn drag_gizmo(
        &mut self,
        gizmo: Gizmo,
        origin: Vec3,
        dir: Vec3,
        view_dir: Vec3,
        shift: bool,
    ) {
        match gizmo {
            Gizmo::Displacement { centre, tip } => {
                if let Some(at) = drag_target(tip, origin, dir, view_dir, shift) {
                    self.displacement = at - centre;
                }
            }
            Gizmo::Resize {
                anchor,
                axis,
                reach,
                ..
            } => {
                if let Some(along) = ray_line(origin, dir, anchor, axis) {
                    self.factor = (along / reach).clamp(*FACTOR_RANGE.start(), *FACTOR_RANGE.end());
                }
            }
            Gizmo::Rotate {
                pivot, axis, zero, ..
            } => {
                if let Some(mut angle) = ray_angle(origin, dir, pivot, axis, zero) {
                    if shift {
                        angle = (angle / ANGLE_SNAP_DEGREES).round() * ANGLE_SNAP_DEGREES;
                    }
                    self.angle_degrees = angle.clamp(*ANGLE_RANGE.start(), *ANGLE_RANGE.end());
                }
            }
        }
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

/// Where the ray `(origin, unit dir)` passes closest to the line through `point` along the unit
/// `axis`, as the signed distance along the axis from `point`; `None` when the ray runs
/// (nearly) along the line or passes it behind the origin.
pub fn ray_line(origin: Vec3, dir: Vec3, point: Vec3, axis: Vec3) -> Option<f32> {
    let cos = axis.dot(dir);
    let denom = 1.0 - cos * cos;
    if denom < 1e-6 {
        return None;
    }
    let w = point - origin;
    let along = (cos * dir.dot(w) - axis.dot(w)) / denom;
    let t = dir.dot(w) + along * cos;
    (t > 0.0).then_some(along)
}

/// The signed angle (degrees, counter-clockwise about the unit `axis`, in [-180, 180]) from
/// the unit `zero` (perpendicular to the axis) to where the ray `(origin, dir)` meets the plane
/// through `pivot` perpendicular to the axis; `None` when it misses the plane or hits the pivot.
pub fn ray_angle(origin: Vec3, dir: Vec3, pivot: Vec3, axis: Vec3, zero: Vec3) -> Option<f32> {
    let to = ray_plane(origin, dir, pivot, axis)? - pivot;
    if to.length_squared() < 1e-12 {
        return None;
    }
    Some(axis.dot(zero.cross(to)).atan2(zero.dot(to)).to_degrees())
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

    /// A region of radius 0.3 about `centre` with `op` chosen.
    fn region_with(op: RegionOp, centre: Vec3) -> ToolState {
        let mut s = ToolState::new(32);
        s.mask.paint(centre, 0.3, false);
        s.op = op;
        s
    }

    #[test]
    fn the_resize_handle_slides_on_the_axis_within_the_panel_range() {
        let mut s = region_with(RegionOp::Resize, Vec3::new(0.1, 0.2, 0.0));
        let Some(
            gizmo @ Gizmo::Resize {
                anchor,
                axis,
                reach,
                handle,
            },
        ) = s.gizmo()
        else {
            panic!("resize shows its handle");
        };
        assert_eq!(axis, Vec3::Y);
        assert!(
            (reach - 0.3).abs() < 0.07,
            "half the region's height: {reach}"
        );
        assert!((handle - (anchor + axis * reach * s.factor)).length() < 1e-6);
        // A ray from the side through the axis at twice the reach, and one passing beside it.
        let side = |y: f32, x: f32| (anchor + Vec3::new(x, y, 3.0), Vec3::NEG_Z);
        for x in [0.0, 0.2] {
            let (origin, dir) = side(2.0 * reach, x);
            s.drag_gizmo(gizmo, origin, dir, Vec3::NEG_Z, false);
            assert!((s.factor - 2.0).abs() < 1e-4, "{}", s.factor);
        }
        // Beyond either end of the range: clamped, never 0 or negative.
        let (origin, dir) = side(10.0, 0.0);
        s.drag_gizmo(gizmo, origin, dir, Vec3::NEG_Z, false);
        assert_eq!(s.factor, *FACTOR_RANGE.end());
        let (origin, dir) = side(-1.0, 0.0);
        s.drag_gizmo(gizmo, origin, dir, Vec3::NEG_Z, false);
        assert_eq!(s.factor, *FACTOR_RANGE.start());
        // Looking down the axis gives no point: the factor stays.
        s.drag_gizmo(gizmo, anchor + Vec3::Y, Vec3::NEG_Y, Vec3::NEG_Y, false);
        assert_eq!(s.factor, *FACTOR_RANGE.start());
        // The handle follows the factor (and a placed anchor).
        s.factor = 1.0;
        s.pivot = Some(Vec3::ZERO);
        assert_eq!(s.gizmo().map(Gizmo::handle), Some(Vec3::Y * reach));
    }

    #[test]
    fn the_rotate_handle_sets_the_signed_angle_and_snaps_with_shift() {
        let mut s = region_with(RegionOp::Rotate, Vec3::ZERO);
        let Some(
            gizmo @ Gizmo::Rotate {
                pivot,
                axis,
                zero,
                radius,
                handle,
            },
        ) = s.gizmo()
        else {
            panic!("rotate shows its ring");
        };
        assert_eq!((axis, zero), (Vec3::Y, Vec3::Z));
        // 30 degrees counter-clockwise about +Y turns +Z towards +X.
        let turned = pivot + radius * Vec3::new(0.5, 0.0, 0.75f32.sqrt());
        assert!((handle - turned).length() < 1e-5, "{handle} {turned}");
        // Rays from above onto the ring's plane.
        let from_above = |d: Vec3| (pivot + d + Vec3::Y * 2.0, Vec3::NEG_Y);
        for (towards, degrees) in [(Vec3::X, 90.0), (Vec3::NEG_X, -90.0), (Vec3::Z, 0.0)] {
            let (origin, dir) = from_above(towards * 0.2);
            s.drag_gizmo(gizmo, origin, dir, Vec3::NEG_Y, false);
            assert!(
                (s.angle_degrees - degrees).abs() < 1e-3,
                "{}",
                s.angle_degrees
            );
        }
        let at_47 = Vec3::new(47f32.to_radians().sin(), 0.0, 47f32.to_radians().cos());
        let (origin, dir) = from_above(at_47);
        s.drag_gizmo(gizmo, origin, dir, Vec3::NEG_Y, false);
        assert!((s.angle_degrees - 47.0).abs() < 1e-3, "{}", s.angle_degrees);
        s.drag_gizmo(gizmo, origin, dir, Vec3::NEG_Y, true);
        assert_eq!(s.angle_degrees, 45.0);
        // The snap step is documented where the user reads about the gizmo.
        let step = format!("{ANGLE_SNAP_DEGREES}°");
        assert!(gizmo.hint().contains(&step), "{}", gizmo.hint());
        assert!(RegionOp::Rotate.help().contains(&step));
        // No gizmo with the drag tool, nor for Delete.
        s.tool = Tool::Drag;
        assert!(s.gizmo().is_none());
        s.tool = Tool::Orbit;
        s.op = RegionOp::Delete;
        assert!(s.gizmo().is_none());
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
