//! Keeping a warped TSDF in one piece where its input was.
//!
//! A backward warp samples the input between its cells, and a part thinner than a cell (a
//! bench's slat) fades below the surface wherever the sampling point falls between the
//! part's cells: a smooth drag then cuts the slat into a row of slivers. The warp itself is
//! continuous, so the pieces belong together: [`reconnect`] follows every face-adjacent pair
//! of solid input cells that the warp moves to its two images (the forward map, cell centre
//! plus displacement) and, where the warped solid does not already join those images, makes
//! the face-connected cells between them solid again. Pairs whose images already lie in (or
//! beside) one piece of the result are left alone, so thick parts keep the warp's smooth
//! surface; only the torn thin parts are restored, at the input's own (thin) value.

use glam::Vec3;
use petgraph::unionfind::UnionFind;
use rayon::prelude::*;

use crate::geometry::Volume;
use crate::geometry::components::for_each_face_neighbour;

/// Makes solid again, in `out` (the backward warp of `src` by `disp`), the cells that join
/// the images of face-adjacent solid cells of `src` that the warp tore apart (see the
/// module docs). Returns how many cells it changed.
pub fn reconnect(src: &Volume, out: &mut Volume, disp: impl Fn(Vec3) -> Vec3 + Sync) -> usize {
    let n = src.n;
    debug_assert_eq!(out.n, n, "the warp keeps the grid");
    let cells = n * n * n;
    let center = |c: usize| src.cell_center(c / (n * n), (c / n) % n, c % n);
    // The solid input cells the warp moves.
    let moved: Vec<usize> = (0..cells)
        .into_par_iter()
        .filter(|&c| src.data[c] < 0.0 && disp(center(c)) != Vec3::ZERO)
        .collect();
    if moved.is_empty() {
        return 0;
    }
    let mut solid: Vec<bool> = out.data.iter().map(|&v| v < 0.0).collect();
    let mut pieces = UnionFind::<u32>::new(cells);
    for c in 0..cells {
        if !solid[c] {
            continue;
        }
        let (i, j, k) = (c / (n * n), (c / n) % n, c % n);
        for (inside, next) in [
            (i + 1 < n, c + n * n),
            (j + 1 < n, c + n),
            (k + 1 < n, c + 1),
        ] {
            if inside && solid[next] {
                pieces.union(c as u32, next as u32);
            }
        }
    }
    let image = |c: usize| {
        let p = center(c);
        src.grid_from_world(p + disp(p))
    };
    let is_moved = |c: usize| disp(center(c)) != Vec3::ZERO;
    let h = src.voxel_size();
    let mut changed = 0;
    let mut path = Vec::new();
    for &c in &moved {
        let a = image(c);
        // The face neighbours, on the stack (this loop runs for every moved solid cell).
        let (mut pairs, mut count) = ([0usize; 6], 0);
        for_each_face_neighbour(c, n, |next| {
            pairs[count] = next;
            count += 1;
        });
        for &next in &pairs[..count] {
            if src.data[next] >= 0.0 {
                continue;
            }
            let next_moved = is_moved(next);
            // A pair of moved cells is visited once, from its lower cell.
            if next_moved && next < c {
                continue;
            }
            let b = if next_moved {
                image(next)
            } else {
                src.grid_from_world(center(next))
            };
            let joined = match (
                piece_at(a, n, &solid, &mut pieces),
                piece_at(b, n, &solid, &mut pieces),
            ) {
                (Some(x), Some(y)) => x == y,
                _ => false,
            };
            if joined {
                continue;
            }
            // The input's value of the thinner of the two cells, at most half a cell deep.
            let value = src.data[c].max(src.data[next]).max(-0.5 * h);
            face_path(a, b, n, &mut path);
            for (step, &q) in path.iter().enumerate() {
                if !solid[q] {
                    solid[q] = true;
                    out.data[q] = value;
                    changed += 1;
                    for_each_face_neighbour(q, n, |m| {
                        if solid[m] {
                            pieces.union(q as u32, m as u32);
                        }
                    });
                }
                if step > 0 {
                    pieces.union(path[step - 1] as u32, q as u32);
                }
            }
        }
    }
    changed
}

/// The grid cell nearest grid coordinate `g` (cell centres at integers), clamped to the grid.
fn nearest_cell(g: Vec3, n: usize) -> [usize; 3] {
    let max = (n - 1) as f32;
    let r = g.round().clamp(Vec3::ZERO, Vec3::splat(max));
    [r.x as usize, r.y as usize, r.z as usize]
}

/// The piece of the solid at or beside (a face away from) grid point `g`, if any.
fn piece_at(g: Vec3, n: usize, solid: &[bool], pieces: &mut UnionFind<u32>) -> Option<u32> {
    let [i, j, k] = nearest_cell(g, n);
    let c = (i * n + j) * n + k;
    if solid[c] {
        return Some(pieces.find_mut(c as u32));
    }
    let mut found = None;
    for_each_face_neighbour(c, n, |m| {
        if found.is_none() && solid[m] {
            found = Some(m);
        }
    });
    found.map(|m| pieces.find_mut(m as u32))
}

/// The face-connected cells from the cell nearest grid point `a` to the one nearest `b`
/// (both included), written to `path`: the segment sampled every quarter cell, each change
/// of cell split into one-axis steps.
fn face_path(a: Vec3, b: Vec3, n: usize, path: &mut Vec<usize>) {
    path.clear();
    let index = |[i, j, k]: [usize; 3]| (i * n + j) * n + k;
    let mut cell = nearest_cell(a, n);
    path.push(index(cell));
    let samples = ((b - a).length() * 4.0).ceil().max(1.0) as usize;
    for s in 1..=samples {
        let next = nearest_cell(a + (b - a) * (s as f32 / samples as f32), n);
        for axis in 0..3 {
            while cell[axis] != next[axis] {
                if cell[axis] < next[axis] {
                    cell[axis] += 1;
                } else {
                    cell[axis] -= 1;
                }
                path.push(index(cell));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::components::count_components;

    /// A one-cell-thin rod along x through the middle of a 32^3 grid, at the thin value of a
    /// part narrower than a cell.
    fn rod(n: usize) -> Volume {
        let h = 2.0 / n as f32;
        Volume::from_fn(n, |i, j, k| {
            if (4..n - 4).contains(&i) && j == n / 2 && k == n / 2 {
                -0.2 * h
            } else {
                0.8 * h
            }
        })
    }

    /// The rod's backward warp by `disp` (slowly varying: its inverse is `p - disp(p)` to
    /// first order).
    fn warp(src: &Volume, disp: &(impl Fn(Vec3) -> Vec3 + Sync)) -> Volume {
        Volume::from_fn(src.n, |i, j, k| {
            let p = src.cell_center(i, j, k);
            src.sample(p - disp(p))
        })
    }

    #[test]
    fn a_thin_rod_torn_by_a_sub_cell_shift_is_joined_again() {
        let n = 32;
        let src = rod(n);
        let h = src.voxel_size();
        // Up to 0.6 of a cell in y at the rod's middle, none at its ends: the rod fades out
        // wherever it is moved by more than 0.2 of a cell.
        let disp = |p: Vec3| {
            Vec3::new(
                0.0,
                0.6 * h * crate::ops::warp::falloff(p.x.abs(), 0.6),
                0.0,
            )
        };
        let mut out = warp(&src, &disp);
        let torn = count_components(&out, 0.0);
        assert!(
            torn >= 2,
            "the fixture must tear the rod (got {torn} components)"
        );
        let changed = reconnect(&src, &mut out, disp);
        assert!(changed > 0);
        assert_eq!(count_components(&out, 0.0), 1, "the rod is whole again");
        // Only thin cells were added, and nothing far from the rod's image changed.
        for (c, (&before, &after)) in src.data.iter().zip(&out.data).enumerate() {
            if after < 0.0 && before >= 0.0 {
                assert!(after >= -0.5 * h);
                let (j, k) = ((c / n) % n, c % n);
                assert!(k == n / 2 && (n / 2..=n / 2 + 1).contains(&j), "cell {c}");
            }
        }
    }

    #[test]
    fn an_unmoved_or_whole_warp_is_left_as_it_is() {
        let n = 24;
        let src = Volume::from_fn(n, |i, j, k| {
            let p = Vec3::new(i as f32, j as f32, k as f32) - Vec3::splat(11.5);
            (p.length() - 6.0) * 2.0 / n as f32
        });
        let mut same = src.clone();
        assert_eq!(reconnect(&src, &mut same, |_| Vec3::ZERO), 0);
        assert_eq!(same.data, src.data);
        // A thick ball moved by a fraction of a cell stays one piece without help.
        let h = src.voxel_size();
        let disp = |_: Vec3| Vec3::new(0.4 * h, 0.0, 0.0);
        let mut out = warp(&src, &disp);
        let before = out.clone();
        assert_eq!(reconnect(&src, &mut out, disp), 0);
        assert_eq!(out.data, before.data);
    }
}
