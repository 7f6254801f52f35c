//! The one geometric definition of each operator, shared by the edit path's exact proposal
//! ([`crate::edit::composite`]), the eval suite's warp baseline and its metrics, and the
//! feature targets' inverse rotation:
//!
//! - **point maps**: [`source_point`] takes a point of the edited shape back to where it came
//!   from (copy and cut-paste: the shift; resize: the scaling about the anchor; rotate: the
//!   inverse turn), [`in_target`] says whether a point lies where an operation puts its region;
//! - **the edited zone** ([`EditZone`]): the region and where it goes, and for a drag a capsule
//!   of radius [`DRAG_ZONE_RADIUS`] around the handle-target segment;
//! - **the proposal** ([`proposal`]): classical geometric edits of the TSDF itself: a smooth
//!   space warp for drag (its falloff widened until it tears nothing apart) and resize (the resize's warp is the scaling of [`source_point`]
//!   inside the region's slab, fading out over [`RESIZE_FALLOFF`] beside it), CSG subtraction
//!   `max(d, -region)` for delete, CSG union of the moved part (`max(d, region)` carried
//!   along) for copy and rotate, both for cut-paste. Every moved part is sampled between
//!   the grid's cells, which can cut a part thinner than a cell into slivers: the thin
//!   parts a warp or a move tore are joined again along the forward map
//!   ([`super::reconnect`]).
//!
//! Warps are applied backwards: the value at `p` is the input's at `f^-1(p)`, the inverse
//! found by fixed-point iteration (the falloffs keep `f - id` a contraction). Operations of
//! one edit are applied in order. Every map is resolution-free: the proposal works on a TSDF
//! of any size.

use glam::Vec3;
use rayon::prelude::*;

use super::reconnect::reconnect;
use super::warp::{self, DRAG_FALLOFF, falloff, invert_warp};
use super::{Operation, Region, unrotate};
use crate::geometry::Volume;
use crate::geometry::components::count_components;
use crate::geometry::edt::squared_distance_to;
use crate::geometry::primitives::cuboid_sdf;
use crate::{Error, Result};

/// Radius (world units) of the zone a drag counts as edited around its handle-target segment.
pub const DRAG_ZONE_RADIUS: f32 = 0.25;

/// Width (world units) over which a resize's stretch fades out beside its region.
pub const RESIZE_FALLOFF: f32 = 0.25;

/// Axis-aligned bounds of a region (a mask's occupied cells).
pub fn region_bounds(region: &Region) -> Option<(Vec3, Vec3)> {
    match region {
        Region::Box { min, max } => Some((*min, *max)),
        Region::Mask { n, cells } => {
            let h = 2.0 / *n as f32;
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            for i in 0..*n {
                for j in 0..*n {
                    for k in 0..*n {
                        if cells.get((i * n + j) * n + k).copied().unwrap_or(false) {
                            let c = Vec3::new(i as f32, j as f32, k as f32) * h - Vec3::ONE;
                            lo = lo.min(c);
                            hi = hi.max(c + Vec3::splat(h));
                        }
                    }
                }
            }
            (lo.cmple(hi).all()).then_some((lo, hi))
        }
    }
}

/// A region's signed distance (negative inside), set up once per operation: exact for
/// boxes; for a mask, the Euclidean distance transform of its cells (the boundary half a cell
/// beyond the outermost cell centres), sampled trilinearly, so that a painted region cuts a
/// smooth surface rather than a one-cell step.
pub struct RegionSdf<'a> {
    region: &'a Region,
    field: Option<Volume>,
}

impl<'a> RegionSdf<'a> {
    /// The distance field of `region`.
    pub fn new(region: &'a Region) -> Self {
        let field = match region {
            Region::Box { .. } => None,
            Region::Mask { n, cells } => {
                let n = *n;
                let h = 2.0 / n as f32;
                let to_inside = squared_distance_to(cells, [n; 3], true);
                let to_outside = squared_distance_to(cells, [n; 3], false);
                let data = cells
                    .iter()
                    .zip(to_inside.iter().zip(&to_outside))
                    .map(|(&inside, (&d_in, &d_out))| {
                        let d = if inside {
                            -(d_out.sqrt() - 0.5) * h
                        } else {
                            (d_in.sqrt() - 0.5) * h
                        };
                        // Infinite where the mask is all one value: any finite bound will do.
                        d.clamp(-4.0, 4.0)
                    })
                    .collect();
                Some(Volume { n, data })
            }
        };
        Self { region, field }
    }

    /// The signed distance at `p`.
    pub fn at(&self, p: Vec3) -> f32 {
        match (self.region, &self.field) {
            (Region::Box { min, max }, _) => cuboid_sdf(p, *min, *max),
            (Region::Mask { .. }, Some(field)) => field.sample(p),
            (Region::Mask { .. }, None) => 4.0,
        }
    }
}

/// The resize's displacement field: stretch along the axis about the anchor inside the
/// region's slab (points beyond it move rigidly), fading out beside the region.
fn resize_displacement(
    bounds: (Vec3, Vec3),
    anchor: Vec3,
    axis: Vec3,
    factor: f32,
) -> impl Fn(Vec3) -> Vec3 {
    let axis = axis.normalize();
    let (lo, hi) = bounds;
    let corners = (0..8).map(|c| {
        Vec3::new(
            if c & 1 == 0 { lo.x } else { hi.x },
            if c & 2 == 0 { lo.y } else { hi.y },
            if c & 4 == 0 { lo.z } else { hi.z },
        )
    });
    let (mut s_lo, mut s_hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for c in corners {
        let s = (c - anchor).dot(axis);
        s_lo = s_lo.min(s);
        s_hi = s_hi.max(s);
    }
    move |q: Vec3| {
        let s = (q - anchor).dot(axis);
        let clamped = s.clamp(s_lo, s_hi);
        // Distance to the box across the axis: the axis coordinate moved into its slab.
        let across = cuboid_sdf(q + (clamped - s) * axis, lo, hi).max(0.0);
        axis * ((factor - 1.0) * clamped * falloff(across, RESIZE_FALLOFF))
    }
}

/// `volume` with each cell's value replaced by `f(cell centre, value)`.
fn map_cells(volume: &Volume, f: impl Fn(Vec3, f32) -> f32 + Sync) -> Volume {
    let n = volume.n;
    let mut out = volume.clone();
    out.data
        .par_chunks_mut(n * n)
        .enumerate()
        .for_each(|(i, slab)| {
            for j in 0..n {
                for k in 0..n {
                    let idx = j * n + k;
                    slab[idx] = f(volume.cell_center(i, j, k), slab[idx]);
                }
            }
        });
    out
}

/// The backward warp of `src` by `disp`: the rest take `src` at the warp's inverse; a cell
/// the warp does not move keeps its value (the inverse of an unmoved point is itself, so
/// this only skips the iteration). Thin parts the sampling tore are joined again
/// ([`reconnect`]).
fn warped(src: &Volume, disp: impl Fn(Vec3) -> Vec3 + Sync) -> Volume {
    let mut out = map_cells(src, |p, d| {
        if disp(p) == Vec3::ZERO {
            d
        } else {
            src.sample(invert_warp(p, &disp))
        }
    });
    reconnect(src, &mut out, disp);
    out
}

/// `p` moved onto the surface of `src` when it lies just outside it (within the truncation
/// band, where the TSDF has a gradient): a few Newton steps along the gradient. Points on
/// or inside the solid, and points too far out to see the surface, stay where they are.
fn onto_surface(src: &Volume, p: Vec3) -> Vec3 {
    let h = src.voxel_size();
    let gradient = |q: Vec3| {
        let d = |e: Vec3| (src.sample(q + e) - src.sample(q - e)) / (2.0 * h);
        Vec3::new(d(Vec3::X * h), d(Vec3::Y * h), d(Vec3::Z * h))
    };
    let mut q = p;
    for _ in 0..4 {
        let v = src.sample(q);
        let g = gradient(q);
        if v <= 0.0 || g.length_squared() < 1e-6 {
            break;
        }
        q -= g * (v / g.length_squared());
    }
    // A step no longer than the distance the TSDF gives (plus a cell) is a step to the surface.
    if src.sample(q) < src.sample(p) && q.distance(p) <= src.sample(p) + h {
        q
    } else {
        p
    }
}

/// Falloff radii a drag's warp tries, as multiples of its smallest ([`DRAG_FALLOFF`]).
const DRAG_RADIUS_STEPS: [f32; 4] = [1.0, 1.5, 2.0, 3.0];

/// A drag's warp of `src` that does not tear it, its handle first moved onto the surface
/// ([`onto_surface`]: a handle picked a little off the shape grabs the surface under it): the smallest falloff radius (of
/// [`DRAG_RADIUS_STEPS`]) whose result has no more 6-connected solid components than `src`
/// (a wider falloff stretches thin parts less); the widest when none holds.
fn drag_without_tearing(src: &Volume, handle: Vec3, target: Vec3) -> Volume {
    let handle = onto_surface(src, handle);
    let before = count_components(src, 0.0);
    let mut last = None;
    for scale in DRAG_RADIUS_STEPS {
        let disp = warp::drag_displacement(handle, target, DRAG_FALLOFF * scale);
        let out = warped(src, disp);
        if count_components(&out, 0.0) <= before {
            return out;
        }
        last = Some(out);
    }
    last.unwrap_or_else(|| src.clone())
}

/// The operations applied to the TSDF geometrically, in order (see the module docs): the
/// edit's exact proposal. Values stay within `±truncation`.
pub fn proposal(tsdf: &Volume, ops: &[Operation], truncation: f32) -> Result<Volume> {
    if ops.is_empty() {
        return Err(Error::Invalid("the edit has no operations".into()));
    }
    let mut volume = tsdf.clone();
    for op in ops {
        let src = volume.clone();
        let sdf = op.region().map(RegionSdf::new);
        let region_sdf = |p: Vec3| sdf.as_ref().map_or(4.0, |s| s.at(p));
        // The part of `src` in the region, seen at `q`.
        let part = |q: Vec3| src.sample(q).max(region_sdf(q));
        // The part alone, where it is (for joining the moved copy's thin parts again).
        let part_here = || map_cells(&src, |p, d| d.max(region_sdf(p)));
        volume = match op {
            Operation::Delete { .. } => map_cells(&src, |p, d| d.max(-region_sdf(p))),
            Operation::Copy { displacement, .. } => {
                let mut out = map_cells(&src, |p, d| d.min(part(p - *displacement)));
                reconnect(&part_here(), &mut out, |_| *displacement);
                out
            }
            Operation::CutPaste { displacement, .. } => {
                let mut out = map_cells(&src, |p, d| {
                    d.max(-region_sdf(p)).min(part(p - *displacement))
                });
                reconnect(&part_here(), &mut out, |_| *displacement);
                out
            }
            Operation::Rotate {
                pivot,
                axis,
                angle_degrees,
                ..
            } => {
                let back = unrotate(*pivot, *axis, *angle_degrees);
                let turn = unrotate(*pivot, *axis, -*angle_degrees);
                let mut out = map_cells(&src, |p, d| d.max(-region_sdf(p)).min(part(back(p))));
                reconnect(&part_here(), &mut out, |p| turn(p) - p);
                out
            }
            Operation::Resize {
                region,
                anchor,
                axis,
                factor,
            } => {
                let bounds = region_bounds(region)
                    .ok_or_else(|| Error::Invalid("resize: the region is empty".into()))?;
                let disp = resize_displacement(bounds, *anchor, *axis, *factor);
                warped(&src, disp)
            }
            Operation::Drag { handle, target } => drag_without_tearing(&src, *handle, *target),
        };
    }
    for v in &mut volume.data {
        *v = v.clamp(-truncation, truncation);
    }
    Ok(volume)
}

/// Maps a point of the edited shape back to the point of the input it came from (`None`
/// outside the part that moved).
pub fn source_point(op: &Operation, p: Vec3) -> Option<Vec3> {
    match op {
        Operation::Copy { displacement, .. } | Operation::CutPaste { displacement, .. } => {
            Some(p - *displacement)
        }
        Operation::Resize {
            anchor,
            axis,
            factor,
            ..
        } => {
            let axis = axis.normalize();
            Some(p + (1.0 / factor - 1.0) * (p - *anchor).dot(axis) * axis)
        }
        Operation::Rotate {
            pivot,
            axis,
            angle_degrees,
            ..
        } => Some(unrotate(*pivot, *axis, *angle_degrees)(p)),
        Operation::Delete { .. } | Operation::Drag { .. } => None,
    }
}

/// True when `p` lies where `op` puts its region (the region moved, scaled or turned).
pub fn in_target(op: &Operation, p: Vec3) -> bool {
    match (op.region(), source_point(op, p)) {
        (Some(region), Some(q)) => region.contains(q),
        _ => false,
    }
}

/// Distance from `p` to the segment `a`-`b`.
fn segment_distance(p: Vec3, a: Vec3, b: Vec3) -> f32 {
    let ab = b - a;
    let t = if ab.length_squared() > 0.0 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(a + t * ab)
}

/// The cells an edit may change: the union over its operations (see the module docs).
#[derive(Clone, Debug)]
pub struct EditZone<'a> {
    ops: &'a [Operation],
}

impl<'a> EditZone<'a> {
    /// The zone of `ops`.
    pub fn new(ops: &'a [Operation]) -> Self {
        Self { ops }
    }

    /// True when world point `p` is in the zone.
    pub fn contains(&self, p: Vec3) -> bool {
        self.ops.iter().any(|op| match op {
            Operation::Drag { handle, target } => {
                segment_distance(p, *handle, *target) <= DRAG_ZONE_RADIUS
            }
            other => other.region().is_some_and(|r| r.contains(p)) || in_target(other, p),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mask_region_has_a_signed_distance_that_grows_away_from_its_cells() {
        let n = 32;
        let grid = Volume::filled(n, 0.0);
        let cells: Vec<bool> = (0..n * n * n)
            .map(|idx| {
                let (i, j, k) = (idx / (n * n), (idx / n) % n, idx % n);
                grid.cell_center(i, j, k).length() <= 0.3
            })
            .collect();
        let region = Region::Mask { n, cells };
        let sdf = RegionSdf::new(&region);
        let h = 2.0 / n as f32;
        assert!(
            sdf.at(Vec3::ZERO) < -0.3 + 2.0 * h,
            "{}",
            sdf.at(Vec3::ZERO)
        );
        for p in [Vec3::new(0.3, 0.0, 0.0), Vec3::new(0.0, -0.3, 0.0)] {
            assert!(sdf.at(p).abs() < 1.5 * h, "{p}: {}", sdf.at(p));
        }
        let far = sdf.at(Vec3::new(0.7, 0.0, 0.0));
        assert!((far - 0.4).abs() < 1.5 * h, "{far}");
        // A delete by that mask cuts a smooth ball out of a solid block: the cut surface lies
        // at the mask's boundary, with distances that grow inside the hole.
        let block = Volume::from_fn(n, |_, _, _| -0.1);
        let out = proposal(&block, &[Operation::Delete { region }], 0.1).expect("delete");
        assert!(out.sample(Vec3::ZERO) >= 0.1 - 1e-6);
        assert!(out.sample(Vec3::new(0.2, 0.0, 0.0)) > 0.05);
        assert!(out.sample(Vec3::new(0.5, 0.0, 0.0)) < 0.0);
    }
}
