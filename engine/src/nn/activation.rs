//! SiLU (`x * sigmoid(x)`) as one fused, multi-threaded pass forward and one backward, on
//! the CPU. candle's own `silu` runs single-threaded and its gradient as nine element-wise
//! passes (negate, exp, add, reciprocal, subtract, two products, two sums), each allocating a
//! tensor the size of the activation: on the detail decoder's 32^3 volumes at batch 8 that
//! was a large part of a training step's "other" time. On other devices [`silu`] is candle's.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, Device, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

use super::profile::{self, OpKind};

/// Elements per parallel chunk (large enough to amortise a task, small enough to share).
const CHUNK: usize = 1 << 14;

/// `x * sigmoid(x)`, with its gradient through candle's autograd.
pub fn silu(x: &Tensor) -> Result<Tensor> {
    if !matches!(x.device(), Device::Cpu) {
        return x.silu();
    }
    x.contiguous()?.apply_op1(Silu)
}

/// The sigmoid of `x`.
fn sigmoid<T: num_traits::Float>(x: T) -> T {
    T::one() / (T::one() + (-x).exp())
}

fn contiguous<'a, T>(s: &'a [T], l: &Layout, what: &str) -> Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s[a..b]),
        None => bail!("silu: {what} must be contiguous"),
    }
}

/// The forward custom op.
struct Silu;

impl CustomOp1 for Silu {
    fn name(&self) -> &'static str {
        "silu-fused"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::Silu);
        fn run<T: num_traits::Float + Send + Sync>(x: &[T]) -> Vec<T> {
            let mut y = vec![T::zero(); x.len()];
            y.par_chunks_mut(CHUNK)
                .zip(x.par_chunks(CHUNK))
                .for_each(|(y, x)| {
                    for (y, &x) in y.iter_mut().zip(x) {
                        *y = x * sigmoid(x);
                    }
                });
            y
        }
        let y = match s {
            CpuStorage::F32(x) => CpuStorage::F32(run(contiguous(x, l, "input")?)),
            CpuStorage::F64(x) => CpuStorage::F64(run(contiguous(x, l, "input")?)),
            other => bail!("silu: unsupported dtype {:?} (f32 or f64)", other.dtype()),
        };
        Ok((y, l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(arg.apply_op2_no_bwd(
            &grad_res.contiguous()?,
            &SiluBackward,
        )?))
    }
}

/// `(x, dy) -> dy * sigmoid(x) * (1 + x * (1 - sigmoid(x)))`.
struct SiluBackward;

impl CustomOp2 for SiluBackward {
    fn name(&self) -> &'static str {
        "silu-fused-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::Silu);
        if l1.dims() != l2.dims() {
            bail!(
                "silu backward: gradient {:?} vs input {:?}",
                l2.dims(),
                l1.dims()
            );
        }
        fn run<T: num_traits::Float + Send + Sync>(x: &[T], dy: &[T]) -> Vec<T> {
            let mut dx = vec![T::zero(); x.len()];
            dx.par_chunks_mut(CHUNK)
                .zip(x.par_chunks(CHUNK).zip(dy.par_chunks(CHUNK)))
                .for_each(|(dx, (x, dy))| {
                    for ((dx, &x), &dy) in dx.iter_mut().zip(x).zip(dy) {
                        let s = sigmoid(x);
                        *dx = dy * s * (T::one() + x * (T::one() - s));
                    }
                });
            dx
        }
        let dx = match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(dy)) => CpuStorage::F32(run(
                contiguous(x, l1, "input")?,
                contiguous(dy, l2, "gradient")?,
            )),
            (CpuStorage::F64(x), CpuStorage::F64(dy)) => CpuStorage::F64(run(
                contiguous(x, l1, "input")?,
                contiguous(dy, l2, "gradient")?,
            )),
            _ => bail!("silu backward: input and gradient must both be f32 or f64"),
        };
        Ok((dx, l1.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Var};

    #[test]
    fn fused_silu_and_its_gradient_match_candles() {
        let dev = Device::Cpu;
        // Large enough for several parallel chunks, with a strided (non-contiguous) view.
        let base = Tensor::randn(0f64, 3.0, (2, 3, 40, 40, 9), &dev).expect("x");
        let x = Var::from_tensor(&base.transpose(2, 4).expect("view")).expect("var");
        let w = Tensor::randn(0f64, 1.0, x.as_tensor().shape(), &dev).expect("w");
        let ours = silu(x.as_tensor()).expect("silu");
        let reference = x.as_tensor().silu().expect("candle silu");
        let diff = |a: &Tensor, b: &Tensor| {
            (a - b)
                .expect("diff")
                .abs()
                .expect("abs")
                .max_all()
                .expect("max")
                .to_scalar::<f64>()
                .expect("scalar")
        };
        assert!(diff(&ours, &reference) < 1e-12);
        let g_ours = (ours * &w)
            .expect("mul")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("bwd");
        let g_ref = (reference * &w)
            .expect("mul")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("bwd");
        let (a, b) = (
            g_ours.get(x.as_tensor()).expect("grad"),
            g_ref.get(x.as_tensor()).expect("grad"),
        );
        assert!(diff(a, b) < 1e-12, "gradients differ by {}", diff(a, b));
        // And a finite difference at a few points, in f64.
        let xs: Vec<f64> = vec![-6.0, -1.3, -0.2, 0.0, 0.4, 2.5, 9.0];
        let t = Var::from_vec(xs.clone(), xs.len(), &dev).expect("t");
        let g = silu(t.as_tensor())
            .expect("silu")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("bwd");
        let g: Vec<f64> = g.get(t.as_tensor()).expect("grad").to_vec1().expect("vec");
        let f = |v: f64| v / (1.0 + (-v).exp());
        for (x, g) in xs.iter().zip(g) {
            let fd = (f(x + 1e-6) - f(x - 1e-6)) / 2e-6;
            assert!((fd - g).abs() < 1e-7, "at {x}: {g} vs {fd}");
        }
        assert_eq!(
            silu(&Tensor::zeros(4, DType::F32, &dev).expect("z"))
                .expect("f32")
                .dtype(),
            DType::F32
        );
    }
}
