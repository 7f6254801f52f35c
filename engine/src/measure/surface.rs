//! Surfaces measured: area-weighted random samples on a mesh, and the Chamfer distance between
//! two surfaces from those samples to the exact closest point on the other (through a BVH;
//! [`SampledSurface`] keeps both for shapes measured against many others).

use glam::Vec3;

use crate::diffusion::{RandomSource, SeededRng};
use crate::geometry::bvh::MeshBvh;
use crate::geometry::{TriMesh, Volume, marching_cubes};

/// `n` points drawn uniformly by area on the triangles of `mesh` (none for an empty mesh).
pub fn surface_samples(mesh: &TriMesh, n: usize, rng: &mut impl RandomSource) -> Vec<Vec3> {
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0f64;
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.triangle(t);
        total += f64::from(0.5 * (b - a).cross(c - a).length());
        cumulative.push(total);
    }
    if total <= 0.0 || !total.is_finite() {
        return Vec::new();
    }
    (0..n)
        .map(|_| {
            let r = rng.next_f64() * total;
            let t = cumulative
                .partition_point(|&c| c < r)
                .min(cumulative.len() - 1);
            let [a, b, c] = mesh.triangle(t);
            let (mut u, mut v) = (rng.next_f64() as f32, rng.next_f64() as f32);
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            a + u * (b - a) + v * (c - a)
        })
        .collect()
}

/// A surface prepared for Chamfer distances: its mesh's BVH (exact closest points) and
/// `samples` random points on it, so that many pairs of shapes are measured without redoing
/// either.
pub struct SampledSurface {
    points: Vec<Vec3>,
    bvh: MeshBvh,
}

impl SampledSurface {
    /// `samples` points on `mesh` (seeded) and its BVH.
    pub fn new(mesh: &TriMesh, samples: usize, seed: u64) -> Self {
        let mut rng = SeededRng::new(seed);
        Self::with_rng(mesh, samples, &mut rng)
    }

    fn with_rng(mesh: &TriMesh, samples: usize, rng: &mut SeededRng) -> Self {
        Self {
            points: surface_samples(mesh, samples, rng),
            bvh: MeshBvh::new(mesh),
        }
    }

    /// The surface of a TSDF's zero level set (see [`Self::new`]).
    pub fn of_volume(volume: &Volume, samples: usize, seed: u64) -> Self {
        Self::new(&marching_cubes::extract(volume, 0.0), samples, seed)
    }

    /// Whether there is no surface (no point was drawn).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Mean distance from these points to `other`'s surface; `None` when either is empty.
    pub fn mean_distance_to(&self, other: &Self) -> Option<f64> {
        if self.points.is_empty() || other.points.is_empty() {
            return None;
        }
        let sum: f64 = self
            .points
            .iter()
            .map(|&p| {
                other
                    .bvh
                    .closest_point(p, f32::INFINITY)
                    .map_or(0.0, |h| f64::from(h.distance))
            })
            .sum();
        Some(sum / self.points.len() as f64)
    }

    /// Symmetric Chamfer distance: [`Self::mean_distance_to`] both ways, summed.
    pub fn chamfer(&self, other: &Self) -> Option<f64> {
        Some(self.mean_distance_to(other)? + other.mean_distance_to(self)?)
    }
}

/// Symmetric Chamfer distance between two surfaces: the mean distance from `samples` random
/// points on `a` to `b`, plus the same from `b` to `a` (world units; the L1-of-distances
/// form). `None` when either surface is empty.
pub fn chamfer_distance(a: &TriMesh, b: &TriMesh, samples: usize, seed: u64) -> Option<f64> {
    if a.triangles.is_empty() || b.triangles.is_empty() || samples == 0 {
        return None;
    }
    let mut rng = SeededRng::new(seed);
    let a = SampledSurface::with_rng(a, samples, &mut rng);
    let b = SampledSurface::with_rng(b, samples, &mut rng);
    a.chamfer(&b)
}

/// Chamfer distance between the zero level sets of two TSDFs (see [`chamfer_distance`]).
pub fn volume_chamfer(a: &Volume, b: &Volume, samples: usize, seed: u64) -> Option<f64> {
    chamfer_distance(
        &marching_cubes::extract(a, 0.0),
        &marching_cubes::extract(b, 0.0),
        samples,
        seed,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Volume;

    fn sphere(n: usize, r: f32, c: Vec3) -> Volume {
        let probe = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| {
            ((probe.cell_center(i, j, k) - c).length() - r).clamp(-0.1, 0.1)
        })
    }

    #[test]
    fn samples_lie_on_the_surface_and_cover_it() {
        let mesh = marching_cubes::extract(&sphere(32, 0.5, Vec3::ZERO), 0.0);
        let mut rng = SeededRng::new(1);
        let pts = surface_samples(&mesh, 2000, &mut rng);
        assert_eq!(pts.len(), 2000);
        assert!(pts.iter().all(|p| (p.length() - 0.5).abs() < 0.03));
        let mean = pts.iter().copied().sum::<Vec3>() / pts.len() as f32;
        assert!(mean.length() < 0.03, "uniform by area: mean {mean}");
    }

    #[test]
    fn chamfer_is_zero_for_equal_shapes_and_grows_with_an_offset() {
        let a = sphere(32, 0.5, Vec3::ZERO);
        let b = sphere(32, 0.5, Vec3::new(0.1, 0.0, 0.0));
        let same = volume_chamfer(&a, &a, 1000, 0).unwrap();
        let moved = volume_chamfer(&a, &b, 1000, 0).unwrap();
        assert!(same < 1e-4, "{same}");
        // The mean distance of a unit-free offset d between spheres is about d/2 each way.
        assert!(moved > 0.05 && moved < 0.15, "{moved}");
        assert!(volume_chamfer(&a, &Volume::filled(32, 0.1), 100, 0).is_none());
    }
}
