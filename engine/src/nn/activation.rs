//! SiLU (`x * sigmoid(x)`) as one fused, multi-threaded pass forward and one backward, on
//! the CPU. candle's own `silu` runs single-threaded and its gradient as nine element-wise
//! passes (negate, exp, add, reciprocal, subtract, two products, two sums), each allocating a
//! tensor the size of the activation: on the detail decoder's 32^3 volumes at batch 8 that
//! was a large part of a training step's "other" time. On other devices [`silu`] is candle's.

use candle_core::backend::BackendStorage;
use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, DType, Device, Layout, Result, Shape, Tensor, bail,
};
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

/// The element types the fused kernels run on, with their sigmoid.
pub(super) trait Sigmoid: num_traits::Float + Send + Sync {
    /// `1 / (1 + exp(-x))`.
    fn sigmoid(self) -> Self;
}

impl Sigmoid for f64 {
    fn sigmoid(self) -> Self {
        1.0 / (1.0 + (-self).exp())
    }
}

impl Sigmoid for f32 {
    /// With [`exp_f32`], which the compiler vectorises (libm's `expf` is a call per element).
    #[inline(always)]
    fn sigmoid(self) -> Self {
        1.0 / (1.0 + exp_f32(-self))
    }
}

/// `e^x` for f32 to within 2 ulp on the range where it is finite: `2^k e^f` with `k` the
/// nearest integer to `x log2(e)`, `f = x - k ln2` (`|f| <= ln2 / 2`, ln2 split in two parts
/// so the reduction is exact) by its degree-7 Taylor polynomial, and `2^k` written into the
/// exponent bits; `x` is clamped to where the result stays a normal f32 (`e^-87.3` to
/// `e^88`). Branch-free, so a loop over it vectorises.
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    // ln2 = LN2_HI + LN2_LO, LN2_HI with few enough bits that k * LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.3, 88.0);
    // Round to nearest by the 1.5 * 2^23 trick (plain adds: `floor` is a libm call on the
    // default x86-64 target, which has no SSE4.1 rounding instruction).
    const ROUND: f32 = 12_582_912.0;
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let k = shifted - ROUND;
    let f = (x - k * LN2_HI) - k * LN2_LO;
    // e^f (Horner; the terms are f^i / i!).
    let p = 1.0
        + f * (1.0
            + f * (0.5
                + f * (1.0 / 6.0
                    + f * (1.0 / 24.0
                        + f * (1.0 / 120.0 + f * (1.0 / 720.0 + f * (1.0 / 5040.0)))))));
    // k as an integer from the bits of `shifted` (1.5 * 2^23 + k: k sits in the low mantissa
    // bits), not by `k as i32`: that cast saturates, and its checks keep the loop scalar.
    let k_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    f32::from_bits(k_bits.wrapping_add(127) << 23) * p
}

fn contiguous<'a, T: candle_core::WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> Result<&'a [T]> {
    super::contiguous_slice(s, l, "silu", what)
}

/// The forward custom op.
struct Silu;

impl CustomOp1 for Silu {
    fn name(&self) -> &'static str {
        "silu-fused"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::Silu);
        fn run<T: Sigmoid>(x: &[T]) -> Vec<T> {
            // Collected in place (no zero-filled buffer first).
            x.par_iter()
                .with_min_len(CHUNK)
                .map(|&x| x * x.sigmoid())
                .collect()
        }
        let y = match s.dtype() {
            DType::F32 => CpuStorage::F32(run(contiguous::<f32>(s, l, "input")?)),
            DType::F64 => CpuStorage::F64(run(contiguous::<f64>(s, l, "input")?)),
            dt => bail!("silu: unsupported dtype {dt:?} (f32 or f64)"),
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
        fn run<T: Sigmoid>(x: &[T], dy: &[T]) -> Vec<T> {
            x.par_iter()
                .zip(dy.par_iter())
                .with_min_len(CHUNK)
                .map(|(&x, &dy)| {
                    let s = x.sigmoid();
                    dy * s * (T::one() + x * (T::one() - s))
                })
                .collect()
        }
        let dx = match (s1.dtype(), s2.dtype()) {
            (DType::F32, DType::F32) => CpuStorage::F32(run(
                contiguous::<f32>(s1, l1, "input")?,
                contiguous::<f32>(s2, l2, "gradient")?,
            )),
            (DType::F64, DType::F64) => CpuStorage::F64(run(
                contiguous::<f64>(s1, l1, "input")?,
                contiguous::<f64>(s2, l2, "gradient")?,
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

    #[test]
    fn the_f32_exp_is_within_two_ulp_where_it_is_finite() {
        let mut worst = 0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let (ours, exact) = (f64::from(exp_f32(x)), f64::from(x).exp());
            worst = worst.max((ours - exact).abs() / exact);
            x += 0.0137;
        }
        assert!(
            worst < 2.0 * f64::from(f32::EPSILON),
            "relative error {worst}"
        );
        assert_eq!(exp_f32(0.0), 1.0);
        assert!(exp_f32(-1000.0) > 0.0 && exp_f32(-1000.0) < 1e-37);
        assert!(exp_f32(1000.0).is_finite());
        // The f32 SiLU and its gradient against f64.
        let dev = Device::Cpu;
        let xs: Vec<f32> = (0..2000).map(|i| (i as f32 - 1000.0) * 0.013).collect();
        let t = Var::from_vec(xs.clone(), xs.len(), &dev).expect("t");
        let y: Vec<f32> = silu(t.as_tensor()).expect("silu").to_vec1().expect("y");
        let g = silu(t.as_tensor())
            .expect("silu")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("g");
        let g: Vec<f32> = g.get(t.as_tensor()).expect("grad").to_vec1().expect("g");
        for ((&x, &y), &g) in xs.iter().zip(&y).zip(&g) {
            let x = f64::from(x);
            let s = 1.0 / (1.0 + (-x).exp());
            assert!(
                (f64::from(y) - x * s).abs() <= 1e-6 * (1.0 + (x * s).abs()),
                "at {x}"
            );
            let dg = s * (1.0 + x * (1.0 - s));
            assert!((f64::from(g) - dg).abs() <= 1e-6, "gradient at {x}");
        }
    }
}
