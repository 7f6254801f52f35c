//! How an edit turned out, on geometry (DESIGN §7): matching per operator, preservation
//! outside the edited zone, symmetry, plausibility.
//!
//! Occupancy is the measurement module's ([`occupied`]: exact zeros on the surface of
//! resampled binvox solids count as outside, as in `eval-recon`). Matching is always measured
//! against the *input* (the exact TSDF of the dataset shape):
//!
//! - delete: the fraction of the region's occupied cells still occupied (0 is perfect);
//! - copy (and the paste of cut-paste): occupancy IoU of the shifted region in the result with
//!   the source region of the input (1 is perfect);
//! - resize: relative error of the extent ratio along the axis, `|e_out / e_in - f| / f`;
//! - drag: distance from the target to the result's nearest occupied cell centre;
//! - rotate: the angle about the axis whose rotation of the input's region best matches the
//!   result (IoU, searched in 1 degree steps), minus the requested angle, in degrees.
//!
//! The edited zone ([`EditZone`], defined with the operators' geometry in
//! [`crate::ops::geometry`]) is every cell an operation may change. Preservation is occupancy
//! IoU and Chamfer distance outside it.

use glam::{Quat, Vec3};

use super::surface::{surface_samples, volume_chamfer};
use super::{iou_mapped, iou_where, iou_where_index, occupied};
use crate::data::representation::mirror_x;
use crate::diffusion::SeededRng;
use crate::geometry::components::count_components;
use crate::geometry::{Volume, marching_cubes};
use crate::ops::geometry::{EditZone, in_target};
use crate::ops::symmetry::MirrorAxis;
use crate::ops::{Operation, Region};

/// Occupied cells of `volume` whose centres satisfy `keep`.
fn count_where(volume: &Volume, keep: impl Fn(Vec3) -> bool) -> usize {
    let n = volume.n;
    let mut count = 0;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if occupied(volume.get(i, j, k)) && keep(volume.cell_center(i, j, k)) {
                    count += 1;
                }
            }
        }
    }
    count
}

/// Fraction of the input's occupied cells in `region` that are still occupied in `result`
/// (cells of `except` excluded; `None` when the input has none there).
pub fn occupancy_left(
    input: &Volume,
    result: &Volume,
    region: &Region,
    except: impl Fn(Vec3) -> bool,
) -> Option<f64> {
    let keep = |p: Vec3| region.contains(p) && !except(p);
    let before = count_where(input, keep);
    (before > 0).then(|| count_where(result, keep) as f64 / before as f64)
}

/// Extent (max - min of occupied cell centres plus one cell) along `axis` of the cells where
/// `keep` holds, or `None` when none is occupied.
pub fn extent_where(volume: &Volume, axis: Vec3, keep: impl Fn(Vec3) -> bool) -> Option<f32> {
    let axis = axis.normalize();
    let n = volume.n;
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = volume.cell_center(i, j, k);
                if occupied(volume.get(i, j, k)) && keep(p) {
                    lo = lo.min(p.dot(axis));
                    hi = hi.max(p.dot(axis));
                }
            }
        }
    }
    (hi >= lo).then(|| hi - lo + volume.voxel_size())
}

/// Distance from `point` to the nearest occupied cell centre of `volume` (0 inside; `None`
/// when nothing is occupied).
pub fn distance_to_shape(volume: &Volume, point: Vec3) -> Option<f32> {
    let n = volume.n;
    let mut best = f32::INFINITY;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if occupied(volume.get(i, j, k)) {
                    best = best.min(volume.cell_center(i, j, k).distance(point));
                }
            }
        }
    }
    best.is_finite()
        .then(|| (best - 0.5 * volume.voxel_size()).max(0.0))
}

/// Matching scores of one edit; each is `None` when the case has no such operation (or it
/// cannot be measured, e.g. an empty region).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Matching {
    /// delete / cut-paste source: fraction of the region's occupancy left (lower is better).
    pub delete_left: Option<f64>,
    /// copy / cut-paste target: IoU of the shifted region with the source (higher is better).
    pub copy_iou: Option<f64>,
    /// resize: relative error of the extent ratio (lower is better).
    pub resize_error: Option<f64>,
    /// drag: distance of the target to the result's surface (lower is better).
    pub drag_distance: Option<f64>,
    /// rotate: absolute angle error in degrees (lower is better).
    pub rotate_error: Option<f64>,
}

/// Mean of the present values (for cases with several operations of a kind).
fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Largest angle (degrees) the rotation search tries on either side.
const ROTATE_SEARCH_DEGREES: i32 = 60;

/// The rotation angle (degrees, 1 degree steps in ±[`ROTATE_SEARCH_DEGREES`]) about the
/// operation's pivot and axis that maps the input's region best onto the result (IoU over the
/// union of the region turned by every tried angle).
fn recovered_angle(
    input: &Volume,
    result: &Volume,
    region: &Region,
    pivot: Vec3,
    axis: Vec3,
) -> f64 {
    let axis = axis.normalize();
    let turned =
        |deg: f32, p: Vec3| pivot + Quat::from_axis_angle(axis, -deg.to_radians()) * (p - pivot);
    let mut best = (f64::NEG_INFINITY, 0.0);
    for deg in -ROTATE_SEARCH_DEGREES..=ROTATE_SEARCH_DEGREES {
        let deg = deg as f32;
        let iou = iou_mapped(
            result,
            input,
            |p| region.contains(turned(deg, p)),
            |p| turned(deg, p),
        );
        if iou > best.0 {
            best = (iou, f64::from(deg));
        }
    }
    best.1
}

/// Matching of `result` to the request `ops` on `input`.
pub fn matching(input: &Volume, result: &Volume, ops: &[Operation]) -> Matching {
    let (mut delete, mut copy, mut resize, mut drag, mut rotate) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for op in ops {
        match op {
            Operation::Delete { region } => {
                delete.extend(occupancy_left(input, result, region, |_| false));
            }
            Operation::Copy {
                region,
                displacement,
            }
            | Operation::CutPaste {
                region,
                displacement,
            } => {
                copy.push(iou_mapped(
                    result,
                    input,
                    |p| region.contains(p - *displacement),
                    |p| p - *displacement,
                ));
                if matches!(op, Operation::CutPaste { .. }) {
                    delete.extend(occupancy_left(input, result, region, |p| {
                        region.contains(p - *displacement)
                    }));
                }
            }
            Operation::Resize {
                region,
                axis,
                factor,
                ..
            } => {
                let before = extent_where(input, *axis, |p| region.contains(p));
                let after = extent_where(result, *axis, |p| region.contains(p) || in_target(op, p));
                if let (Some(b), Some(a)) = (before, after) {
                    let f = f64::from(*factor);
                    resize.push((f64::from(a / b) - f).abs() / f);
                }
            }
            Operation::Rotate {
                region,
                pivot,
                axis,
                angle_degrees,
            } => {
                let got = recovered_angle(input, result, region, *pivot, *axis);
                rotate.push((got - f64::from(*angle_degrees)).abs());
            }
            Operation::Drag { target, .. } => {
                drag.extend(distance_to_shape(result, *target).map(f64::from));
            }
        }
    }
    Matching {
        delete_left: mean(&delete),
        copy_iou: mean(&copy),
        resize_error: mean(&resize),
        drag_distance: mean(&drag),
        rotate_error: mean(&rotate),
    }
}

/// `volume` with every cell of `zone` set to `empty` (outside), for measures that must ignore
/// the edited part.
pub fn masked(volume: &Volume, zone: &EditZone<'_>, empty: f32) -> Volume {
    let mut out = volume.clone();
    let n = volume.n;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if zone.contains(volume.cell_center(i, j, k)) {
                    out.set(i, j, k, empty);
                }
            }
        }
    }
    out
}

/// How much of the shape outside the edited zone stayed: occupancy IoU and Chamfer distance of
/// the parts outside the zone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Preservation {
    /// Occupancy IoU outside the zone.
    pub iou: f64,
    /// Chamfer distance between the surfaces outside the zone (`None` if one is empty).
    pub chamfer: Option<f64>,
}

/// Preservation of `reference` in `result` outside the zone of `ops`; `truncation` is the
/// empty-space value, `samples` the Chamfer samples per surface.
pub fn preservation(
    reference: &Volume,
    result: &Volume,
    ops: &[Operation],
    truncation: f32,
    samples: usize,
) -> Preservation {
    let zone = EditZone::new(ops);
    let a = masked(reference, &zone, truncation);
    let b = masked(result, &zone, truncation);
    Preservation {
        iou: iou_where(reference, result, |p| !zone.contains(p)),
        chamfer: volume_chamfer(&a, &b, samples, 0),
    }
}

/// Mirror symmetry of a shape in x: occupancy IoU of the volume with its mirror image.
pub fn mirror_iou(volume: &Volume) -> f64 {
    iou_where(volume, &mirror_x(volume), |_| true)
}

/// Mirror symmetry about `axis`'s plane through the canonical origin: occupancy IoU of the
/// volume with its reflection.
pub fn mirror_iou_about(volume: &Volume, axis: MirrorAxis) -> f64 {
    iou_where(volume, &volume.mirrored(axis.index()), |_| true)
}

/// The axis plane the shape is most symmetric about, with its mirror IoU (x first on a tie:
/// benches and chairs are left-right symmetric).
pub fn mirror_plane(volume: &Volume) -> (MirrorAxis, f64) {
    MirrorAxis::ALL
        .into_iter()
        .map(|a| (a, mirror_iou_about(volume, a)))
        .fold((MirrorAxis::X, f64::NEG_INFINITY), |best, c| {
            if c.1 > best.1 { c } else { best }
        })
}

/// The mirror IoU at and above which the editor turns Symmetric mode on for a shape (the
/// issue's figure: benches and chairs of the data sets measure 0.95 and more in x).
pub const SYMMETRIC_IOU: f64 = 0.9;

/// Symmetry error of an edit: how much mirror IoU the result lost against the input (0: as
/// symmetric as before; negative: more symmetric).
pub fn symmetry_error(input: &Volume, result: &Volume) -> f64 {
    mirror_iou(input) - mirror_iou(result)
}

/// Surface samples of a TSDF's zero level set (seeded), for plausibility.
pub fn shape_samples(volume: &Volume, samples: usize, seed: u64) -> Vec<Vec3> {
    let mesh = marching_cubes::extract(volume, 0.0);
    let mut rng = SeededRng::new(seed);
    surface_samples(&mesh, samples, &mut rng)
}

/// Symmetric Chamfer distance of two point sets (mean nearest distance both ways; `None` if
/// either is empty).
pub fn point_chamfer(a: &[Vec3], b: &[Vec3]) -> Option<f64> {
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let one_way = |from: &[Vec3], to: &[Vec3]| {
        from.iter()
            .map(|p| {
                f64::from(
                    to.iter()
                        .map(|q| p.distance_squared(*q))
                        .fold(f32::INFINITY, f32::min)
                        .sqrt(),
                )
            })
            .sum::<f64>()
            / from.len() as f64
    };
    Some(one_way(a, b) + one_way(b, a))
}

/// How an edit's result joins the shape: its solid's connected components, and the seam
/// where the model's change meets the untouched input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Joins {
    /// 6-connected solid components of the input.
    pub input_components: usize,
    /// Of the result.
    pub components: usize,
    /// Occupancy IoU with the input outside the composite zone (the cells where the edit's
    /// proposal changes nothing and that lie out of the edited zone and its seam band).
    pub keep_iou_outside: f64,
    /// Whether every cell outside that zone holds the input's value bit for bit.
    pub outside_exact: bool,
    /// Mean normal jump (`1 - cos` between neighbouring surface cells' normals) of the result
    /// in the seam band, or `None` when the band holds no surface.
    pub seam_jump: Option<f64>,
    /// The same measure over the whole input surface: the shape's own roughness.
    pub input_jump: Option<f64>,
}

/// Mean normal jump of `volume`'s surface cells (`|d| < one cell`) for which `keep(index)`
/// holds: `1 - n_a . n_b` over face-neighbouring surface cell pairs, normals from central
/// differences.
pub fn normal_jump(volume: &Volume, keep: impl Fn(usize) -> bool) -> Option<f64> {
    let n = volume.n;
    let h = volume.voxel_size();
    let surface = |i: usize, j: usize, k: usize| volume.get(i, j, k).abs() < h;
    let normal = |i: usize, j: usize, k: usize| {
        let g = Vec3::new(
            volume.get(i + 1, j, k) - volume.get(i - 1, j, k),
            volume.get(i, j + 1, k) - volume.get(i, j - 1, k),
            volume.get(i, j, k + 1) - volume.get(i, j, k - 1),
        );
        (g.length() > 1e-9).then(|| g.normalize())
    };
    let (mut sum, mut count) = (0.0f64, 0usize);
    for i in 1..n.saturating_sub(2) {
        for j in 1..n.saturating_sub(2) {
            for k in 1..n.saturating_sub(2) {
                if !surface(i, j, k) || !keep(volume.index(i, j, k)) {
                    continue;
                }
                let Some(a) = normal(i, j, k) else { continue };
                for (x, y, z) in [(i + 1, j, k), (i, j + 1, k), (i, j, k + 1)] {
                    if surface(x, y, z)
                        && let Some(b) = normal(x, y, z)
                    {
                        sum += f64::from(1.0 - a.dot(b));
                        count += 1;
                    }
                }
            }
        }
    }
    (count > 0).then(|| sum / count as f64)
}

/// What [`joins`] measures every method of one case against, computed once per case: the
/// composite zone of the edit's proposal and the input's own components and roughness.
pub struct CaseZone<'a> {
    input: &'a Volume,
    weight: Vec<f32>,
    input_components: usize,
    input_jump: Option<f64>,
}

impl<'a> CaseZone<'a> {
    /// The zone of an edit `ops` of `input` whose proposal is `proposal`, with a seam band
    /// of `seam_band`.
    pub fn new(input: &'a Volume, proposal: &Volume, ops: &[Operation], seam_band: f32) -> Self {
        Self {
            input,
            weight: crate::edit::composite::zone_weight(input, proposal, ops, seam_band),
            input_components: count_components(input, 0.0),
            input_jump: normal_jump(input, |_| true),
        }
    }
}

/// [`Joins`] of `result` (resampled to the input's resolution) in the case's `zone`.
pub fn joins(zone: &CaseZone<'_>, result: &Volume) -> Joins {
    let (input, w) = (zone.input, &zone.weight);
    let result = result.resampled(input.n);
    let outside = |idx: usize| w[idx] == 0.0;
    let exact = input
        .data
        .iter()
        .zip(&result.data)
        .enumerate()
        .all(|(idx, (a, b))| !outside(idx) || a.to_bits() == b.to_bits());
    Joins {
        input_components: zone.input_components,
        components: count_components(&result, 0.0),
        keep_iou_outside: iou_where_index(input, &result, outside),
        outside_exact: exact,
        seam_jump: normal_jump(&result, |idx| w[idx] > 0.0 && w[idx] < 1.0),
        input_jump: zone.input_jump,
    }
}

/// Plausibility of a set of edited shapes against real shapes (both as surface samples).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plausibility {
    /// Minimum matching distance: mean over the edited shapes of the Chamfer distance to the
    /// nearest real shape other than the edit's own input (lower is better).
    pub mmd: f64,
    /// 1-NN accuracy (leave-one-out, Chamfer) of telling edited from real shapes, edits of
    /// the same input left out of each other's neighbours; 0.5 means indistinguishable (for
    /// sets of equal size). `None` when no real shape is left over
    /// (every loaded one is an edit's input).
    pub nna: Option<f64>,
    /// Edited shapes counted.
    pub edited: usize,
    /// Real shapes counted in the 1-NN test.
    pub real: usize,
}

/// Plausibility of `edited` (samples, and the index in `real` of each one's input, if any)
/// against `real`. The 1-NN test uses the real shapes that are no edit's input, at most as
/// many as there are edited shapes. `None` when either side is empty.
pub fn plausibility(
    edited: &[(Vec<Vec3>, Option<usize>)],
    real: &[Vec<Vec3>],
) -> Option<Plausibility> {
    let edited: Vec<&(Vec<Vec3>, Option<usize>)> =
        edited.iter().filter(|(s, _)| !s.is_empty()).collect();
    if edited.is_empty() || real.is_empty() {
        return None;
    }
    // MMD: nearest real shape, the edit's own input left out.
    let mut sum = 0.0;
    let mut counted = 0usize;
    for (samples, own) in &edited {
        let best = real
            .iter()
            .enumerate()
            .filter(|(i, _)| Some(*i) != *own)
            .filter_map(|(_, r)| point_chamfer(samples, r))
            .fold(f64::INFINITY, f64::min);
        if best.is_finite() {
            sum += best;
            counted += 1;
        }
    }
    if counted == 0 {
        return None;
    }
    let inputs: Vec<usize> = edited.iter().filter_map(|(_, own)| *own).collect();
    let reference: Vec<&Vec<Vec3>> = real
        .iter()
        .enumerate()
        .filter(|(i, r)| !inputs.contains(i) && !r.is_empty())
        .map(|(_, r)| r)
        .take(edited.len())
        .collect();
    if reference.is_empty() {
        return Some(Plausibility {
            mmd: sum / counted as f64,
            nna: None,
            edited: edited.len(),
            real: 0,
        });
    }
    // Leave-one-out 1-NN over edited (label false) and reference (label true) shapes. Edits of
    // the same input are left out of each other's neighbours: they would find each other.
    let pool: Vec<(&[Vec3], bool, Option<usize>)> = edited
        .iter()
        .map(|(s, own)| (s.as_slice(), false, *own))
        .chain(reference.iter().map(|r| (r.as_slice(), true, None)))
        .collect();
    let mut correct = 0usize;
    for (i, (a, label, own)) in pool.iter().enumerate() {
        let nearest = pool
            .iter()
            .enumerate()
            .filter(|(j, (_, _, other))| *j != i && (own.is_none() || other != own))
            .filter_map(|(_, (b, l, _))| point_chamfer(a, b).map(|d| (d, *l)))
            .min_by(|x, y| x.0.total_cmp(&y.0));
        if nearest.is_some_and(|(_, l)| l == *label) {
            correct += 1;
        }
    }
    Some(Plausibility {
        mmd: sum / counted as f64,
        nna: Some(correct as f64 / pool.len() as f64),
        edited: edited.len(),
        real: reference.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::primitives::cuboid_sdf;

    fn boxes(n: usize, parts: &[(Vec3, Vec3)]) -> Volume {
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            parts
                .iter()
                .map(|(lo, hi)| cuboid_sdf(p, *lo, *hi))
                .fold(f32::INFINITY, f32::min)
                .clamp(-0.1, 0.1)
        })
    }

    fn bar(x0: f32, x1: f32) -> (Vec3, Vec3) {
        (Vec3::new(x0, -0.1, -0.1), Vec3::new(x1, 0.1, 0.1))
    }

    #[test]
    fn matching_scores_perfect_and_failed_edits() {
        let input = boxes(32, &[bar(-0.7, -0.3)]);
        let region = Region::Box {
            min: Vec3::new(-0.8, -0.2, -0.2),
            max: Vec3::new(-0.2, 0.2, 0.2),
        };
        let copy = [Operation::Copy {
            region: region.clone(),
            displacement: Vec3::new(0.8, 0.0, 0.0),
        }];
        let copied = boxes(32, &[bar(-0.7, -0.3), bar(0.1, 0.5)]);
        let m = matching(&input, &copied, &copy);
        assert!(m.copy_iou.expect("copy") > 0.95, "{m:?}");
        assert!(matching(&input, &input, &copy).copy_iou.expect("copy") < 0.05);
        let delete = [Operation::Delete {
            region: region.clone(),
        }];
        let empty = Volume::filled(32, 0.1);
        assert_eq!(matching(&input, &empty, &delete).delete_left, Some(0.0));
        assert_eq!(matching(&input, &input, &delete).delete_left, Some(1.0));
        let resize = [Operation::Resize {
            region: region.clone(),
            anchor: Vec3::new(-0.7, 0.0, 0.0),
            axis: Vec3::X,
            factor: 1.5,
        }];
        let longer = boxes(32, &[bar(-0.7, -0.1)]);
        let good = matching(&input, &longer, &resize)
            .resize_error
            .expect("resize");
        let bad = matching(&input, &input, &resize)
            .resize_error
            .expect("resize");
        assert!(good < 0.1 && bad > 0.25, "{good} {bad}");
        let drag = [Operation::Drag {
            handle: Vec3::new(-0.3, 0.0, 0.0),
            target: Vec3::new(-0.1, 0.0, 0.0),
        }];
        assert!(
            matching(&input, &longer, &drag)
                .drag_distance
                .expect("drag")
                < 0.05
        );
        let far = matching(&input, &input, &drag).drag_distance.expect("drag");
        assert!((far - 0.2).abs() < 0.07, "{far}");
        // A bar turned by 30 degrees about z through its left end.
        let rotate = [Operation::Rotate {
            region: region.clone(),
            pivot: Vec3::new(-0.7, 0.0, 0.0),
            axis: Vec3::Z,
            angle_degrees: 30.0,
        }];
        let q = Quat::from_axis_angle(Vec3::Z, -30f32.to_radians());
        let proto = Volume::filled(32, 0.0);
        let (lo, hi) = bar(-0.7, -0.3);
        let turned = Volume::from_fn(32, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            let u = Vec3::new(-0.7, 0.0, 0.0) + q * (p - Vec3::new(-0.7, 0.0, 0.0));
            cuboid_sdf(u, lo, hi).clamp(-0.1, 0.1)
        });
        let err = matching(&input, &turned, &rotate)
            .rotate_error
            .expect("rotate");
        assert!(err <= 3.0, "{err}");
        assert!(
            matching(&input, &input, &rotate)
                .rotate_error
                .expect("rotate")
                >= 25.0
        );
    }

    #[test]
    fn preservation_ignores_the_zone_and_symmetry_sees_one_sided_edits() {
        let input = boxes(32, &[bar(-0.7, -0.3), bar(0.3, 0.7)]);
        let region = Region::Box {
            min: Vec3::new(0.2, -0.2, -0.2),
            max: Vec3::new(0.8, 0.2, 0.2),
        };
        let ops = [Operation::Delete { region }];
        let one_sided = boxes(32, &[bar(-0.7, -0.3)]);
        let p = preservation(&input, &one_sided, &ops, 0.1, 300);
        assert_eq!(p.iou, 1.0);
        assert!(p.chamfer.expect("surfaces") < 1e-3);
        assert!(mirror_iou(&input) > 0.99);
        assert!(symmetry_error(&input, &one_sided) > 0.9);
        assert!(symmetry_error(&input, &input).abs() < 1e-9);
    }

    #[test]
    fn plausibility_tells_odd_shapes_from_real_ones() {
        let real: Vec<Vec<Vec3>> = (0..4)
            .map(|i| {
                let w = 0.3 + 0.05 * i as f32;
                shape_samples(&boxes(24, &[bar(-w, w)]), 200, i)
            })
            .collect();
        let near: Vec<(Vec<Vec3>, Option<usize>)> = (0..4)
            .map(|i| {
                let w = 0.32 + 0.05 * i as f32;
                (shape_samples(&boxes(24, &[bar(-w, w)]), 200, 10 + i), None)
            })
            .collect();
        let odd: Vec<(Vec<Vec3>, Option<usize>)> = (0..4)
            .map(|i| {
                let c = Vec3::new(0.0, 0.5, 0.0);
                let s = 0.1 + 0.02 * i as f32;
                let v = boxes(24, &[(c - Vec3::splat(s), c + Vec3::splat(s))]);
                (shape_samples(&v, 200, 20 + i), None)
            })
            .collect();
        let good = plausibility(&near, &real).expect("scores");
        let bad = plausibility(&odd, &real).expect("scores");
        assert!(good.mmd < bad.mmd, "{good:?} {bad:?}");
        let (good_nna, bad_nna) = (good.nna.expect("1-NNA"), bad.nna.expect("1-NNA"));
        assert!(bad_nna > 0.9 && good_nna < bad_nna, "{good:?} {bad:?}");
        assert_eq!(bad.real, 4);
        // Four edits of real shape 0 that barely changed it: they must not count as a
        // cluster of edited shapes (each other's nearest neighbours), and shape 0 itself is
        // no reference in the 1-NN test.
        let same: Vec<(Vec<Vec3>, Option<usize>)> = (0..4)
            .map(|i| {
                let v = boxes(24, &[bar(-0.3, 0.3)]);
                (shape_samples(&v, 200, 30 + i), Some(0))
            })
            .collect();
        let p = plausibility(&same, &real).expect("scores");
        assert_eq!(p.real, 3);
        assert!(p.nna.expect("1-NNA") < 0.5, "{p:?}");
        assert!(p.mmd > 0.0, "the own input is not a match: {p:?}");
    }
}
