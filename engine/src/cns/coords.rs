//! The one place that maps between the three coordinate systems of an edit, all cell-centred
//! over the canonical cube [-1, 1]^3:
//!
//! - world: canonical-frame positions;
//! - grid: continuous indices of the TSDF's `n^3` cells (centres at integers);
//! - feature: continuous indices of F's `m^3` cells (centres at integers).
//!
//! F cells sit where the wavelet puts the coarse coefficients the U-Net works on
//! ([`crate::wavelet::approx_center`]): with bior6.8 periodization over two levels, coarse
//! cell `o` is centred on TSDF cell `4 o`, not on the middle of the block `4 o .. 4 o + 3`.

use glam::Vec3;

/// Converts between world, TSDF-grid and F-cell coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EditGrid {
    /// TSDF cells per axis.
    pub grid_cells: usize,
    /// F cells per axis.
    pub feature_cells: usize,
    /// TSDF-grid coordinate of the centre of F cell 0 along each axis.
    pub feature_origin: f32,
}

impl EditGrid {
    /// A mapping for an `n^3` TSDF whose feature volume has `m^3` cells, each F cell centred
    /// on the middle of its block of TSDF cells.
    pub fn new(grid_cells: usize, feature_cells: usize) -> Self {
        let ratio = grid_cells as f32 / feature_cells as f32;
        Self::with_origin(grid_cells, feature_cells, (ratio - 1.0) / 2.0)
    }

    /// A mapping whose F cell 0 is centred on TSDF-grid coordinate `feature_origin` (F cell
    /// `c` on `feature_origin + c n / m`).
    pub fn with_origin(grid_cells: usize, feature_cells: usize, feature_origin: f32) -> Self {
        Self {
            grid_cells,
            feature_cells,
            feature_origin,
        }
    }

    fn ratio(&self) -> f32 {
        self.grid_cells as f32 / self.feature_cells as f32
    }

    fn to_cells(p: Vec3, cells: usize) -> Vec3 {
        (p + Vec3::ONE) * (cells as f32 / 2.0) - Vec3::splat(0.5)
    }

    fn from_cells(c: Vec3, cells: usize) -> Vec3 {
        (c + Vec3::splat(0.5)) * (2.0 / cells as f32) - Vec3::ONE
    }

    /// World position -> F-cell coordinates.
    pub fn feature_from_world(&self, p: Vec3) -> Vec3 {
        (self.grid_from_world(p) - Vec3::splat(self.feature_origin)) / self.ratio()
    }

    /// F-cell coordinates -> world position.
    pub fn world_from_feature(&self, c: Vec3) -> Vec3 {
        self.world_from_grid(c * self.ratio() + Vec3::splat(self.feature_origin))
    }

    /// World position -> TSDF-grid coordinates.
    pub fn grid_from_world(&self, p: Vec3) -> Vec3 {
        Self::to_cells(p, self.grid_cells)
    }

    /// TSDF-grid coordinates -> world position.
    pub fn world_from_grid(&self, c: Vec3) -> Vec3 {
        Self::from_cells(c, self.grid_cells)
    }

    /// Edge length of one F cell in world units.
    pub fn feature_cell_size(&self) -> f32 {
        2.0 / self.feature_cells as f32
    }

    /// True when F-cell coordinates `c` lie inside the feature volume (centres 0..m-1).
    pub fn contains_feature(&self, c: Vec3) -> bool {
        let max = (self.feature_cells - 1) as f32;
        c.min_element() >= 0.0 && c.max_element() <= max
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_aligns_cells() {
        let g = EditGrid::new(64, 16);
        let p = Vec3::new(0.3, -0.7, 0.11);
        assert!((g.world_from_feature(g.feature_from_world(p)) - p).length() < 1e-6);
        assert!((g.world_from_grid(g.grid_from_world(p)) - p).length() < 1e-6);
        // F cell 0's centre is the centre of TSDF cells 0..4, i.e. grid coordinate 1.5.
        let c0 = g.world_from_feature(Vec3::ZERO);
        assert!((g.grid_from_world(c0) - Vec3::splat(1.5)).length() < 1e-5);
        assert!(g.contains_feature(Vec3::splat(15.0)) && !g.contains_feature(Vec3::splat(15.5)));
    }

    #[test]
    fn an_origin_shifts_the_feature_cells() {
        let g = EditGrid::with_origin(64, 16, 0.0);
        let p = Vec3::new(0.3, -0.7, 0.11);
        assert!((g.world_from_feature(g.feature_from_world(p)) - p).length() < 1e-6);
        // F cell 2 on TSDF cell 8.
        let c2 = g.world_from_feature(Vec3::splat(2.0));
        assert!((g.grid_from_world(c2) - Vec3::splat(8.0)).length() < 1e-5);
    }
}
