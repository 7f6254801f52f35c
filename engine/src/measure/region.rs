//! Measures of a region of a TSDF over [-1, 1]^3 (occupancy by [`occupied`]): the occupied
//! cells inside it, IoU outside it or of a shifted copy, its principal axis and extent. Used
//! by the tests, the edit benchmark and the x_t study.

use glam::{Mat3, Vec3};

use super::{iou_mapped, iou_where, occupied};
use crate::geometry::Volume;
use crate::ops::Region;

/// Cells of `volume` whose centres satisfy `keep`, as `(centre, inside)` pairs.
fn cells(volume: &Volume, mut keep: impl FnMut(Vec3) -> bool) -> Vec<(Vec3, bool)> {
    let n = volume.n;
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = volume.cell_center(i, j, k);
                if keep(p) {
                    out.push((p, occupied(volume.get(i, j, k))));
                }
            }
        }
    }
    out
}

/// Number of occupied cells of `volume` whose centres lie in `region`.
pub fn occupied_in(volume: &Volume, region: &Region) -> usize {
    cells(volume, |p| region.contains(p))
        .iter()
        .filter(|(_, inside)| *inside)
        .count()
}

/// Occupancy IoU of `a` and `b` outside `region`.
pub fn iou_outside(a: &Volume, b: &Volume, region: &Region) -> f64 {
    iou_where(a, b, |p| !region.contains(p))
}

/// Occupancy IoU of `a` inside `target` with `b` inside `source` shifted by `shift` (a copy's
/// match): cell `p` of `a` against the point `p - shift` of `b` (nearest cell).
pub fn iou_shifted(a: &Volume, target: &Region, b: &Volume, shift: Vec3) -> f64 {
    iou_mapped(a, b, |p| target.contains(p), |p| p - shift)
}

/// Centroid and unit principal axis (largest variance) of the occupied cells in `region`, or
/// `None` when fewer than two are occupied.
pub fn principal_axis(volume: &Volume, region: &Region) -> Option<(Vec3, Vec3)> {
    let pts: Vec<Vec3> = cells(volume, |p| region.contains(p))
        .into_iter()
        .filter_map(|(p, inside)| inside.then_some(p))
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let mean = pts.iter().copied().sum::<Vec3>() / pts.len() as f32;
    let mut cov = Mat3::ZERO;
    for p in &pts {
        let d = *p - mean;
        cov += Mat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    cov *= 1.0 / pts.len() as f32;
    // Power iteration from the coordinate axis of largest variance.
    let diag = Vec3::new(cov.x_axis.x, cov.y_axis.y, cov.z_axis.z);
    let mut v = if diag.x >= diag.y && diag.x >= diag.z {
        Vec3::X
    } else if diag.y >= diag.z {
        Vec3::Y
    } else {
        Vec3::Z
    };
    for _ in 0..100 {
        let w = cov * v;
        if w.length() < 1e-12 {
            break;
        }
        v = w.normalize();
    }
    Some((mean, v))
}

/// Extent (max - min of cell centres, plus one cell) of the occupied cells in `region` along
/// the unit `axis`, or `None` when none is occupied.
pub fn extent_along(volume: &Volume, region: &Region, axis: Vec3) -> Option<f32> {
    let axis = axis.normalize();
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for (p, inside) in cells(volume, |p| region.contains(p)) {
        if inside {
            lo = lo.min(p.dot(axis));
            hi = hi.max(p.dot(axis));
        }
    }
    (hi >= lo).then(|| hi - lo + volume.voxel_size())
}

/// Angle in degrees between two lines (axes without orientation).
pub fn line_angle_degrees(a: Vec3, b: Vec3) -> f32 {
    a.normalize()
        .dot(b.normalize())
        .abs()
        .clamp(0.0, 1.0)
        .acos()
        .to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::primitives::cuboid_sdf;

    fn bar(min: Vec3, max: Vec3) -> Volume {
        let proto = Volume::filled(32, 0.0);
        Volume::from_fn(32, |i, j, k| {
            cuboid_sdf(proto.cell_center(i, j, k), min, max)
        })
    }

    #[test]
    fn measures_a_bar() {
        let a = bar(Vec3::new(-0.5, -0.1, -0.1), Vec3::new(0.5, 0.1, 0.1));
        let all = Region::Box {
            min: Vec3::splat(-1.0),
            max: Vec3::splat(1.0),
        };
        let (c, axis) = principal_axis(&a, &all).expect("occupied");
        assert!(c.length() < 0.05, "{c}");
        assert!(line_angle_degrees(axis, Vec3::X) < 1.0, "{axis}");
        let e = extent_along(&a, &all, Vec3::X).expect("extent");
        assert!((e - 1.0).abs() < 0.07, "{e}");
        let left = Region::Box {
            min: Vec3::splat(-1.0),
            max: Vec3::new(0.0, 1.0, 1.0),
        };
        let shifted = bar(Vec3::new(-0.3, -0.1, -0.1), Vec3::new(0.7, 0.1, 0.1));
        assert!(iou_where(&a, &a, |_| true) == 1.0);
        assert!(iou_outside(&a, &shifted, &left) < 0.9);
        let right = Region::Box {
            min: Vec3::new(-0.3, -1.0, -1.0),
            max: Vec3::new(0.7, 1.0, 1.0),
        };
        assert!(iou_shifted(&shifted, &right, &a, Vec3::new(0.2, 0.0, 0.0)) > 0.95);
        assert!(
            occupied_in(&a, &left) > 0 && occupied_in(&shifted, &left) < occupied_in(&a, &left)
        );
        assert!((line_angle_degrees(Vec3::X, Vec3::new(1.0, 1.0, 0.0)) - 45.0).abs() < 1e-3);
    }
}
