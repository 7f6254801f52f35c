//! Trilinear sampling of a feature volume at continuous cell coordinates, differentiable
//! with respect to the volume (a gather of the 8 corners and a weighted sum).

use candle_core::{Result, Tensor};
use glam::Vec3;

/// Samples `f` (`[1, C, n, n, n]`, axes x, y, z = dims 2, 3, 4) at `points` given in cell
/// coordinates (cell centres at integers; clamped to the volume). Returns `[C, points]`.
pub fn sample_trilinear(f: &Tensor, points: &[Vec3]) -> Result<Tensor> {
    let (b, c, nx, ny, nz) = f.dims5()?;
    if b != 1 {
        candle_core::bail!("sample_trilinear expects a batch of 1, got {b}");
    }
    let dims = [nx, ny, nz];
    let max = Vec3::new((nx - 1) as f32, (ny - 1) as f32, (nz - 1) as f32);
    let p = points.len();
    let mut index = Vec::with_capacity(8 * p);
    let mut weight = Vec::with_capacity(8 * p);
    for corner in 0..8 {
        for q in points {
            let q = q.clamp(Vec3::ZERO, max);
            let lo = q.floor();
            let frac = q - lo;
            let mut idx = [0usize; 3];
            let mut w = 1.0f32;
            for axis in 0..3 {
                let hi = corner >> axis & 1 == 1;
                let base = lo[axis] as usize;
                idx[axis] = if hi {
                    (base + 1).min(dims[axis] - 1)
                } else {
                    base
                };
                w *= if hi { frac[axis] } else { 1.0 - frac[axis] };
            }
            index.push(((idx[0] * ny + idx[1]) * nz + idx[2]) as u32);
            weight.push(w);
        }
    }
    let device = f.device();
    let index = Tensor::from_vec(index, 8 * p, device)?;
    let weight = Tensor::from_vec(weight, (1, 8, p), device)?.to_dtype(f.dtype())?;
    let flat = f.reshape((c, nx * ny * nz))?;
    let gathered = flat.index_select(&index, 1)?.reshape((c, 8, p))?;
    gathered.broadcast_mul(&weight)?.sum(1)
}
