//! Thin parts of a solid: the occupied cells ([`super::occupied`]) that no 2x2x2 block of
//! occupied cells covers, i.e. what a morphological opening by a two-cell cube removes. A slat
//! or a rod one cell thick along some axis is thin everywhere; a plank two cells thick is not.
//! `eval-recon` reports the benches with thin parts (the slatted subset) apart, since those
//! parts are where a decode falls apart first.

use crate::geometry::Volume;

use super::occupied;

/// Occupied cells and how many of them are thin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Thickness {
    /// Occupied cells.
    pub occupied: usize,
    /// Occupied cells that no 2x2x2 block of occupied cells covers.
    pub thin: usize,
}

impl Thickness {
    /// The thin cells' share of the occupied ones (0 for an empty volume).
    pub fn thin_fraction(&self) -> f64 {
        if self.occupied == 0 {
            0.0
        } else {
            self.thin as f64 / self.occupied as f64
        }
    }
}

/// Counts the occupied cells of `volume` and the thin ones among them.
pub fn thickness(volume: &Volume) -> Thickness {
    let n = volume.n;
    let solid: Vec<bool> = volume.data.iter().map(|&v| occupied(v)).collect();
    let idx = |i: usize, j: usize, k: usize| (i * n + j) * n + k;
    // Erosion: the anchors (lowest corner) of the fully occupied 2x2x2 blocks. Dilation: every
    // cell of such a block is covered.
    let mut covered = vec![false; solid.len()];
    for i in 0..n.saturating_sub(1) {
        for j in 0..n - 1 {
            for k in 0..n - 1 {
                if CUBE
                    .iter()
                    .all(|&(di, dj, dk)| solid[idx(i + di, j + dj, k + dk)])
                {
                    for (di, dj, dk) in CUBE {
                        covered[idx(i + di, j + dj, k + dk)] = true;
                    }
                }
            }
        }
    }
    let occupied = solid.iter().filter(|&&s| s).count();
    let thin = solid
        .iter()
        .zip(&covered)
        .filter(|&(&s, &c)| s && !c)
        .count();
    Thickness { occupied, thin }
}

/// The offsets of a 2x2x2 block's cells from its lowest corner.
const CUBE: [(usize, usize, usize); 8] = [
    (0, 0, 0),
    (0, 0, 1),
    (0, 1, 0),
    (0, 1, 1),
    (1, 0, 0),
    (1, 0, 1),
    (1, 1, 0),
    (1, 1, 1),
];

#[cfg(test)]
mod tests {
    use super::*;

    fn boxes(n: usize, parts: &[([usize; 3], [usize; 3])]) -> Volume {
        Volume::from_fn(n, |i, j, k| {
            let inside = parts.iter().any(|(lo, hi)| {
                (lo[0]..hi[0]).contains(&i)
                    && (lo[1]..hi[1]).contains(&j)
                    && (lo[2]..hi[2]).contains(&k)
            });
            if inside { -0.5 } else { 0.5 }
        })
    }

    #[test]
    fn a_one_cell_slat_is_thin_and_a_two_cell_plank_is_not() {
        let slat = thickness(&boxes(12, &[([2, 2, 5], [10, 10, 6])]));
        assert_eq!(slat.occupied, 64);
        assert_eq!(slat.thin, 64);
        let plank = thickness(&boxes(12, &[([2, 2, 5], [10, 10, 7])]));
        assert_eq!(plank.occupied, 128);
        assert_eq!(plank.thin, 0);
        assert_eq!(plank.thin_fraction(), 0.0);
    }

    #[test]
    fn a_block_with_a_rod_counts_the_rod_alone() {
        // A 4^3 block and a one-cell rod of 5 cells leaving it along x.
        let v = boxes(12, &[([1, 1, 1], [5, 5, 5]), ([5, 2, 2], [10, 3, 3])]);
        let t = thickness(&v);
        assert_eq!(t.occupied, 64 + 5);
        assert_eq!(t.thin, 5);
        assert!((t.thin_fraction() - 5.0 / 69.0).abs() < 1e-12);
    }

    #[test]
    fn surface_values_are_not_occupied_and_empty_is_not_thin() {
        // Cells exactly on the surface (value 0) do not count, as in `occupied`.
        let v = Volume::filled(6, 0.0);
        assert_eq!(
            thickness(&v),
            Thickness {
                occupied: 0,
                thin: 0
            }
        );
        assert_eq!(thickness(&v).thin_fraction(), 0.0);
    }
}
