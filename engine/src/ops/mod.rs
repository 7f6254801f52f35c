//! Editing operators (DESIGN §4): each turns a user's edit into feature targets — the points
//! Gamma where F is sampled and the values V it should take there — for the coupled
//! optimisation in [`crate::cns`]. Regions are boxes or voxel masks in the canonical frame;
//! all coordinate changes go through [`EditGrid`].
//!
//! - copy: Gamma = the region's F cells shifted by the displacement, V = F0 at the region;
//! - delete: Gamma = the region's cells, V = F0 at an empty place of the same pattern;
//! - resize: Gamma = the cells of the region's bounding box scaled about an anchor along an
//!   axis, V = F0 at the matching point of the unscaled box;
//! - rotate (beyond the paper): Gamma = the region turned about a pivot and axis, V = F0 at
//!   the matching unrotated point;
//! - cut-paste: copy then delete, as one set of targets;
//! - drag: motion supervision and point tracking on F at every step ([`drag`]).
//!
//! [`EditTargets`] joins the operations of one edit into the per-step targets the
//! optimisation ([`crate::cns::CnsSession::optimize_with`]) asks for.

pub mod drag;
pub mod geometry;
pub mod reconnect;
pub mod symmetry;
pub mod warp;

use candle_core::Tensor;
use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

use crate::cns::coords::EditGrid;
use crate::cns::{CnsSession, FeatureTargets, TargetSource, sample_trilinear};
use crate::geometry::Volume;
use crate::{Error, Result};
use drag::DragState;

/// A region of the shape, in the canonical frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Region {
    /// An axis-aligned box.
    Box {
        /// Minimum corner.
        min: Vec3,
        /// Maximum corner.
        max: Vec3,
    },
    /// Cells of an `n^3` grid over [-1, 1]^3 (x-major, like [`Volume`]).
    Mask {
        /// Cells per axis.
        n: usize,
        /// Which cells are in the region.
        cells: Vec<bool>,
    },
}

impl Region {
    /// True when world point `p` is in the region.
    pub fn contains(&self, p: Vec3) -> bool {
        match self {
            Region::Box { min, max } => p.cmpge(*min).all() && p.cmple(*max).all(),
            Region::Mask { n, cells } => {
                let g = ((p + Vec3::ONE) * (*n as f32 / 2.0)).floor();
                if g.min_element() < 0.0 || g.max_element() >= *n as f32 {
                    return false;
                }
                let (i, j, k) = (g.x as usize, g.y as usize, g.z as usize);
                cells.get((i * n + j) * n + k).copied().unwrap_or(false)
            }
        }
    }

    /// The F cells (integer coordinates) whose centres are in the region.
    pub fn feature_cells(&self, grid: &EditGrid) -> Vec<Vec3> {
        let m = grid.feature_cells;
        let mut out = Vec::new();
        for i in 0..m {
            for j in 0..m {
                for k in 0..m {
                    let c = Vec3::new(i as f32, j as f32, k as f32);
                    if self.contains(grid.world_from_feature(c)) {
                        out.push(c);
                    }
                }
            }
        }
        out
    }
}

/// One edit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Operation {
    /// Copy the region by a displacement (world units).
    Copy {
        /// What to copy.
        region: Region,
        /// Where to, relative.
        displacement: Vec3,
    },
    /// Delete the region.
    Delete {
        /// What to delete.
        region: Region,
    },
    /// Scale the region's bounding box about an anchor along an axis.
    Resize {
        /// What to resize.
        region: Region,
        /// Fixed point of the scaling.
        anchor: Vec3,
        /// Direction of the scaling (normalised here).
        axis: Vec3,
        /// Scale factor along the axis (> 0, != 1).
        factor: f32,
    },
    /// Turn the region about a pivot and axis.
    Rotate {
        /// What to rotate.
        region: Region,
        /// Centre of the rotation.
        pivot: Vec3,
        /// Rotation axis (normalised here).
        axis: Vec3,
        /// Angle in degrees (counter-clockwise about the axis).
        angle_degrees: f32,
    },
    /// Move the region: copy it by the displacement and delete it where it was.
    CutPaste {
        /// What to move.
        region: Region,
        /// Where to, relative.
        displacement: Vec3,
    },
    /// Drag a surface point (the handle) to a target point.
    Drag {
        /// The grabbed point.
        handle: Vec3,
        /// Where it should go.
        target: Vec3,
    },
}

impl Operation {
    /// The operator's name as written in a spec's `op` field.
    pub fn name(&self) -> &'static str {
        match self {
            Operation::Copy { .. } => "copy",
            Operation::Delete { .. } => "delete",
            Operation::Resize { .. } => "resize",
            Operation::Rotate { .. } => "rotate",
            Operation::CutPaste { .. } => "cut_paste",
            Operation::Drag { .. } => "drag",
        }
    }

    /// The operators' names, as a spec's `op` field takes them.
    pub const NAMES: [&'static str; 6] =
        ["copy", "delete", "resize", "rotate", "cut_paste", "drag"];

    /// The region the operation edits, if it has one.
    pub fn region(&self) -> Option<&Region> {
        match self {
            Operation::Copy { region, .. }
            | Operation::Delete { region }
            | Operation::Resize { region, .. }
            | Operation::Rotate { region, .. }
            | Operation::CutPaste { region, .. } => Some(region),
            Operation::Drag { .. } => None,
        }
    }
}

/// The finest mask grid a region may use (the editor paints at 128^3; `n^3` of anything much
/// larger would not fit in memory, and `n = 4194304` would wrap `n^3` to 0).
pub const MAX_MASK_GRID: usize = 1024;

fn invalid(msg: impl Into<String>) -> Error {
    Error::Invalid(msg.into())
}

/// Checks an operation before any work: non-empty region inside the grid, meaningful
/// parameters.
pub fn validate(op: &Operation, grid: &EditGrid) -> Result<()> {
    let region = match op {
        Operation::Copy {
            region,
            displacement,
        }
        | Operation::CutPaste {
            region,
            displacement,
        } => {
            if !displacement.is_finite() {
                return Err(invalid(format!(
                    "field `displacement`: {displacement} is not a finite vector"
                )));
            }
            if displacement.length() < 1e-6 {
                return Err(invalid("field `displacement`: the displacement is zero"));
            }
            region
        }
        Operation::Delete { region } => region,
        Operation::Resize {
            region,
            axis,
            factor,
            anchor,
        } => {
            if !(factor.is_finite() && *factor > 0.0) || (factor - 1.0).abs() < 1e-4 {
                return Err(invalid(format!(
                    "field `factor`: resize factor {factor} must be positive and not 1"
                )));
            }
            if !axis.is_finite() || axis.length() < 1e-6 {
                return Err(invalid("field `axis`: resize needs a non-zero axis"));
            }
            if !anchor.is_finite() {
                return Err(invalid("field `anchor`: not a finite point"));
            }
            region
        }
        Operation::Rotate {
            region,
            axis,
            angle_degrees,
            pivot,
        } => {
            if !axis.is_finite() || axis.length() < 1e-6 {
                return Err(invalid("field `axis`: rotate needs a non-zero axis"));
            }
            if !pivot.is_finite() {
                return Err(invalid("field `pivot`: not a finite point"));
            }
            if !angle_degrees.is_finite() || angle_degrees.abs() < 1e-3 {
                return Err(invalid("field `angle_degrees`: the rotation angle is zero"));
            }
            if angle_degrees.abs() >= 360.0 {
                return Err(invalid(format!(
                    "field `angle_degrees`: {angle_degrees} is a whole turn or more; give the \
                     turn between -360 and 360 degrees (this one ends {:.3} degrees round)",
                    f64::from(*angle_degrees).rem_euclid(360.0)
                )));
            }
            region
        }
        Operation::Drag { handle, target } => {
            for (name, p) in [("handle", handle), ("target", target)] {
                let c = grid.feature_from_world(*p);
                if !p.is_finite() || !grid.contains_feature(c) {
                    return Err(invalid(format!(
                        "field `{name}`: {p} is outside the grid (F cell centres span \
                         [{:.3}, {:.3}] per axis)",
                        grid.world_from_feature(Vec3::ZERO).x,
                        grid.world_from_feature(Vec3::splat((grid.feature_cells - 1) as f32))
                            .x
                    )));
                }
            }
            if (grid.feature_from_world(*target) - grid.feature_from_world(*handle)).length() < 0.5
            {
                return Err(invalid(
                    "field `target`: the drag's target is within half an F cell of its handle \
                     (zero displacement)",
                ));
            }
            return Ok(());
        }
    };
    if let Region::Mask { n, cells } = region {
        if *n == 0 || *n > MAX_MASK_GRID {
            return Err(invalid(format!(
                "field `region`: a mask of n = {n} cells per axis (1 to {MAX_MASK_GRID})"
            )));
        }
        if cells.len() != n * n * n {
            return Err(invalid(format!(
                "field `region`: the mask has {} cells, n = {n} needs {}",
                cells.len(),
                n * n * n
            )));
        }
    }
    if region.feature_cells(grid).is_empty() {
        return Err(invalid(
            "field `region`: the region is empty or outside the grid (no F cell centre in it)",
        ));
    }
    Ok(())
}

/// Builds the feature targets of `op` for a shape whose TSDF is `tsdf` (used to find empty
/// space for delete) in the edit `session`.
pub fn targets(
    op: &Operation,
    session: &CnsSession<'_>,
    grid: &EditGrid,
    tsdf: &Volume,
    truncation: f32,
) -> Result<FeatureTargets> {
    mapped(session, target_pairs(op, grid, tsdf, truncation)?)
}

/// The inverse of a rotate operation: a point of the turned part -> the point of the region
/// it came from (the turn about `pivot` and `axis` by `-angle_degrees`).
pub fn unrotate(pivot: Vec3, axis: Vec3, angle_degrees: f32) -> impl Fn(Vec3) -> Vec3 {
    let inverse = Quat::from_axis_angle(axis.normalize(), -angle_degrees.to_radians());
    move |p: Vec3| pivot + inverse * (p - pivot)
}

/// The (target point, source point) pairs of `op` in F-cell coordinates: Gamma, and where
/// F0 is read for V (the operator applied to the grid). Never empty.
pub fn target_pairs(
    op: &Operation,
    grid: &EditGrid,
    tsdf: &Volume,
    truncation: f32,
) -> Result<Vec<(Vec3, Vec3)>> {
    validate(op, grid)?;
    let cell = grid.feature_cell_size();
    let nonempty = |pairs: Vec<(Vec3, Vec3)>, msg: &str| {
        if pairs.is_empty() {
            Err(invalid(msg.to_owned()))
        } else {
            Ok(pairs)
        }
    };
    match op {
        Operation::Copy {
            region,
            displacement,
        } => {
            let source = region.feature_cells(grid);
            let shift = *displacement / cell;
            let pairs: Vec<(Vec3, Vec3)> = source
                .into_iter()
                .map(|s| (s + shift, s))
                .filter(|(t, _)| grid.contains_feature(*t))
                .collect();
            nonempty(pairs, "the copy's target lies outside the grid")
        }
        Operation::Delete { region } => {
            let cells = region.feature_cells(grid);
            let pairs = match empty_offset(&cells, grid, tsdf, truncation) {
                Some(offset) => cells.iter().map(|c| (*c, *c + offset)).collect(),
                // The region is larger than any empty box: each cell takes the values of its
                // nearest empty cell instead (same values, pattern not kept).
                None => nearest_empty(&cells, grid, tsdf, truncation)
                    .ok_or_else(|| invalid("no empty space in the grid to delete with"))?,
            };
            nonempty(pairs, "the region is empty")
        }
        Operation::Resize {
            region,
            anchor,
            axis,
            factor,
        } => {
            let axis = axis.normalize();
            let (lo, hi) = feature_bounds(&region.feature_cells(grid), grid);
            let inside_b = |p: Vec3| p.cmpge(lo).all() && p.cmple(hi).all();
            // Inverse of the scaling: the matching point of B for a point of B'.
            let unscale = |p: Vec3| {
                let d = p - *anchor;
                p + (1.0 / factor - 1.0) * d.dot(axis) * axis
            };
            nonempty(
                resampled(grid, |w| {
                    let u = unscale(w);
                    inside_b(u).then_some(u)
                }),
                "the transformed region lies outside the grid",
            )
        }
        Operation::Rotate {
            region,
            pivot,
            axis,
            angle_degrees,
        } => {
            let back = unrotate(*pivot, *axis, *angle_degrees);
            nonempty(
                resampled(grid, |w| {
                    let u = back(w);
                    region.contains(u).then_some(u)
                }),
                "the transformed region lies outside the grid",
            )
        }
        Operation::CutPaste {
            region,
            displacement,
        } => {
            let mut pairs = target_pairs(
                &Operation::Copy {
                    region: region.clone(),
                    displacement: *displacement,
                },
                grid,
                tsdf,
                truncation,
            )?;
            let delete = target_pairs(
                &Operation::Delete {
                    region: region.clone(),
                },
                grid,
                tsdf,
                truncation,
            )?;
            // Where the pasted part overlaps the cut, the paste wins.
            let key = |p: &Vec3| p.round().as_ivec3().to_array();
            let pasted: Vec<[i32; 3]> = pairs.iter().map(|(t, _)| key(t)).collect();
            pairs.extend(
                delete
                    .into_iter()
                    .filter(|(t, _)| !pasted.contains(&key(t))),
            );
            Ok(pairs)
        }
        Operation::Drag { .. } => Err(invalid(
            "drag has per-step targets: build them with EditTargets",
        )),
    }
}

/// The per-step targets of one edit: the fixed targets of its copy/delete/resize/rotate/
/// cut-paste operations joined into one set, plus each drag's motion supervision.
///
/// Without drags the optimisation's loss rule applies. With drags the edit stops once every
/// tracked point has arrived and the fixed targets' loss (if any) is below the loss rule's
/// fraction of its first value.
pub struct EditTargets {
    fixed: Option<FeatureTargets>,
    /// The fixed targets' (target point, source point) pairs (F cells).
    moves: Vec<(Vec3, Vec3)>,
    drags: Vec<DragState>,
    first_fixed_loss: Option<f32>,
    stop_ratio: f32,
}

impl EditTargets {
    /// Builds the targets of `ops` (validated here) for the shape of `session`; `tsdf` is the
    /// shape's TSDF (delete looks for empty space in it), `drag_tolerance` the arrival
    /// distance of drags in F cells.
    pub fn new(
        ops: &[Operation],
        session: &CnsSession<'_>,
        grid: &EditGrid,
        tsdf: &Volume,
        truncation: f32,
        drag_tolerance: f32,
    ) -> Result<Self> {
        let mut fixed: Vec<FeatureTargets> = Vec::new();
        let mut moves = Vec::new();
        let mut drags = Vec::new();
        for op in ops {
            match op {
                Operation::Drag { handle, target } => {
                    validate(op, grid)?;
                    drags.push(DragState::new(
                        grid.feature_from_world(*handle),
                        grid.feature_from_world(*target),
                        session.f0(),
                        drag_tolerance,
                    )?);
                }
                other => {
                    let pairs = target_pairs(other, grid, tsdf, truncation)?;
                    moves.extend(pairs.iter().copied());
                    fixed.push(mapped(session, pairs)?);
                }
            }
        }
        let fixed = match fixed.len() {
            0 => None,
            1 => fixed.pop(),
            _ => {
                let c = |e: candle_core::Error| Error::from_candle("joining targets", e);
                let values: Vec<&Tensor> = fixed.iter().map(|f| &f.values).collect();
                let values = Tensor::cat(&values, 1).map_err(c)?;
                let points = fixed
                    .iter()
                    .flat_map(|f| f.points.iter().copied())
                    .collect();
                Some(FeatureTargets { points, values })
            }
        };
        if fixed.is_none() && drags.is_empty() {
            return Err(invalid("the edit has no operations"));
        }
        Ok(Self {
            fixed,
            moves,
            drags,
            first_fixed_loss: None,
            stop_ratio: session.config().stop_ratio,
        })
    }

    /// The tracked point of each drag (F cells), in the order of the operations.
    pub fn drag_points(&self) -> Vec<Vec3> {
        self.drags.iter().map(DragState::point).collect()
    }

    /// Where the edit acts (F cells), each point with a reach: the fixed targets' points
    /// with `radius`, and each drag's path from its point to its target with the point
    /// tracking radius r2 (the tracked point moves within it).
    pub fn support(&self, radius: f32) -> Vec<(Vec3, f32)> {
        let mut out: Vec<(Vec3, f32)> = self
            .fixed
            .iter()
            .flat_map(|f| f.points.iter().map(|&p| (p, radius)))
            .collect();
        for d in &self.drags {
            out.extend(d.path().into_iter().map(|p| (p, drag::R2.max(radius))));
        }
        out
    }

    /// The (target point, source point) pairs of the fixed targets (F cells): where each
    /// target's values come from.
    pub fn moves(&self) -> &[(Vec3, Vec3)] {
        &self.moves
    }

    /// The fixed targets, if the edit has any.
    pub fn fixed(&self) -> Option<&FeatureTargets> {
        self.fixed.as_ref()
    }
}

impl TargetSource for EditTargets {
    fn targets(&mut self, _step: usize, features: &Tensor) -> Result<Option<FeatureTargets>> {
        if self.drags.is_empty() {
            return Ok(self.fixed.clone());
        }
        for d in &mut self.drags {
            d.track(features)?;
        }
        let fixed_done = match &self.fixed {
            None => true,
            Some(f) => {
                let c = |e: candle_core::Error| Error::from_candle("edit loss", e);
                let loss = (sample_trilinear(features, &f.points).map_err(c)? - &f.values)
                    .and_then(|d| d.abs())
                    .and_then(|d| d.mean_all())
                    .and_then(|d| d.to_scalar::<f32>())
                    .map_err(c)?;
                let first = *self.first_fixed_loss.get_or_insert(loss);
                loss < self.stop_ratio * first
            }
        };
        if fixed_done && self.drags.iter().all(DragState::arrived) {
            return Ok(None);
        }
        let c = |e: candle_core::Error| Error::from_candle("joining targets", e);
        let mut points = Vec::new();
        let mut values = Vec::new();
        if let Some(f) = &self.fixed {
            points.extend_from_slice(&f.points);
            values.push(f.values.clone());
        }
        for d in &self.drags {
            let s = d.supervision(features)?;
            points.extend(s.points);
            values.push(s.values);
        }
        let values = Tensor::cat(&values, 1).map_err(c)?;
        Ok(Some(FeatureTargets { points, values }))
    }

    fn loss_rule(&self) -> bool {
        self.drags.is_empty()
    }
}

/// Targets from (target point, source point) pairs in F-cell coordinates: V = F0 at sources.
fn mapped(session: &CnsSession<'_>, pairs: Vec<(Vec3, Vec3)>) -> Result<FeatureTargets> {
    let (points, sources): (Vec<Vec3>, Vec<Vec3>) = pairs.into_iter().unzip();
    Ok(FeatureTargets {
        values: session.f0_at(&sources)?,
        points,
    })
}

/// The pairs (F cell, its source) over every F cell whose world centre `w` maps to a source
/// `Some(u)` (world).
fn resampled(grid: &EditGrid, source_of: impl Fn(Vec3) -> Option<Vec3>) -> Vec<(Vec3, Vec3)> {
    let m = grid.feature_cells;
    let mut pairs = Vec::new();
    for i in 0..m {
        for j in 0..m {
            for k in 0..m {
                let c = Vec3::new(i as f32, j as f32, k as f32);
                if let Some(u) = source_of(grid.world_from_feature(c)) {
                    pairs.push((c, grid.feature_from_world(u)));
                }
            }
        }
    }
    pairs
}

/// World bounds of F cells (their full extent, not just the centres).
fn feature_bounds(cells: &[Vec3], grid: &EditGrid) -> (Vec3, Vec3) {
    let half = Vec3::splat(0.5);
    let lo = cells
        .iter()
        .fold(Vec3::splat(f32::INFINITY), |a, c| a.min(*c))
        - half;
    let hi = cells
        .iter()
        .fold(Vec3::splat(f32::NEG_INFINITY), |a, c| a.max(*c))
        + half;
    (grid.world_from_feature(lo), grid.world_from_feature(hi))
}

/// Pairs each cell with its nearest empty F cell (TSDF saturated outside at its centre).
fn nearest_empty(
    cells: &[Vec3],
    grid: &EditGrid,
    tsdf: &Volume,
    truncation: f32,
) -> Option<Vec<(Vec3, Vec3)>> {
    let m = grid.feature_cells;
    let mut empty = Vec::new();
    for i in 0..m {
        for j in 0..m {
            for k in 0..m {
                let c = Vec3::new(i as f32, j as f32, k as f32);
                if tsdf.sample(grid.world_from_feature(c)) >= 0.99 * truncation {
                    empty.push(c);
                }
            }
        }
    }
    cells
        .iter()
        .map(|c| {
            let e = empty
                .iter()
                .min_by(|a, b| a.distance_squared(*c).total_cmp(&b.distance_squared(*c)))?;
            Some((*c, *e))
        })
        .collect()
}

/// The smallest integer F-cell offset that moves every cell of `cells` to empty space (the
/// TSDF saturated outside at the cell centre), if any.
fn empty_offset(cells: &[Vec3], grid: &EditGrid, tsdf: &Volume, truncation: f32) -> Option<Vec3> {
    let m = grid.feature_cells as i32;
    let empty = |c: Vec3| {
        grid.contains_feature(c) && tsdf.sample(grid.world_from_feature(c)) >= 0.99 * truncation
    };
    let mut best: Option<(f32, Vec3)> = None;
    for dx in -m..m {
        for dy in -m..m {
            for dz in -m..m {
                let d = Vec3::new(dx as f32, dy as f32, dz as f32);
                let len = d.length_squared();
                if best.is_some_and(|(b, _)| len >= b) {
                    continue;
                }
                if cells.iter().all(|c| empty(*c + d)) {
                    best = Some((len, d));
                }
            }
        }
    }
    best.map(|(_, d)| d)
}

#[cfg(test)]
mod tests;
