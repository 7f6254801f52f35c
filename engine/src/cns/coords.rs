//! The one place that maps between the three coordinate systems of an edit, all cell-centred
//! over the canonical cube [-1, 1]^3:
//!
//! - world: canonical-frame positions;
//! - grid: continuous indices of the TSDF's `n^3` cells (centres at integers);
//! - feature: continuous indices of F's `m^3` cells (centres at integers).

use glam::Vec3;

/// Converts between world, TSDF-grid and F-cell coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EditGrid {
    /// TSDF cells per axis.
    pub grid_cells: usize,
    /// F cells per axis.
    pub feature_cells: usize,
}

impl EditGrid {
    /// A mapping for an `n^3` TSDF whose feature volume has `m^3` cells.
    pub fn new(grid_cells: usize, feature_cells: usize) -> Self {
        Self {
            grid_cells,
            feature_cells,
        }
    }

    fn to_cells(p: Vec3, cells: usize) -> Vec3 {
        (p + Vec3::ONE) * (cells as f32 / 2.0) - Vec3::splat(0.5)
    }

    fn from_cells(c: Vec3, cells: usize) -> Vec3 {
        (c + Vec3::splat(0.5)) * (2.0 / cells as f32) - Vec3::ONE
    }

    /// World position -> F-cell coordinates.
    pub fn feature_from_world(&self, p: Vec3) -> Vec3 {
        Self::to_cells(p, self.feature_cells)
    }

    /// F-cell coordinates -> world position.
    pub fn world_from_feature(&self, c: Vec3) -> Vec3 {
        Self::from_cells(c, self.feature_cells)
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
}
