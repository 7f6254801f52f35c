//! How a set of generated shapes compares with real ones (the point-cloud generation metrics
//! of Achlioptas et al. and Yang et al.'s PointFlow), every distance the symmetric Chamfer
//! distance of [`SampledSurface`]s (surface samples to the other's exact surface):
//!
//! - **MMD** (minimum matching distance): for each reference shape, the distance to its
//!   nearest sample, averaged (lower is better: the samples come close to every real shape);
//! - **COV** (coverage): the share of reference shapes that are the nearest reference of at
//!   least one sample (higher is better: the samples do not all look alike);
//! - **1-NNA** (1-nearest-neighbour accuracy): each shape of the pooled sets classified by
//!   its nearest other shape, leave-one-out; 0.5 when the two sets cannot be told apart,
//!   1 when every sample is nearer samples than real shapes (meaningful for sets of equal size).

use rayon::prelude::*;

use super::surface::SampledSurface;

/// The three metrics of a sample set against a reference set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleQuality {
    /// Minimum matching distance (mean over reference shapes of the nearest sample's Chamfer).
    pub mmd: f64,
    /// Coverage: share of reference shapes (with a surface) that some sample has as its nearest.
    pub cov: f64,
    /// 1-NN accuracy of telling samples from reference shapes (0.5 best).
    pub nna: f64,
    /// Samples with a surface (those without count in 1-NNA as told apart).
    pub samples: usize,
    /// Reference shapes counted.
    pub references: usize,
}

/// [`SampleQuality`] of `samples` against `references`. Shapes without a surface count as
/// infinitely far from everything (a sample with no surface covers nothing and is told apart
/// from every real shape). `None` when either set is empty or has no shape with a surface.
pub fn sample_quality(
    samples: &[SampledSurface],
    references: &[SampledSurface],
) -> Option<SampleQuality> {
    let (g, r) = (samples.len(), references.len());
    if samples.iter().all(SampledSurface::is_empty)
        || references.iter().all(SampledSurface::is_empty)
    {
        return None;
    }
    let pool: Vec<&SampledSurface> = samples.iter().chain(references).collect();
    let n = pool.len();
    // The upper triangle of the pooled distance matrix, in parallel.
    let pairs: Vec<(usize, usize)> = (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .collect();
    let values: Vec<f64> = pairs
        .par_iter()
        .map(|&(i, j)| pool[i].chamfer(pool[j]).unwrap_or(f64::INFINITY))
        .collect();
    let mut d = vec![f64::INFINITY; n * n];
    for (&(i, j), &v) in pairs.iter().zip(&values) {
        d[i * n + j] = v;
        d[j * n + i] = v;
    }
    let dist = |i: usize, j: usize| d[i * n + j];
    let argmin = |i: usize, among: std::ops::Range<usize>| {
        among
            .filter(|&j| j != i)
            .min_by(|&a, &b| dist(i, a).total_cmp(&dist(i, b)))
    };
    // MMD: each reference's nearest sample.
    let mmd_values: Vec<f64> = (g..n)
        .map(|ri| (0..g).map(|si| dist(ri, si)).fold(f64::INFINITY, f64::min))
        .filter(|v| v.is_finite())
        .collect();
    let mmd = mmd_values.iter().sum::<f64>() / mmd_values.len().max(1) as f64;
    // COV: the references some sample has as its nearest.
    let mut covered = vec![false; r];
    for si in 0..g {
        if let Some(ri) = argmin(si, g..n).filter(|&ri| dist(si, ri).is_finite()) {
            covered[ri - g] = true;
        }
    }
    let with_surface = references.iter().filter(|s| !s.is_empty()).count();
    let cov = covered.iter().filter(|&&c| c).count() as f64 / with_surface as f64;
    // 1-NNA: leave-one-out nearest neighbour over the pool.
    let correct = (0..n)
        .filter(|&i| {
            let is_sample = i < g;
            match argmin(i, 0..n).filter(|&j| dist(i, j).is_finite()) {
                Some(j) => (j < g) == is_sample,
                // No surface: a failed sample, which a classifier tells apart.
                None => is_sample,
            }
        })
        .count();
    Some(SampleQuality {
        mmd,
        cov,
        nna: correct as f64 / n as f64,
        samples: samples.iter().filter(|s| !s.is_empty()).count(),
        references: references.iter().filter(|s| !s.is_empty()).count(),
    })
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::geometry::Volume;
    use crate::geometry::primitives::cuboid_sdf;

    /// A box of half-extents `h` centred at `c`, as a 24^3 TSDF's surface.
    fn box_shape(c: Vec3, h: Vec3, seed: u64) -> SampledSurface {
        let probe = Volume::filled(24, 0.0);
        let v = Volume::from_fn(24, |i, j, k| {
            cuboid_sdf(probe.cell_center(i, j, k), c - h, c + h).clamp(-0.1, 0.1)
        });
        SampledSurface::of_volume(&v, 300, seed)
    }

    /// Boxes of varied proportions, each shifted by `shift`.
    fn family(count: usize, shift: f32) -> Vec<SampledSurface> {
        (0..count)
            .map(|i| {
                let f = i as f32 / count as f32;
                let h = Vec3::new(
                    0.2 + 0.6 * f,
                    0.8 - 0.5 * f,
                    0.3 + 0.4 * (f * 7.0).sin().abs(),
                );
                box_shape(Vec3::splat(shift), h, i as u64)
            })
            .collect()
    }

    #[test]
    fn samples_like_the_references_cover_them_and_cannot_be_told_apart() {
        let references = family(12, 0.0);
        // The same proportions, each moved a little: every reference has its own sample.
        let good = family(12, 0.02);
        let q = sample_quality(&good, &references).expect("metrics");
        assert!(q.cov > 0.9, "{q:?}");
        assert!(q.nna <= 0.6, "{q:?}");
        assert_eq!((q.samples, q.references), (12, 12));
        // Twelve copies of one small blob: they cover one reference, and find each other.
        let blob: Vec<_> = (0..12)
            .map(|i| box_shape(Vec3::ZERO, Vec3::splat(0.15), 100 + i))
            .collect();
        let bad = sample_quality(&blob, &references).expect("metrics");
        assert!(bad.cov <= 1.0 / 12.0 + 1e-9, "{bad:?}");
        assert!(bad.nna > 0.9, "{bad:?}");
        assert!(bad.mmd > 2.0 * q.mmd, "{bad:?} vs {q:?}");
    }

    #[test]
    fn identical_sets_give_zero_mmd_and_full_coverage() {
        let references = family(6, 0.0);
        let twins = family(6, 0.0);
        let q = sample_quality(&twins, &references).expect("metrics");
        assert!(q.mmd < 1e-3, "{q:?}");
        assert_eq!(q.cov, 1.0);
        // Each shape's nearest other is its twin in the other set: every one misclassified.
        assert_eq!(q.nna, 0.0);
    }

    #[test]
    fn empty_sets_and_surfaceless_samples() {
        let references = family(4, 0.0);
        let empty = SampledSurface::of_volume(&Volume::filled(8, 0.1), 100, 0);
        assert!(empty.is_empty());
        assert!(sample_quality(&[], &references).is_none());
        assert!(sample_quality(&family(2, 0.0), &[]).is_none());
        assert!(sample_quality(std::slice::from_ref(&empty), &references).is_none());
        // A sample without a surface covers nothing and is told apart.
        let mut samples = family(4, 0.02);
        samples[0] = empty;
        let q = sample_quality(&samples, &references).expect("metrics");
        assert_eq!(q.samples, 3);
        assert!(q.cov <= 0.75 + 1e-9, "{q:?}");
        let full = sample_quality(&family(4, 0.02), &references).expect("metrics");
        assert!(q.nna > full.nna, "{q:?} vs {full:?}");
    }
}
