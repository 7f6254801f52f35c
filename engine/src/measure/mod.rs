//! Measurements of shapes, one definition of each: when a TSDF cell counts as occupied
//! ([`occupied`]), the occupancy IoU of two volumes ([`iou`], [`iou_where`],
//! [`iou_where_index`], [`iou_mapped`]), surface samples and the Chamfer distance ([`surface`]), a region's
//! occupancy, axis and extent ([`region`]), a solid's thin parts ([`thickness`]), and how an edit turned out by DESIGN §7
//! ([`edit_quality`]: matching, preservation, symmetry, joins, plausibility), and how generated
//! shapes compare with real ones ([`samples`]: MMD, coverage, 1-NNA). The tests, the
//! benchmarks, `eval`, `eval-recon` and the composite's zone check all measure through here.

pub mod edit_quality;
pub mod region;
pub mod samples;
pub mod surface;
pub mod thickness;

use glam::Vec3;

use crate::geometry::Volume;

/// Values within this distance of zero count as outside in [`occupied`].
///
/// TSDFs of binvox solids resampled at half the solid's resolution hold many samples that are
/// exactly zero (the cell centre falls half-way between an occupied and an empty voxel centre,
/// on the surface); a lossless decode returns them as `±1e-7`, which a plain `v < 0` test would
/// count as inside about half of the time.
pub const SURFACE_TOLERANCE: f32 = 1e-5;

/// Whether a TSDF value counts as occupied: below `-SURFACE_TOLERANCE`.
#[inline]
pub fn occupied(v: f32) -> bool {
    v < -SURFACE_TOLERANCE
}

/// Occupancy IoU of two volumes over the cells whose flat index satisfies `keep`: 1 when
/// neither is occupied there, 0 when their sizes differ.
pub fn iou_where_index(a: &Volume, b: &Volume, mut keep: impl FnMut(usize) -> bool) -> f64 {
    if a.n != b.n || a.data.len() != b.data.len() {
        return 0.0;
    }
    let (mut inter, mut union) = (0usize, 0usize);
    for (idx, (&x, &y)) in a.data.iter().zip(&b.data).enumerate() {
        if !keep(idx) {
            continue;
        }
        let (x, y) = (occupied(x), occupied(y));
        inter += usize::from(x && y);
        union += usize::from(x || y);
    }
    ratio(inter, union)
}

/// Occupancy IoU of two lists of TSDF values, pair by pair (1 when neither has an occupied
/// value): the volumes' IoU for values gathered elsewhere, e.g. a decode sampled at some cells.
pub fn iou_values(a: &[f32], b: &[f32]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (occupied(x), occupied(y));
        inter += usize::from(x && y);
        union += usize::from(x || y);
    }
    ratio(inter, union)
}

/// Occupancy IoU of `result` over the cells whose centres `p` satisfy `keep` against `input`
/// sampled at `map(p)` (trilinear sampling of the input): how a moved or turned part matches
/// where it came from.
pub fn iou_mapped(
    result: &Volume,
    input: &Volume,
    keep: impl Fn(Vec3) -> bool,
    map: impl Fn(Vec3) -> Vec3,
) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (idx, &v) in result.data.iter().enumerate() {
        let p = result.center_of_index(idx);
        if !keep(p) {
            continue;
        }
        let (x, y) = (occupied(v), occupied(input.sample(map(p))));
        inter += usize::from(x && y);
        union += usize::from(x || y);
    }
    ratio(inter, union)
}

/// Intersection over union from the counts; 1 when the union is empty.
fn ratio(inter: usize, union: usize) -> f64 {
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Occupancy IoU of `a` and `b` over the cells whose centres satisfy `keep`.
pub fn iou_where(a: &Volume, b: &Volume, mut keep: impl FnMut(Vec3) -> bool) -> f64 {
    iou_where_index(a, b, |idx| keep(a.center_of_index(idx)))
}

/// Occupancy IoU of `a` and `b` over every cell.
pub fn iou(a: &Volume, b: &Volume) -> f64 {
    if a.n != b.n || a.data.len() != b.data.len() {
        return 0.0;
    }
    iou_values(&a.data, &b.data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_occupancy_test_and_one_iou() {
        assert!(occupied(-0.01) && !occupied(0.0) && !occupied(-1e-7) && !occupied(0.5));
        let a = Volume::from_fn(4, |i, _, _| if i < 2 { -0.1 } else { 0.1 });
        let b = Volume::from_fn(4, |i, _, _| if i < 1 { -0.1 } else { 0.1 });
        assert_eq!(iou(&a, &a), 1.0);
        assert!((iou(&a, &b) - 0.5).abs() < 1e-12);
        // Near-zero values (a lossless decode of an exact surface sample) are outside.
        let c = Volume::from_fn(4, |i, _, _| if i < 2 { -0.1 } else { -1e-7 });
        assert_eq!(iou(&a, &c), 1.0);
        assert_eq!(
            iou_where(&a, &b, |p| p.x > 0.0),
            1.0,
            "neither occupied there"
        );
        assert_eq!(iou(&a, &Volume::filled(8, -1.0)), 0.0, "sizes differ");
    }
}
