//! Exact Euclidean distance transform of a 3D boolean grid (Felzenszwalb & Huttenlocher's
//! lower-envelope algorithm, one separable pass per axis, lines in parallel with rayon).

use rayon::prelude::*;

/// Squared distance (in voxel units) from every voxel centre to the nearest voxel centre whose
/// mask value equals `target`. Voxels are x-major: `(x * dims[1] + y) * dims[2] + z`.
/// Where no voxel equals `target`, every distance is `f32::INFINITY`.
pub fn squared_distance_to(mask: &[bool], dims: [usize; 3], target: bool) -> Vec<f32> {
    assert_eq!(
        mask.len(),
        dims[0] * dims[1] * dims[2],
        "mask size must match dims"
    );
    let mut d: Vec<f32> = mask
        .iter()
        .map(|&m| if m == target { 0.0 } else { f32::INFINITY })
        .collect();
    let [nx, ny, nz] = dims;
    // z lines are contiguous.
    d.par_chunks_mut(nz)
        .for_each_init(|| Scratch::new(nz), |s, line| transform_line(line, s));
    // y lines: for each x slab, gather columns.
    d.par_chunks_mut(ny * nz).for_each_init(
        || (Scratch::new(ny), vec![0.0f32; ny]),
        |(s, buf), slab| {
            for z in 0..nz {
                for y in 0..ny {
                    buf[y] = slab[y * nz + z];
                }
                transform_line(buf, s);
                for y in 0..ny {
                    slab[y * nz + z] = buf[y];
                }
            }
        },
    );
    // x lines: stride ny * nz; work on (y, z) columns in parallel by transposing blocks.
    let plane = ny * nz;
    let columns: Vec<Vec<f32>> = (0..plane)
        .into_par_iter()
        .map_init(
            || Scratch::new(nx),
            |s, yz| {
                let mut buf: Vec<f32> = (0..nx).map(|x| d[x * plane + yz]).collect();
                transform_line(&mut buf, s);
                buf
            },
        )
        .collect();
    for (yz, col) in columns.iter().enumerate() {
        for (x, &v) in col.iter().enumerate() {
            d[x * plane + yz] = v;
        }
    }
    d
}

struct Scratch {
    v: Vec<usize>,
    z: Vec<f32>,
    f: Vec<f32>,
}

impl Scratch {
    fn new(n: usize) -> Self {
        Self {
            v: vec![0; n],
            z: vec![0.0; n + 1],
            f: vec![0.0; n],
        }
    }
}

/// In-place 1D squared distance transform of sampled function `line`.
fn transform_line(line: &mut [f32], s: &mut Scratch) {
    let n = line.len();
    s.f.copy_from_slice(line);
    let f = &s.f;
    let (v, z) = (&mut s.v, &mut s.z);
    // Find the first finite sample; an all-infinite line stays infinite.
    let Some(first) = f.iter().position(|x| x.is_finite()) else {
        return;
    };
    let mut k = 0usize;
    v[0] = first;
    z[0] = f32::NEG_INFINITY;
    z[1] = f32::INFINITY;
    for q in first + 1..n {
        if !f[q].is_finite() {
            continue;
        }
        // z[0] is -inf, so the loop always ends with k >= 0.
        loop {
            let p = v[k];
            let sq = ((f[q] + (q * q) as f32) - (f[p] + (p * p) as f32)) / (2.0 * (q - p) as f32);
            if sq <= z[k] {
                k -= 1;
            } else {
                k += 1;
                v[k] = q;
                z[k] = sq;
                z[k + 1] = f32::INFINITY;
                break;
            }
        }
    }
    let mut k = 0usize;
    for (q, out) in line.iter_mut().enumerate() {
        while z[k + 1] < q as f32 {
            k += 1;
        }
        let p = v[k];
        let dq = q as f32 - p as f32;
        *out = dq * dq + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    #[test]
    fn matches_brute_force_on_random_masks() {
        let mut rng = StdRng::seed_from_u64(3);
        let dims = [7, 9, 6];
        for trial in 0..5 {
            let density = 0.02 + 0.1 * trial as f64;
            let mask: Vec<bool> = (0..dims[0] * dims[1] * dims[2])
                .map(|_| rng.random_bool(density))
                .collect();
            let d = squared_distance_to(&mask, dims, true);
            let idx = |x: usize, y: usize, z: usize| (x * dims[1] + y) * dims[2] + z;
            for x in 0..dims[0] {
                for y in 0..dims[1] {
                    for z in 0..dims[2] {
                        let mut best = f32::INFINITY;
                        for a in 0..dims[0] {
                            for b in 0..dims[1] {
                                for c in 0..dims[2] {
                                    if mask[idx(a, b, c)] {
                                        let dd = (x as f32 - a as f32).powi(2)
                                            + (y as f32 - b as f32).powi(2)
                                            + (z as f32 - c as f32).powi(2);
                                        best = best.min(dd);
                                    }
                                }
                            }
                        }
                        assert_eq!(d[idx(x, y, z)], best, "at {x},{y},{z}");
                    }
                }
            }
        }
    }

    #[test]
    fn empty_target_is_infinite() {
        let d = squared_distance_to(&[false; 8], [2, 2, 2], true);
        assert!(d.iter().all(|v| v.is_infinite()));
    }
}
