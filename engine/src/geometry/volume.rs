//! A cubic scalar volume sampled at cell centres over [-1, 1]^3.
//!
//! Cell `(i, j, k)` covers `[-1 + i h, -1 + (i + 1) h]` along x (likewise y with `j`, z with
//! `k`), `h = 2 / n`, and its sample sits at the cell centre. Storage is x-major:
//! `data[(i * n + j) * n + k]`, the memory order of a numpy array indexed `[x, y, z]`.

use glam::{IVec3, Vec3};

/// A scalar field on an `n^3` grid of cell centres over [-1, 1]^3.
#[derive(Clone, Debug, PartialEq)]
pub struct Volume {
    /// Cells per axis.
    pub n: usize,
    /// Values, x-major (`data[(i * n + j) * n + k]`).
    pub data: Vec<f32>,
}

/// The flat index (x-major, as [`Volume::data`]) of the mirror image of cell `idx` of an
/// `n`^3 grid through the plane `axis = 0` (`axis` 0, 1, 2 for x, y, z): that axis's cell
/// index `i` becomes `n - 1 - i`. Panics for an axis above 2.
pub fn mirror_index(n: usize, idx: usize, axis: usize) -> usize {
    assert!(axis < 3, "axis {axis} is not 0, 1 or 2");
    let mut c = [idx / (n * n), (idx / n) % n, idx % n];
    c[axis] = n - 1 - c[axis];
    (c[0] * n + c[1]) * n + c[2]
}

impl Volume {
    /// The volume reflected through the plane `x_axis = 0` (`axis` 0, 1, 2 for x, y, z): cell
    /// `i` along that axis takes the value of cell `n - 1 - i` (cell-centred over [-1, 1], so
    /// the reflection is exact; [`mirror_index`]). Panics for an axis above 2.
    pub fn mirrored(&self, axis: usize) -> Volume {
        let n = self.n;
        let data = (0..self.data.len())
            .map(|idx| self.data[mirror_index(n, idx, axis)])
            .collect();
        Volume { n, data }
    }

    /// A volume of `n^3` cells all holding `value`.
    pub fn filled(n: usize, value: f32) -> Self {
        Self {
            n,
            data: vec![value; n * n * n],
        }
    }

    /// A volume whose cell `(i, j, k)` holds `f(i, j, k)`.
    pub fn from_fn(n: usize, mut f: impl FnMut(usize, usize, usize) -> f32) -> Self {
        let mut data = Vec::with_capacity(n * n * n);
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    data.push(f(i, j, k));
                }
            }
        }
        Self { n, data }
    }

    /// Edge length of one cell in world units.
    pub fn voxel_size(&self) -> f32 {
        2.0 / self.n as f32
    }

    /// Linear index of cell `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.n + j) * self.n + k
    }

    /// Value of cell `(i, j, k)`.
    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[self.index(i, j, k)]
    }

    /// Sets cell `(i, j, k)`.
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, k: usize, v: f32) {
        let idx = self.index(i, j, k);
        self.data[idx] = v;
    }

    /// World position of the centre of the cell at flat index `idx` (x-major, as `data`).
    #[inline]
    pub fn center_of_index(&self, idx: usize) -> Vec3 {
        let n = self.n;
        self.cell_center(idx / (n * n), (idx / n) % n, idx % n)
    }

    /// World position of the centre of cell `(i, j, k)`.
    #[inline]
    pub fn cell_center(&self, i: usize, j: usize, k: usize) -> Vec3 {
        let h = self.voxel_size();
        Vec3::new(
            -1.0 + (i as f32 + 0.5) * h,
            -1.0 + (j as f32 + 0.5) * h,
            -1.0 + (k as f32 + 0.5) * h,
        )
    }

    /// Continuous grid coordinate of a world point (cell centres at integers).
    #[inline]
    pub fn grid_from_world(&self, p: Vec3) -> Vec3 {
        (p + Vec3::ONE) / self.voxel_size() - Vec3::splat(0.5)
    }

    /// The cell containing world point `p`, if inside [-1, 1]^3.
    pub fn cell_of(&self, p: Vec3) -> Option<IVec3> {
        let g = ((p + Vec3::ONE) / self.voxel_size()).floor().as_ivec3();
        let n = self.n as i32;
        (g.min_element() >= 0 && g.max_element() < n).then_some(g)
    }

    /// Trilinear interpolation at world point `p` (clamped to the grid).
    pub fn sample(&self, p: Vec3) -> f32 {
        let g = self.grid_from_world(p);
        let max = (self.n - 1) as f32;
        let g = g.clamp(Vec3::ZERO, Vec3::splat(max));
        let i0 = g.floor().as_uvec3();
        let f = g - i0.as_vec3();
        let i1 = (i0 + glam::UVec3::ONE).min(glam::UVec3::splat(self.n as u32 - 1));
        let v = |x: u32, y: u32, z: u32| self.get(x as usize, y as usize, z as usize);
        let c00 = v(i0.x, i0.y, i0.z) * (1.0 - f.x) + v(i1.x, i0.y, i0.z) * f.x;
        let c10 = v(i0.x, i1.y, i0.z) * (1.0 - f.x) + v(i1.x, i1.y, i0.z) * f.x;
        let c01 = v(i0.x, i0.y, i1.z) * (1.0 - f.x) + v(i1.x, i0.y, i1.z) * f.x;
        let c11 = v(i0.x, i1.y, i1.z) * (1.0 - f.x) + v(i1.x, i1.y, i1.z) * f.x;
        let c0 = c00 * (1.0 - f.y) + c10 * f.y;
        let c1 = c01 * (1.0 - f.y) + c11 * f.y;
        c0 * (1.0 - f.z) + c1 * f.z
    }

    /// The volume resampled (trilinear) onto an `n^3` grid; a copy when it already is one.
    pub fn resampled(&self, n: usize) -> Volume {
        if self.n == n {
            return self.clone();
        }
        let grid = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| self.sample(grid.cell_center(i, j, k)))
    }

    /// Fraction of cells with a negative value (inside the shape).
    pub fn inside_fraction(&self) -> f64 {
        self.data.iter().filter(|&&v| v < 0.0).count() as f64 / self.data.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_grid_round_trip() {
        let v = Volume::filled(8, 0.0);
        let c = v.cell_center(3, 0, 7);
        assert!((v.grid_from_world(c) - Vec3::new(3.0, 0.0, 7.0)).length() < 1e-5);
        assert_eq!(v.cell_of(c), Some(IVec3::new(3, 0, 7)));
        assert_eq!(v.cell_of(Vec3::splat(1.5)), None);
    }

    #[test]
    fn trilinear_sampling_reproduces_linear_fields() {
        let n = 16;
        let proto = Volume::filled(n, 0.0);
        let v = Volume::from_fn(n, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            2.0 * p.x - p.y + 0.5 * p.z
        });
        let p = Vec3::new(0.123, -0.4, 0.77);
        assert!((v.sample(p) - (2.0 * p.x - p.y + 0.5 * p.z)).abs() < 1e-5);
    }
}
