//! Resampling of volumes `[batch, channels, d, h, w]` by a factor of 2 along each axis.
//!
//! - [`upsample_nearest2x`]: every voxel repeated into a 2x2x2 block (guided-diffusion's
//!   `Upsample` before its 3^3 convolution).
//! - [`avg_pool2x`]: the mean of each 2x2x2 block (the parameter-free `Downsample`; the learned
//!   one is a stride-2 [`super::Conv3d`], see [`super::Conv3dConfig::down`]).
//!
//! Each is the adjoint of the other up to a factor 8, which gives the backward passes. On the
//! CPU (f32, f64) they are custom ops parallel over planes; elsewhere they are composed of
//! candle ops (reshape, broadcast, sum), which candle differentiates itself.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor, WithDType, bail};
use rayon::prelude::*;

use super::profile::{self, OpKind};

/// Nearest-neighbour upsampling by 2: `[b, c, d, h, w] -> [b, c, 2d, 2h, 2w]`.
pub fn upsample_nearest2x(x: &Tensor) -> Result<Tensor> {
    let (b, c, d, h, w) = dims5(x, "upsample_nearest2x")?;
    if fast_path(x) {
        return x.contiguous()?.apply_op1(Upsample2x { scale: 1.0 });
    }
    x.reshape(vec![b, c, d, 1, h, 1, w, 1])?
        .broadcast_as(vec![b, c, d, 2, h, 2, w, 2])?
        .contiguous()?
        .reshape((b, c, 2 * d, 2 * h, 2 * w))
}

/// Average pooling over 2x2x2 blocks: `[b, c, d, h, w] -> [b, c, d/2, h/2, w/2]` (the sizes
/// must be even).
pub fn avg_pool2x(x: &Tensor) -> Result<Tensor> {
    let (b, c, d, h, w) = dims5(x, "avg_pool2x")?;
    if d % 2 != 0 || h % 2 != 0 || w % 2 != 0 {
        bail!("avg_pool2x: spatial sizes must be even, got {:?}", x.dims());
    }
    if fast_path(x) {
        return x.contiguous()?.apply_op1(AvgPool2x);
    }
    let (d2, h2, w2) = (d / 2, h / 2, w / 2);
    x.reshape(vec![b, c, d2, 2, h2, 2, w2, 2])?
        .sum(7)?
        .sum(5)?
        .sum(3)?
        .affine(0.125, 0.0)
}

fn dims5(x: &Tensor, op: &str) -> Result<(usize, usize, usize, usize, usize)> {
    match *x.dims() {
        [b, c, d, h, w] => Ok((b, c, d, h, w)),
        ref dims => bail!("{op}: input must be [batch, channels, d, h, w], got {dims:?}"),
    }
}

fn fast_path(x: &Tensor) -> bool {
    x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64)
}

/// Runs `$f::<T>` for the storage's float type.
macro_rules! dispatch {
    ($op:expr, $s:expr, $f:ident ( $($arg:expr),* )) => {
        match $s {
            CpuStorage::F32(v) => CpuStorage::F32($f::<f32>(v, $($arg),*)),
            CpuStorage::F64(v) => CpuStorage::F64($f::<f64>(v, $($arg),*)),
            other => bail!("{}: unsupported dtype {:?} (f32 or f64)", $op, other.dtype()),
        }
    };
}

/// The contiguous NCDHW input of a layout: (start offset, [b * c, d, h, w]).
fn planes(l: &Layout, op: &str) -> Result<(usize, [usize; 4])> {
    let Some((start, _)) = l.contiguous_offsets() else {
        bail!("{op}: input must be contiguous");
    };
    match *l.dims() {
        [b, c, d, h, w] => Ok((start, [b * c, d, h, w])),
        ref dims => bail!("{op}: input must be [batch, channels, d, h, w], got {dims:?}"),
    }
}

/// Repeats each voxel into a 2x2x2 block, times `scale`.
fn upsample<T: WithDType>(x: &[T], start: usize, [bc, d, h, w]: [usize; 4], scale: f64) -> Vec<T> {
    let x = &x[start..start + bc * d * h * w];
    let scale = T::from_f64(scale);
    let (h2, w2) = (2 * h, 2 * w);
    let mut y = vec![T::zero(); 8 * x.len()];
    // One output plane pair (2 planes of 2h x 2w) per input plane.
    y.par_chunks_mut(2 * h2 * w2)
        .zip(x.par_chunks(h * w))
        .for_each(|(out, src)| {
            let (top, bottom) = out.split_at_mut(h2 * w2);
            for (iy, src_row) in src.chunks_exact(w).enumerate() {
                let row = &mut top[2 * iy * w2..][..w2];
                for (pair, &v) in row.chunks_exact_mut(2).zip(src_row) {
                    pair[0] = v * scale;
                    pair[1] = v * scale;
                }
                let (first, second) = top[2 * iy * w2..][..2 * w2].split_at_mut(w2);
                second.copy_from_slice(first);
            }
            bottom.copy_from_slice(top);
        });
    y
}

/// Sums each 2x2x2 block times `scale`.
fn pool<T: WithDType>(x: &[T], start: usize, [bc, d, h, w]: [usize; 4], scale: f64) -> Vec<T> {
    let x = &x[start..start + bc * d * h * w];
    let (d2, h2, w2) = (d / 2, h / 2, w / 2);
    let scale = T::from_f64(scale);
    let mut y = vec![T::zero(); bc * d2 * h2 * w2];
    y.par_chunks_mut(h2 * w2)
        .zip(x.par_chunks(2 * h * w))
        .for_each(|(out, src)| {
            let (p0, p1) = src.split_at(h * w);
            for (oy, out_row) in out.chunks_exact_mut(w2).enumerate() {
                let rows = [
                    &p0[2 * oy * w..][..w],
                    &p0[(2 * oy + 1) * w..][..w],
                    &p1[2 * oy * w..][..w],
                    &p1[(2 * oy + 1) * w..][..w],
                ];
                for (ox, o) in out_row.iter_mut().enumerate() {
                    let mut acc = T::zero();
                    for r in &rows {
                        acc += r[2 * ox] + r[2 * ox + 1];
                    }
                    *o = acc * scale;
                }
            }
        });
    y
}

/// Custom op of [`upsample_nearest2x`] (times `scale`); its gradient sums each 2x2x2 block.
struct Upsample2x {
    scale: f64,
}

impl CustomOp1 for Upsample2x {
    fn name(&self) -> &'static str {
        "upsample-nearest-2x"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::Resample);
        let (start, p) = planes(l, self.name())?;
        let y = dispatch!(self.name(), s, upsample(start, p, self.scale));
        let dims = l.dims();
        Ok((y, (dims[0], dims[1], 2 * p[1], 2 * p[2], 2 * p[3]).into()))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let pool = SumPool2x { scale: self.scale };
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&pool)?))
    }
}

/// Custom op of [`avg_pool2x`]; its gradient spreads each value over its block, divided by 8.
struct AvgPool2x;

impl CustomOp1 for AvgPool2x {
    fn name(&self) -> &'static str {
        "avg-pool-2x"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        // Timed as the sum pool it runs.
        SumPool2x { scale: 0.125 }.cpu_fwd(s, l)
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let up = Upsample2x { scale: 0.125 };
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&up)?))
    }
}

/// Block sums times `scale` (no backward of its own: only used inside backward passes and
/// by [`AvgPool2x`]).
struct SumPool2x {
    scale: f64,
}

impl CustomOp1 for SumPool2x {
    fn name(&self) -> &'static str {
        "sum-pool-2x"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::Resample);
        let (start, p) = planes(l, self.name())?;
        if p[1] % 2 != 0 || p[2] % 2 != 0 || p[3] % 2 != 0 {
            bail!(
                "{}: spatial sizes must be even, got {:?}",
                self.name(),
                l.dims()
            );
        }
        let y = dispatch!(self.name(), s, pool(start, p, self.scale));
        let dims = l.dims();
        Ok((y, (dims[0], dims[1], p[1] / 2, p[2] / 2, p[3] / 2).into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testing::{flat, tensor};
    use candle_core::{Device, Var};

    #[test]
    fn upsample_matches_definition_and_composed_path() {
        let x = tensor(&[2, 3, 2, 3, 4], 1);
        let y = upsample_nearest2x(&x).unwrap();
        assert_eq!(y.dims(), [2, 3, 4, 6, 8]);
        let (xs, ys) = (flat(&x), flat(&y));
        for (i, v) in ys.iter().enumerate() {
            let (ox, oy, oz, bc) = (i % 8, (i / 8) % 6, (i / 48) % 4, i / 192);
            let src = ((bc * 2 + oz / 2) * 3 + oy / 2) * 4 + ox / 2;
            assert_eq!(*v, xs[src]);
        }
        // The composed path (non-CPU devices) agrees; exercised here through a f16 input.
        let composed = x
            .reshape(vec![2, 3, 2, 1, 3, 1, 4, 1])
            .unwrap()
            .broadcast_as(vec![2, 3, 2, 2, 3, 2, 4, 2])
            .unwrap()
            .contiguous()
            .unwrap()
            .reshape((2, 3, 4, 6, 8))
            .unwrap();
        assert_eq!(flat(&composed), ys);
        let y16 = upsample_nearest2x(&x.to_dtype(DType::F16).unwrap()).unwrap();
        let y16 = flat(&y16.to_dtype(DType::F64).unwrap());
        assert!(ys.iter().zip(&y16).all(|(a, b)| (a - b).abs() < 1e-2));
    }

    #[test]
    fn avg_pool_matches_definition_and_composed_path() {
        let x = tensor(&[2, 2, 4, 2, 6], 2);
        let y = avg_pool2x(&x).unwrap();
        assert_eq!(y.dims(), [2, 2, 2, 1, 3]);
        let (xs, ys) = (flat(&x), flat(&y));
        for (i, v) in ys.iter().enumerate() {
            let (ox, oz, bc) = (i % 3, (i / 3) % 2, i / 6);
            let mut want = 0.0;
            for dz in 0..2 {
                for dy in 0..2 {
                    for dx in 0..2 {
                        want += xs[((bc * 4 + 2 * oz + dz) * 2 + dy) * 6 + 2 * ox + dx];
                    }
                }
            }
            assert!((v - want / 8.0).abs() < 1e-12);
        }
        let y16 = avg_pool2x(&x.to_dtype(DType::F16).unwrap()).unwrap();
        let y16 = flat(&y16.to_dtype(DType::F64).unwrap());
        assert!(ys.iter().zip(&y16).all(|(a, b)| (a - b).abs() < 1e-2));
        assert!(avg_pool2x(&tensor(&[1, 1, 3, 2, 2], 3)).is_err());
        assert!(upsample_nearest2x(&tensor(&[1, 3, 2, 2], 3)).is_err());
    }

    /// Both ops are linear, so the gradient of `sum(op(x) * r)` is `op^T(r)`; check it against
    /// central differences (exact up to rounding for linear maps).
    #[test]
    fn gradients_match_finite_differences() {
        for (op, dims) in [
            (
                upsample_nearest2x as fn(&Tensor) -> Result<Tensor>,
                [1, 2, 2, 3, 2],
            ),
            (avg_pool2x, [2, 1, 2, 4, 4]),
        ] {
            let x0 = tensor(&dims, 4);
            let x = Var::from_tensor(&x0).unwrap();
            let y = op(x.as_tensor()).unwrap();
            let r = tensor(y.dims(), 5);
            let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let grad = flat(grads.get(&x).unwrap());
            let base = flat(&x0);
            let loss = |v: Vec<f64>| -> f64 {
                let t = Tensor::from_vec(v, &dims, &Device::Cpu).unwrap();
                let y = op(&t).unwrap();
                (y * &r)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f64>()
                    .unwrap()
            };
            for i in 0..base.len() {
                let (mut plus, mut minus) = (base.clone(), base.clone());
                plus[i] += 1e-3;
                minus[i] -= 1e-3;
                let fd = (loss(plus) - loss(minus)) / 2e-3;
                assert!((fd - grad[i]).abs() < 1e-9, "{i}: {fd} vs {}", grad[i]);
            }
        }
    }
}
