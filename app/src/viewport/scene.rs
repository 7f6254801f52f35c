//! The shape as the viewport sees it: a TSDF [`Volume`] plus what is derived from it once per
//! upload on the CPU (the empty-space brick map, the bounds, the ground height) and a
//! generation number that tells the GPU side when to upload again.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use cns_edit_engine::geometry::Volume;
use glam::Vec3;

/// Bricks per axis of the brick map at most (bricks span `ceil(n / 16)` cells).
pub const MAX_BRICKS_PER_AXIS: usize = 16;
/// Skip distance stored for bricks that may contain surface.
pub const OCCUPIED: f32 = -1.0;
/// Skip distance of empty bricks when the volume has no surface at all (longer than the
/// diagonal of [-1, 1]^3).
pub const NO_SURFACE_SKIP: f32 = 4.0;

/// How far beyond the shape's bounds the clip box reaches, world units (covers the ground
/// occlusion around the shape's foot).
pub const CLIP_MARGIN: f32 = 0.1;

static NEXT_GENERATION: AtomicU64 = AtomicU64::new(1);

/// A coarse map over the volume for empty-space skipping.
///
/// Brick `(a, b, c)` covers cells `[a * cells_per_brick, (a + 1) * cells_per_brick)` along x
/// (likewise y, z). It is *occupied* when some cell that trilinear sampling anywhere in its
/// closed box can touch (the brick's cells dilated by one) is `<= 0`; otherwise the field is
/// positive throughout the brick. An empty brick stores the Euclidean distance from its box
/// to the nearest occupied brick's box: no surface lies within that distance of any point of
/// the brick, so a ray may jump that far (or at least to the brick's exit).
#[derive(Clone, Debug, PartialEq)]
pub struct BrickMap {
    /// Volume cells per brick edge.
    pub cells_per_brick: usize,
    /// Bricks per axis.
    pub bricks_per_axis: usize,
    /// Brick edge length, world units.
    pub brick_size: f32,
    /// Per brick, x-major like [`Volume::data`]: [`OCCUPIED`] or the safe skip distance.
    pub skip: Vec<f32>,
}

impl BrickMap {
    /// Builds the map of `volume`.
    pub fn new(volume: &Volume) -> Self {
        let n = volume.n.max(1);
        let cells_per_brick = n.div_ceil(MAX_BRICKS_PER_AXIS).max(1);
        let bricks = n.div_ceil(cells_per_brick);
        let brick_size = cells_per_brick as f32 * volume.voxel_size();
        let range = |brick: usize| {
            let lo = (brick * cells_per_brick).saturating_sub(1);
            let hi = ((brick + 1) * cells_per_brick).min(n - 1);
            lo..=hi
        };
        let mut occupied = Vec::new();
        let mut is_occupied = Vec::with_capacity(bricks * bricks * bricks);
        for a in 0..bricks {
            for b in 0..bricks {
                for c in 0..bricks {
                    let inside = range(a)
                        .any(|i| range(b).any(|j| range(c).any(|k| volume.get(i, j, k) <= 0.0)));
                    if inside {
                        occupied.push([a as i32, b as i32, c as i32]);
                    }
                    is_occupied.push(inside);
                }
            }
        }
        let mut skip = Vec::with_capacity(is_occupied.len());
        for a in 0..bricks as i32 {
            for b in 0..bricks as i32 {
                for c in 0..bricks as i32 {
                    if is_occupied[skip.len()] {
                        skip.push(OCCUPIED);
                        continue;
                    }
                    // Gap between two unit boxes along one axis, in bricks.
                    let gap = |x: i32, y: i32| ((x - y).abs() - 1).max(0);
                    let nearest = occupied
                        .iter()
                        .map(|o| {
                            let (x, y, z) = (gap(a, o[0]), gap(b, o[1]), gap(c, o[2]));
                            x * x + y * y + z * z
                        })
                        .min();
                    skip.push(match nearest {
                        Some(d2) => (d2 as f32).sqrt() * brick_size,
                        None => NO_SURFACE_SKIP,
                    });
                }
            }
        }
        Self {
            cells_per_brick,
            bricks_per_axis: bricks,
            brick_size,
            skip,
        }
    }

    /// Fraction of bricks that may hold surface.
    pub fn occupied_fraction(&self) -> f64 {
        let occupied = self.skip.iter().filter(|&&s| s < 0.0).count();
        occupied as f64 / self.skip.len().max(1) as f64
    }
}

/// A TSDF ready for the viewport.
#[derive(Debug)]
pub struct SdfScene {
    /// The field (negative inside), shared with whoever produced it.
    pub volume: Arc<Volume>,
    /// Empty-space skipping map.
    pub bricks: BrickMap,
    /// Axis-aligned bounds of the inside cells (half a cell beyond their centres), or `None`
    /// when no cell is inside.
    pub bounds: Option<(Vec3, Vec3)>,
    /// Height of the ground plane: the lowest point of the surface (or -1 without one).
    pub ground_y: f32,
    /// Unique per scene, so the renderer uploads each scene once.
    pub generation: u64,
    /// The truncation distance the field saturates at.
    pub truncation: f32,
}

impl SdfScene {
    /// Prepares `volume` (truncated at `truncation`) for display.
    pub fn new(volume: Arc<Volume>, truncation: f32) -> Self {
        let bricks = BrickMap::new(&volume);
        let bounds = inside_bounds(&volume);
        let ground_y = lowest_surface_y(&volume).unwrap_or(-1.0);
        Self {
            volume,
            bricks,
            bounds,
            ground_y,
            generation: NEXT_GENERATION.fetch_add(1, Ordering::Relaxed),
            truncation,
        }
    }
}

impl SdfScene {
    /// The box primary rays are clipped to, and the only place the ground's contact
    /// occlusion is probed: the inside bounds grown by [`CLIP_MARGIN`] plus two voxels (the
    /// surface lies within half a voxel of the bounds, occlusion probes reach 0.08 from it),
    /// within [-1, 1]^3; empty without a shape. The renderer rasterises this box to find
    /// the pixels that need a trace.
    pub fn clip_box(&self) -> (Vec3, Vec3) {
        match self.bounds {
            Some((lo, hi)) => {
                let margin = Vec3::splat(CLIP_MARGIN + 2.0 * self.volume.voxel_size());
                (
                    (lo - margin).max(Vec3::NEG_ONE),
                    (hi + margin).min(Vec3::ONE),
                )
            }
            None => (Vec3::ONE, Vec3::NEG_ONE),
        }
    }
}

fn inside_bounds(volume: &Volume) -> Option<(Vec3, Vec3)> {
    let n = volume.n;
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if volume.get(i, j, k) <= 0.0 {
                    let c = volume.cell_center(i, j, k);
                    lo = lo.min(c);
                    hi = hi.max(c);
                }
            }
        }
    }
    let half = Vec3::splat(0.5 * volume.voxel_size());
    (lo.x <= hi.x).then(|| (lo - half, hi + half))
}

/// The lowest height where the field, sampled along the grid's columns, crosses zero.
fn lowest_surface_y(volume: &Volume) -> Option<f32> {
    let n = volume.n;
    let h = volume.voxel_size();
    let mut lowest: Option<f32> = None;
    for i in 0..n {
        for k in 0..n {
            let Some(j) = (0..n).find(|&j| volume.get(i, j, k) <= 0.0) else {
                continue;
            };
            let y_j = -1.0 + (j as f32 + 0.5) * h;
            let y = if j == 0 {
                -1.0
            } else {
                let (above, below) = (volume.get(i, j, k), volume.get(i, j - 1, k));
                y_j - h * (-above) / (below - above).max(1e-12)
            };
            lowest = Some(lowest.map_or(y, |l: f32| l.min(y)));
        }
    }
    lowest
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(n: usize, radius: f32) -> Volume {
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| {
            (proto.cell_center(i, j, k).length() - radius).clamp(-0.1, 0.1)
        })
    }

    #[test]
    fn empty_bricks_have_positive_field_and_safe_skips() {
        let v = sphere(64, 0.5);
        let map = BrickMap::new(&v);
        assert_eq!(map.bricks_per_axis, 16);
        assert_eq!(map.cells_per_brick, 4);
        assert!(map.occupied_fraction() > 0.05 && map.occupied_fraction() < 0.5);
        let bs = map.brick_size;
        for a in 0..16 {
            for b in 0..16 {
                for c in 0..16 {
                    let skip = map.skip[(a * 16 + b) * 16 + c];
                    if skip < 0.0 {
                        continue;
                    }
                    let lo = Vec3::new(a as f32, b as f32, c as f32) * bs - Vec3::ONE;
                    let hi = lo + Vec3::splat(bs);
                    // Distance from the brick to the sphere's surface (radius 0.5).
                    let nearest = Vec3::ZERO.clamp(lo, hi);
                    let farthest = lo.abs().max(hi.abs());
                    let gap = (nearest.length() - 0.5).max(0.5 - farthest.length());
                    assert!(gap > 0.0, "empty brick {a} {b} {c} touches the sphere");
                    // The surface between cell centres may sit up to a cell off the sphere.
                    assert!(skip <= gap + 2.0 / 64.0, "skip {skip} > gap {gap}");
                }
            }
        }
    }

    #[test]
    fn bounds_and_ground_of_a_sphere() {
        let v = sphere(64, 0.5);
        let scene = SdfScene::new(Arc::new(v), 0.1);
        let (lo, hi) = scene.bounds.expect("inside cells");
        assert!((lo + Vec3::splat(0.5)).abs().max_element() < 0.04, "{lo}");
        assert!((hi - Vec3::splat(0.5)).abs().max_element() < 0.04, "{hi}");
        assert!((scene.ground_y + 0.5).abs() < 0.01, "{}", scene.ground_y);
        let other = SdfScene::new(Arc::new(Volume::filled(8, 0.1)), 0.1);
        assert_ne!(scene.generation, other.generation);
        assert!(other.bounds.is_none());
        assert!(other.bricks.skip.iter().all(|&s| s == NO_SURFACE_SKIP));
    }
}
