//! Mirror symmetry of edits: the three axis planes of the canonical frame, operations
//! mirrored across one, and a result made symmetric where the edit changed it.
//!
//! Benches and chairs are mirror-symmetric, and a user who edits one leg means the other too.
//! With a plane given (the spec's `"symmetry": "x"`, the editor's Symmetric toggle),
//! [`with_mirrors`] adds each operation's mirror image to the edit (one edit, optimised
//! together; an operation that is its own mirror, like a delete of a box centred on the plane,
//! is not doubled), and [`symmetrize_changes`] makes the result symmetric on the cells the
//! edit changed and their mirrors (each pair takes the stronger of its two changes), so the
//! model's part of the result is symmetric too. Cells the edit did not change on either side keep the input bit for bit.
//!
//! A reflection `M` maps points and displacements by negating one coordinate; a rotation
//! `R(a, θ)` becomes `M R M = R(M a, -θ)` (a reflection reverses the sense of turning).

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::{Operation, Region};
use crate::geometry::Volume;
use crate::geometry::volume::mirror_index;

/// An axis whose plane through the canonical frame's origin a mirror reflects through.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MirrorAxis {
    /// The plane `x = 0` (left-right of a bench or chair).
    X,
    /// The plane `y = 0`.
    Y,
    /// The plane `z = 0`.
    Z,
}

impl MirrorAxis {
    /// Every axis.
    pub const ALL: [MirrorAxis; 3] = [Self::X, Self::Y, Self::Z];

    /// 0, 1 or 2.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The axis's name in specs (`"x"`, `"y"`, `"z"`).
    pub fn name(self) -> &'static str {
        ["x", "y", "z"][self.index()]
    }

    /// The axis named `name` (`x`, `y` or `z`, any case).
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "x" => Some(Self::X),
            "y" => Some(Self::Y),
            "z" => Some(Self::Z),
            _ => None,
        }
    }

    /// `p` reflected through the plane (a point or a displacement: the same map).
    pub fn reflect(self, p: Vec3) -> Vec3 {
        let mut q = p;
        q[self.index()] = -q[self.index()];
        q
    }
}

impl Region {
    /// The region reflected through `axis`'s plane.
    pub fn mirrored(&self, axis: MirrorAxis) -> Region {
        match self {
            Region::Box { min, max } => {
                let (a, b) = (axis.reflect(*min), axis.reflect(*max));
                Region::Box {
                    min: a.min(b),
                    max: a.max(b),
                }
            }
            Region::Mask { n, cells } => {
                let n = *n;
                let mirrored = (0..cells.len())
                    .map(|idx| cells[mirror_index(n, idx, axis.index())])
                    .collect();
                Region::Mask { n, cells: mirrored }
            }
        }
    }

    /// Whether `other` is the same region (boxes within `1e-5`, masks cell for cell).
    fn same_as(&self, other: &Region) -> bool {
        match (self, other) {
            (Region::Box { min: a, max: b }, Region::Box { min: c, max: d }) => {
                a.abs_diff_eq(*c, 1e-5) && b.abs_diff_eq(*d, 1e-5)
            }
            (Region::Mask { n: a, cells: x }, Region::Mask { n: b, cells: y }) => a == b && x == y,
            _ => false,
        }
    }
}

impl Operation {
    /// The operation reflected through `axis`'s plane: its region, points and displacements
    /// reflected, a rotation's axis reflected and its angle negated.
    pub fn mirrored(&self, axis: MirrorAxis) -> Operation {
        let m = |p: &Vec3| axis.reflect(*p);
        match self {
            Operation::Copy {
                region,
                displacement,
            } => Operation::Copy {
                region: region.mirrored(axis),
                displacement: m(displacement),
            },
            Operation::Delete { region } => Operation::Delete {
                region: region.mirrored(axis),
            },
            Operation::Resize {
                region,
                anchor,
                axis: direction,
                factor,
            } => Operation::Resize {
                region: region.mirrored(axis),
                anchor: m(anchor),
                axis: m(direction),
                factor: *factor,
            },
            Operation::Rotate {
                region,
                pivot,
                axis: about,
                angle_degrees,
            } => Operation::Rotate {
                region: region.mirrored(axis),
                pivot: m(pivot),
                axis: m(about),
                angle_degrees: -angle_degrees,
            },
            Operation::CutPaste {
                region,
                displacement,
            } => Operation::CutPaste {
                region: region.mirrored(axis),
                displacement: m(displacement),
            },
            Operation::Drag { handle, target } => Operation::Drag {
                handle: m(handle),
                target: m(target),
            },
        }
    }

    /// Whether the operation does the same as its mirror image (within `1e-5`): a region
    /// symmetric about the plane with a displacement, anchor, axis or drag in it. A resize's
    /// axis and a rotation's axis with its angle are equivalent up to sign.
    pub fn is_own_mirror(&self, axis: MirrorAxis) -> bool {
        let near = |a: Vec3, b: Vec3| a.abs_diff_eq(b, 1e-5);
        let same_line = |a: Vec3, b: Vec3| near(a, b) || near(a, -b);
        match (self, &self.mirrored(axis)) {
            (
                Operation::Copy {
                    region: r,
                    displacement: d,
                },
                Operation::Copy {
                    region: r2,
                    displacement: d2,
                },
            )
            | (
                Operation::CutPaste {
                    region: r,
                    displacement: d,
                },
                Operation::CutPaste {
                    region: r2,
                    displacement: d2,
                },
            ) => r.same_as(r2) && near(*d, *d2),
            (Operation::Delete { region: r }, Operation::Delete { region: r2 }) => r.same_as(r2),
            (
                Operation::Resize {
                    region: r,
                    anchor: a,
                    axis: x,
                    ..
                },
                Operation::Resize {
                    region: r2,
                    anchor: a2,
                    axis: x2,
                    ..
                },
            ) => r.same_as(r2) && near(*a, *a2) && same_line(*x, *x2),
            (
                Operation::Rotate {
                    region: r,
                    pivot: p,
                    axis: x,
                    angle_degrees: t,
                },
                Operation::Rotate {
                    region: r2,
                    pivot: p2,
                    axis: x2,
                    angle_degrees: t2,
                },
            ) => {
                // R(a, t) = R(-a, -t): the same turn when the axes agree with the angles.
                let same = (near(*x, *x2) && (t - t2).abs() < 1e-4)
                    || (near(*x, -*x2) && (t + t2).abs() < 1e-4);
                r.same_as(r2) && near(*p, *p2) && same
            }
            (
                Operation::Drag {
                    handle: h,
                    target: t,
                },
                Operation::Drag {
                    handle: h2,
                    target: t2,
                },
            ) => near(*h, *h2) && near(*t, *t2),
            _ => false,
        }
    }
}

/// `ops` followed by the mirror image of each one that is not its own mirror: the edit the
/// Symmetric mode sends to the engine.
pub fn with_mirrors(ops: &[Operation], axis: MirrorAxis) -> Vec<Operation> {
    let mut all = ops.to_vec();
    all.extend(
        ops.iter()
            .filter(|op| !op.is_own_mirror(axis))
            .map(|op| op.mirrored(axis)),
    );
    all
}

/// `result` made mirror-symmetric where the edit changed it: on every cell whose value differs
/// from `input`'s, and on its mirror cell, both take the value of whichever of the two the
/// edit changed more (an exact tie takes their mean); every other cell keeps its value. The
/// volumes share their grid (the document's).
///
/// The stronger change wins rather than the mean: where one side's edit reaches a cell the
/// other side's does not (a delete that takes a cell more on the left, the model's join on
/// one side), the mean of a solid and an empty value lies on the surface and leaves a thin
/// sliver, a new piece; the stronger change copies a whole edit across the plane instead.
pub fn symmetrize_changes(input: &Volume, result: &Volume, axis: MirrorAxis) -> Volume {
    assert_eq!(input.n, result.n, "the input and the result share a grid");
    let reflected = result.mirrored(axis.index());
    let reflected_input = input.mirrored(axis.index());
    let data = result
        .data
        .iter()
        .zip(&input.data)
        .zip(reflected.data.iter().zip(&reflected_input.data))
        .map(|((&r, &i), (&m, &mi))| {
            let (own, mirror) = ((r - i).abs(), (m - mi).abs());
            // Neither side changed (or this side changed more): the cell keeps its value.
            if (r == i && m == mi) || own > mirror {
                r
            } else if mirror > own {
                m
            } else {
                0.5 * (r + m)
            }
        })
        .collect();
    Volume { n: result.n, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(min: [f32; 3], max: [f32; 3]) -> Region {
        Region::Box {
            min: Vec3::from(min),
            max: Vec3::from(max),
        }
    }

    #[test]
    fn operations_mirror_and_self_mirrors_are_not_doubled() {
        let leg = bx([-0.9, -0.6, -0.4], [-0.7, -0.1, -0.2]);
        let copy = Operation::Copy {
            region: leg.clone(),
            displacement: Vec3::new(0.2, 0.0, 0.1),
        };
        let Operation::Copy {
            region,
            displacement,
        } = copy.mirrored(MirrorAxis::X)
        else {
            panic!("a copy mirrors to a copy");
        };
        assert!(region.same_as(&bx([0.7, -0.6, -0.4], [0.9, -0.1, -0.2])));
        assert_eq!(displacement, Vec3::new(-0.2, 0.0, 0.1));
        assert_eq!(copy.mirrored(MirrorAxis::X).mirrored(MirrorAxis::X), copy);
        // A delete of a box centred on the plane is its own mirror; one off it is not.
        let centred = Operation::Delete {
            region: bx([-0.3, 0.0, -0.2], [0.3, 0.4, 0.2]),
        };
        assert!(centred.is_own_mirror(MirrorAxis::X));
        assert!(!centred.is_own_mirror(MirrorAxis::Y));
        assert_eq!(
            with_mirrors(&[centred.clone(), copy.clone()], MirrorAxis::X).len(),
            3
        );
        // A rotation about the plane's normal through a pivot on it turns the other way in
        // the mirror; about an axis in the plane, R(M a, -t) = R(-a, -t) = R(a, t).
        let turn = |axis: Vec3| Operation::Rotate {
            region: bx([-0.3, 0.0, -0.2], [0.3, 0.4, 0.2]),
            pivot: Vec3::new(0.0, 0.2, 0.0),
            axis,
            angle_degrees: 30.0,
        };
        assert!(!turn(Vec3::Z).is_own_mirror(MirrorAxis::X));
        assert!(turn(Vec3::X).is_own_mirror(MirrorAxis::X));
        let Operation::Rotate {
            axis,
            angle_degrees,
            ..
        } = turn(Vec3::Z).mirrored(MirrorAxis::X)
        else {
            panic!("a rotation mirrors to a rotation");
        };
        assert_eq!((axis, angle_degrees), (Vec3::Z, -30.0));
        // A drag on the plane, along it, is its own mirror.
        let drag = Operation::Drag {
            handle: Vec3::new(0.0, 0.4, -0.5),
            target: Vec3::new(0.0, 0.6, -0.5),
        };
        assert!(drag.is_own_mirror(MirrorAxis::X));
        assert_eq!(with_mirrors(&[drag], MirrorAxis::X).len(), 1);
    }

    #[test]
    fn masks_mirror_cell_for_cell() {
        let n = 4;
        let at = |i: usize, j: usize, k: usize| (i * n + j) * n + k;
        let mut cells = vec![false; n * n * n];
        cells[at(0, 1, 2)] = true;
        let mask = Region::Mask { n, cells };
        let Region::Mask { cells: m, .. } = mask.mirrored(MirrorAxis::X) else {
            panic!("a mask mirrors to a mask");
        };
        assert!(m[at(3, 1, 2)] && m.iter().filter(|c| **c).count() == 1);
        let Region::Mask { cells: m, .. } = mask.mirrored(MirrorAxis::Z) else {
            panic!("a mask mirrors to a mask");
        };
        assert!(m[at(0, 1, 1)]);
        // A cell centre reflects to the mirrored cell's centre.
        let v = Volume::from_fn(n, |_, _, _| 0.0);
        let p = v.center_of_index(at(0, 1, 2));
        assert_eq!(MirrorAxis::X.reflect(p), v.center_of_index(at(3, 1, 2)));
    }

    #[test]
    fn symmetrize_touches_only_the_changes_and_their_mirrors() {
        let n = 6;
        let input = Volume::from_fn(n, |i, j, k| (i * 100 + j * 10 + k) as f32 * 0.01 - 2.0);
        let mut result = input.clone();
        let at = |i: usize, j: usize, k: usize| (i * n + j) * n + k;
        let changed = at(1, 2, 3);
        result.data[changed] = 5.0;
        let mirror = at(4, 2, 3);
        let out = symmetrize_changes(&input, &result, MirrorAxis::X);
        // The one-sided change is copied across, not halved.
        assert_eq!(out.data[changed], 5.0);
        assert_eq!(out.data[mirror], 5.0);
        let untouched = out
            .data
            .iter()
            .zip(&input.data)
            .enumerate()
            .filter(|&(i, _)| i != changed && i != mirror)
            .all(|(_, (a, b))| a == b);
        assert!(untouched, "cells the edit did not change keep the input");
        // Both sides changed: the larger change wins on both; an exact tie takes the mean.
        let mut both = input.clone();
        both.data[changed] = input.data[changed] + 0.3;
        both.data[mirror] = input.data[mirror] - 0.1;
        let out = symmetrize_changes(&input, &both, MirrorAxis::X);
        assert_eq!(out.data[changed], both.data[changed]);
        assert_eq!(out.data[mirror], both.data[changed]);
        let zero = Volume::filled(n, 0.0);
        let mut tied = zero.clone();
        tied.data[changed] = 0.75;
        tied.data[mirror] = -0.75;
        let out = symmetrize_changes(&zero, &tied, MirrorAxis::X);
        assert_eq!((out.data[changed], out.data[mirror]), (0.0, 0.0));
        // A symmetric result stays as it is.
        let sym = Volume::from_fn(n, |i, _, _| (i as f32 - 2.5).abs());
        assert_eq!(
            symmetrize_changes(&input, &sym, MirrorAxis::X).data,
            sym.data
        );
    }
}
