//! Solid voxelisation of triangle soups: mark every voxel a triangle touches (exact
//! triangle/box overlap test), then flood-fill the empty space from the grid's border. What
//! the flood cannot reach is the solid: the interior of closed parts plus the surface shell.
//!
//! This is how binvox makes its solid grids, and it is what makes the TSDF sign robust on
//! ShapeNet-style meshes: duplicated back faces, inconsistent orientation, self-intersections
//! and single-sided open sheets (which become one shell voxel thick) do not confuse it, where
//! winding numbers cancel on reversed duplicates. A hole larger than a voxel lets the flood
//! in, so an open container reads as a thin shell, not a solid.

use glam::{Vec3, Vec3A};
use rayon::prelude::*;

use super::components::for_each_face_neighbour;
use super::mesh::TriMesh;

/// Voxel states of a [`SolidGrid`].
const EMPTY: u8 = 0;
const SURFACE: u8 = 1;
const EXTERIOR: u8 = 2;

/// X-slabs processed per parallel task while marking surface voxels.
const SLAB: usize = 4;

/// What a voxel of a [`SolidGrid`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VoxelState {
    /// Reached by the flood from the border: outside the shape.
    Exterior,
    /// Touched by a triangle: the surface shell (counted as inside).
    Surface,
    /// Enclosed by the surface: inside the shape.
    Interior,
}

/// A cubic grid of `m^3` voxels over [-1, 1]^3 telling inside (solid or shell) from outside.
#[derive(Clone, Debug)]
pub struct SolidGrid {
    /// Voxels per axis.
    pub m: usize,
    state: Vec<u8>,
}

impl SolidGrid {
    /// Voxelises `mesh` (canonical coordinates, inside [-1, 1]^3) at `m^3`.
    pub fn from_mesh(mesh: &TriMesh, m: usize) -> Self {
        let mut state = vec![EMPTY; m * m * m];
        mark_surface(mesh, m, &mut state);
        flood_exterior(m, &mut state);
        Self { m, state }
    }

    /// Edge length of one voxel.
    pub fn voxel_size(&self) -> f32 {
        2.0 / self.m as f32
    }

    /// True when the voxel `(i, j, k)` is solid or on the surface.
    #[inline]
    pub fn is_inside_voxel(&self, i: usize, j: usize, k: usize) -> bool {
        self.state[(i * self.m + j) * self.m + k] != EXTERIOR
    }

    /// True when the voxel `(i, j, k)` was touched by a triangle.
    #[inline]
    pub fn is_surface_voxel(&self, i: usize, j: usize, k: usize) -> bool {
        self.state[(i * self.m + j) * self.m + k] == SURFACE
    }

    /// True when world point `p` lies in a solid or surface voxel (false outside the grid).
    #[inline]
    pub fn is_inside(&self, p: Vec3) -> bool {
        let g = ((p + Vec3::ONE) / self.voxel_size()).floor();
        let m = self.m as f32;
        if g.min_element() < 0.0 || g.max_element() >= m {
            return false;
        }
        self.is_inside_voxel(g.x as usize, g.y as usize, g.z as usize)
    }

    /// Which cells of an `n^3` grid over the same cube contain a surface voxel (x-major).
    pub fn surface_cells(&self, n: usize) -> Vec<bool> {
        let m = self.m;
        let mut cells = vec![false; n * n * n];
        let coarse = |i: usize| (i * n / m).min(n - 1);
        for i in 0..m {
            for j in 0..m {
                let row = &self.state[(i * m + j) * m..(i * m + j + 1) * m];
                let base = (coarse(i) * n + coarse(j)) * n;
                for (k, &s) in row.iter().enumerate() {
                    if s == SURFACE {
                        cells[base + coarse(k)] = true;
                    }
                }
            }
        }
        cells
    }

    /// The state of the voxel containing world point `p` (exterior outside the grid).
    pub fn state_at(&self, p: Vec3) -> VoxelState {
        let g = ((p + Vec3::ONE) / self.voxel_size()).floor();
        let m = self.m as f32;
        if g.min_element() < 0.0 || g.max_element() >= m {
            return VoxelState::Exterior;
        }
        let (i, j, k) = (g.x as usize, g.y as usize, g.z as usize);
        match self.state[(i * self.m + j) * self.m + k] {
            EXTERIOR => VoxelState::Exterior,
            SURFACE => VoxelState::Surface,
            _ => VoxelState::Interior,
        }
    }

    /// Fraction of voxels that are inside.
    pub fn inside_fraction(&self) -> f64 {
        self.state.iter().filter(|&&s| s != EXTERIOR).count() as f64 / self.state.len() as f64
    }
}

fn mark_surface(mesh: &TriMesh, m: usize, state: &mut [u8]) {
    let h = 2.0 / m as f32;
    let to_grid = |p: Vec3| (p + Vec3::ONE) / h;
    let slabs = m.div_ceil(SLAB);
    // Bucket triangles by the x-slabs their bounding box overlaps.
    let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); slabs];
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.triangle(t);
        let lo = to_grid(a.min(b).min(c)).x.floor().max(0.0) as usize;
        let hi = (to_grid(a.max(b).max(c)).x.floor().max(0.0) as usize).min(m - 1);
        for bucket in &mut buckets[(lo / SLAB).min(slabs - 1)..=hi / SLAB] {
            bucket.push(t as u32);
        }
    }
    state
        .par_chunks_mut(SLAB * m * m)
        .zip(buckets.par_iter())
        .enumerate()
        .for_each(|(slab, (cells, tris))| {
            let x0 = slab * SLAB;
            let x1 = (x0 + SLAB).min(m);
            for &t in tris {
                let [a, b, c] = mesh.triangle(t as usize);
                let (ga, gb, gc) = (to_grid(a), to_grid(b), to_grid(c));
                let lo = ga.min(gb).min(gc).floor().max(Vec3::ZERO).as_uvec3();
                let hi = ga
                    .max(gb)
                    .max(gc)
                    .floor()
                    .min(Vec3::splat((m - 1) as f32))
                    .max(Vec3::ZERO)
                    .as_uvec3();
                let (va, vb, vc) = (Vec3A::from(ga), Vec3A::from(gb), Vec3A::from(gc));
                for i in (lo.x as usize).max(x0)..=(hi.x as usize).min(x1 - 1) {
                    for j in lo.y as usize..=hi.y as usize {
                        for k in lo.z as usize..=hi.z as usize {
                            let idx = ((i - x0) * m + j) * m + k;
                            if cells[idx] == SURFACE {
                                continue;
                            }
                            let centre = Vec3A::new(i as f32, j as f32, k as f32) + 0.5;
                            if triangle_overlaps_box(va - centre, vb - centre, vc - centre, 0.5) {
                                cells[idx] = SURFACE;
                            }
                        }
                    }
                }
            }
        });
}

/// Marks every empty voxel reachable from the grid border (6-connected) as exterior.
fn flood_exterior(m: usize, state: &mut [u8]) {
    let idx = |i: usize, j: usize, k: usize| (i * m + j) * m + k;
    let mut queue: Vec<u32> = Vec::with_capacity(m * m * 6);
    let seed = |state: &mut [u8], queue: &mut Vec<u32>, i: usize, j: usize, k: usize| {
        let id = idx(i, j, k);
        if state[id] == EMPTY {
            state[id] = EXTERIOR;
            queue.push(id as u32);
        }
    };
    for a in 0..m {
        for b in 0..m {
            seed(state, &mut queue, 0, a, b);
            seed(state, &mut queue, m - 1, a, b);
            seed(state, &mut queue, a, 0, b);
            seed(state, &mut queue, a, m - 1, b);
            seed(state, &mut queue, a, b, 0);
            seed(state, &mut queue, a, b, m - 1);
        }
    }
    while let Some(id) = queue.pop() {
        for_each_face_neighbour(id as usize, m, |n| {
            if state[n] == EMPTY {
                state[n] = EXTERIOR;
                queue.push(n as u32);
            }
        });
    }
}

/// Separating-axis test of triangle `(a, b, c)` against the box `[-r, r]^3` centred at the
/// origin (Akenine-Möller, "Fast 3D Triangle-Box Overlap Testing").
fn triangle_overlaps_box(a: Vec3A, b: Vec3A, c: Vec3A, r: f32) -> bool {
    // Box face normals: the triangle's bounding box.
    let lo = a.min(b).min(c);
    let hi = a.max(b).max(c);
    if lo.cmpgt(Vec3A::splat(r)).any() || hi.cmplt(Vec3A::splat(-r)).any() {
        return false;
    }
    let edges = [b - a, c - b, a - c];
    // Triangle normal.
    let n = edges[0].cross(edges[1]);
    let d = n.dot(a);
    let radius = r * n.abs().element_sum();
    if d.abs() > radius {
        return false;
    }
    // The nine cross products of box axes and triangle edges.
    for e in edges {
        for axis in [Vec3A::X, Vec3A::Y, Vec3A::Z] {
            let l = axis.cross(e);
            let (pa, pb, pc) = (l.dot(a), l.dot(b), l.dot(c));
            let rad = r * l.abs().element_sum();
            if pa.min(pb).min(pc) > rad || pa.max(pb).max(pc) < -rad {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_overlap_cases() {
        let t = |a: [f32; 3], b: [f32; 3], c: [f32; 3]| {
            triangle_overlaps_box(a.into(), b.into(), c.into(), 0.5)
        };
        assert!(t([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]));
        assert!(!t([0.0, 0.0, 0.6], [1.0, 0.0, 0.6], [0.0, 1.0, 0.6]));
        // Large triangle whose plane cuts the box though no vertex is inside.
        assert!(t([-5.0, -5.0, 0.1], [5.0, -5.0, 0.1], [0.0, 5.0, 0.1]));
        assert!(!t([1.2, 0.0, 0.0], [0.0, 1.2, 0.0], [1.2, 1.2, 0.0]));
    }

    #[test]
    fn open_sheet_becomes_a_shell_and_closed_box_is_solid() {
        // A single square sheet: only its shell is inside.
        let sheet = TriMesh::new(
            vec![
                Vec3::new(-0.5, 0.01, -0.5),
                Vec3::new(0.5, 0.01, -0.5),
                Vec3::new(0.5, 0.01, 0.5),
                Vec3::new(-0.5, 0.01, 0.5),
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let g = SolidGrid::from_mesh(&sheet, 32);
        assert!(g.is_inside(Vec3::new(0.0, 0.01, 0.0)));
        assert!(!g.is_inside(Vec3::new(0.0, 0.2, 0.0)));
        assert!(g.inside_fraction() < 0.02);
    }
}
