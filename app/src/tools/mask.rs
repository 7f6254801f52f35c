//! The painted region: a boolean voxel mask over [-1, 1]^3 (x-major, like
//! [`cns_edit_engine::geometry::Volume`]) that the brush adds cells to or erases them from.
//! It becomes an [`Region::Mask`] for the engine and a 3D texture for the viewport tint.

use cns_edit_engine::ops::Region;
use glam::Vec3;

/// A voxel mask with a change counter (the viewport re-uploads when it changes).
#[derive(Clone, Debug, PartialEq)]
pub struct RegionMask {
    n: usize,
    cells: Vec<bool>,
    revision: u64,
}

impl RegionMask {
    /// An empty mask of `n^3` cells.
    pub fn new(n: usize) -> Self {
        let n = n.max(1);
        Self {
            n,
            cells: vec![false; n * n * n],
            revision: 0,
        }
    }

    /// Cells per axis.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Edge length of a cell, world units.
    pub fn cell_size(&self) -> f32 {
        2.0 / self.n as f32
    }

    /// The cells, x-major (index `(i * n + j) * n + k`).
    pub fn cells(&self) -> &[bool] {
        &self.cells
    }

    /// Increases whenever a cell changes.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Number of cells in the region.
    pub fn count(&self) -> usize {
        self.cells.iter().filter(|&&c| c).count()
    }

    /// True when no cell is painted.
    pub fn is_empty(&self) -> bool {
        !self.cells.iter().any(|&c| c)
    }

    /// Centre of cell `(i, j, k)`.
    pub fn cell_center(&self, i: usize, j: usize, k: usize) -> Vec3 {
        let h = self.cell_size();
        Vec3::new(i as f32, j as f32, k as f32) * h + Vec3::splat(-1.0 + 0.5 * h)
    }

    /// Whether world point `p` lies in a painted cell.
    pub fn contains(&self, p: Vec3) -> bool {
        let g = ((p + Vec3::ONE) / self.cell_size()).floor();
        if g.min_element() < 0.0 || g.max_element() >= self.n as f32 {
            return false;
        }
        let (i, j, k) = (g.x as usize, g.y as usize, g.z as usize);
        self.cells[(i * self.n + j) * self.n + k]
    }

    /// Paints (or with `erase`, clears) every cell whose centre lies within `radius` of
    /// `center`, and the cell containing `center` itself; returns how many cells changed.
    pub fn paint(&mut self, center: Vec3, radius: f32, erase: bool) -> usize {
        let n = self.n;
        let h = self.cell_size();
        let to_grid = |x: f32| ((x + 1.0) / h - 0.5).round() as i64;
        let reach = (radius / h).ceil() as i64 + 1;
        let (ci, cj, ck) = (to_grid(center.x), to_grid(center.y), to_grid(center.z));
        let own = ((center + Vec3::ONE) / h).floor();
        let mut changed = 0;
        let value = !erase;
        for i in (ci - reach)..=(ci + reach) {
            for j in (cj - reach)..=(cj + reach) {
                for k in (ck - reach)..=(ck + reach) {
                    if [i, j, k].iter().any(|&c| c < 0 || c >= n as i64) {
                        continue;
                    }
                    let (iu, ju, ku) = (i as usize, j as usize, k as usize);
                    let is_own = own == Vec3::new(i as f32, j as f32, k as f32);
                    if !is_own && self.cell_center(iu, ju, ku).distance(center) > radius {
                        continue;
                    }
                    let cell = &mut self.cells[(iu * n + ju) * n + ku];
                    if *cell != value {
                        *cell = value;
                        changed += 1;
                    }
                }
            }
        }
        if changed > 0 {
            self.revision += 1;
        }
        changed
    }

    /// Paints every cell whose centre lies in the box `[min, max]`; returns the change count.
    pub fn fill_box(&mut self, min: Vec3, max: Vec3) -> usize {
        let n = self.n;
        let mut changed = 0;
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let c = self.cell_center(i, j, k);
                    if c.cmpge(min).all() && c.cmple(max).all() {
                        let cell = &mut self.cells[(i * n + j) * n + k];
                        if !*cell {
                            *cell = true;
                            changed += 1;
                        }
                    }
                }
            }
        }
        if changed > 0 {
            self.revision += 1;
        }
        changed
    }

    /// Sets the cells for which `pick` is true (x-major index): added to the region, or
    /// with `erase` removed from it; with `replace` the region is first cleared (ignored when
    /// erasing). Returns how many cells changed.
    pub fn select(&mut self, pick: impl Fn(usize) -> bool, replace: bool, erase: bool) -> usize {
        let mut changed = 0;
        for (index, cell) in self.cells.iter_mut().enumerate() {
            let picked = pick(index);
            let value = if erase {
                *cell && !picked
            } else {
                picked || (*cell && !replace)
            };
            if *cell != value {
                *cell = value;
                changed += 1;
            }
        }
        if changed > 0 {
            self.revision += 1;
        }
        changed
    }

    /// Clears the mask.
    pub fn clear(&mut self) {
        if !self.is_empty() {
            self.cells.iter_mut().for_each(|c| *c = false);
            self.revision += 1;
        }
    }

    /// Bounds of the painted cells (their full extent), or `None` when empty.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let n = self.n;
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    if self.cells[(i * n + j) * n + k] {
                        let c = self.cell_center(i, j, k);
                        lo = lo.min(c);
                        hi = hi.max(c);
                    }
                }
            }
        }
        let half = Vec3::splat(0.5 * self.cell_size());
        (lo.x <= hi.x).then(|| (lo - half, hi + half))
    }

    /// The mask as the engine's region.
    pub fn to_region(&self) -> Region {
        Region::Mask {
            n: self.n,
            cells: self.cells.clone(),
        }
    }

    /// One byte per cell (255 painted, 0 not), for the viewport's mask texture.
    pub fn texels(&self) -> Vec<u8> {
        self.cells
            .iter()
            .map(|&c| if c { 255 } else { 0 })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paint_and_erase_a_ball() {
        let mut m = RegionMask::new(32);
        let c = Vec3::new(0.1, -0.2, 0.3);
        let added = m.paint(c, 0.2, false);
        assert_eq!(added, m.count());
        // A ball of radius 0.2 in cells of 1/16: about 4/3 pi (3.2)^3 = 137 cells.
        assert!((100..=180).contains(&added), "{added}");
        assert!(m.contains(c));
        assert!(!m.contains(c + Vec3::new(0.3, 0.0, 0.0)));
        let (lo, hi) = m.bounds().expect("painted");
        assert!(
            (lo - (c - Vec3::splat(0.2))).abs().max_element() < 0.07,
            "{lo}"
        );
        assert!(
            (hi - (c + Vec3::splat(0.2))).abs().max_element() < 0.07,
            "{hi}"
        );
        let rev = m.revision();
        assert_eq!(m.paint(c, 0.2, false), 0);
        assert_eq!(m.revision(), rev);
        let erased = m.paint(c, 0.1, true);
        assert!(erased > 0 && erased < added);
        assert!(!m.contains(c));
        assert_eq!(m.count(), added - erased);
    }

    #[test]
    fn tiny_radius_paints_the_cell_under_the_point_and_region_agrees() {
        let mut m = RegionMask::new(16);
        let p = Vec3::new(0.51, 0.02, -0.77);
        assert_eq!(m.paint(p, 1e-4, false), 1);
        let region = m.to_region();
        assert!(region.contains(p));
        assert!(!region.contains(-p));
        assert_eq!(m.texels().iter().filter(|&&t| t == 255).count(), 1);
        m.clear();
        assert!(m.is_empty() && m.bounds().is_none());
    }

    #[test]
    fn select_replaces_adds_and_erases() {
        let mut m = RegionMask::new(4);
        assert_eq!(m.select(|i| i < 10, true, false), 10);
        assert_eq!(m.select(|i| (5..20).contains(&i), false, false), 10);
        assert_eq!(m.count(), 20);
        let rev = m.revision();
        assert_eq!(m.select(|i| i < 20, false, false), 0);
        assert_eq!(m.revision(), rev);
        assert_eq!(m.select(|i| i < 5, false, true), 5);
        assert_eq!(m.count(), 15);
        assert_eq!(m.select(|i| i == 63, true, false), 16);
        assert!(m.cells()[63] && m.count() == 1);
    }

    #[test]
    fn box_fill_counts_cells() {
        let mut m = RegionMask::new(8);
        // Cell centres at -0.875 + 0.25 k: [-0.2, 0.4] holds -0.125, 0.125 and 0.375.
        assert_eq!(m.fill_box(Vec3::splat(-0.2), Vec3::splat(0.4)), 27);
        assert_eq!(m.fill_box(Vec3::splat(-0.2), Vec3::splat(0.2)), 0);
        assert_eq!(m.count(), 27);
    }
}
