//! A per-channel bias added to a volume `[batch, channels, ...]` as one multi-threaded pass,
//! with its gradient as one parallel per-channel sum. candle's `broadcast_add` runs the
//! bias's gradient as a single-threaded strided reduction over the batch and every voxel,
//! which on the detail decoder's 32^3 volumes at batch 8 cost more than the convolution it
//! follows. On other devices [`add_channel_bias`] is candle's `broadcast_add`.

use candle_core::backend::BackendStorage;
use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, Device, Layout, Result, Shape, Tensor, WithDType, bail,
};
use rayon::prelude::*;

use super::profile::{self, OpKind};

/// `x + bias` with `bias` `[channels]` broadcast over the batch and the spatial axes of `x`
/// `[batch, channels, ...]`, with gradients for both.
pub fn add_channel_bias(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let dims = x.dims();
    if dims.len() < 2 || bias.dims() != [dims[1]] {
        bail!(
            "channel bias: bias {:?} does not match the channels of {:?}",
            bias.dims(),
            dims
        );
    }
    if !matches!(x.device(), Device::Cpu) {
        let mut shape = vec![1; dims.len()];
        shape[1] = dims[1];
        return x.broadcast_add(&bias.reshape(shape)?);
    }
    x.contiguous()?.apply_op2(&bias.contiguous()?, BiasAdd)
}

/// Adds `bias[c]` to every voxel of channel `c` of `y` (`[b, c, vol]`, `vol` voxels per
/// channel), in place, parallel over the channel planes (a convolution's output gets its
/// bias this way where its kernel does not add it).
pub(super) fn add_bias_in_place<T: WithDType>(y: &mut [T], bias: &[T], vol: usize) {
    let c = bias.len();
    y.par_chunks_mut(vol).enumerate().for_each(|(plane, p)| {
        let b = bias[plane % c];
        for v in p {
            *v += b;
        }
    });
}

/// `(batch, channels, voxels per channel)` of a `[b, c, ...]` layout.
fn planes(l: &Layout) -> (usize, usize, usize) {
    let d = l.dims();
    (d[0], d[1], d[2..].iter().product())
}

fn contiguous<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [T]> {
    super::contiguous_slice(s, l, "channel bias", what)
}

/// The forward custom op: `(x, bias) -> x + bias`.
struct BiasAdd;

impl CustomOp2 for BiasAdd {
    fn name(&self) -> &'static str {
        "channel-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::Bias);
        let (_, c, v) = planes(l1);
        fn run<T: WithDType>(x: &[T], bias: &[T], c: usize, v: usize) -> Vec<T> {
            let mut y = vec![T::zero(); x.len()];
            y.par_chunks_mut(v)
                .zip(x.par_chunks(v))
                .enumerate()
                .for_each(|(plane, (y, x))| {
                    let b = bias[plane % c];
                    for (y, &x) in y.iter_mut().zip(x) {
                        *y = x + b;
                    }
                });
            y
        }
        let y = match s1.dtype() {
            candle_core::DType::F32 => CpuStorage::F32(run(
                contiguous::<f32>(s1, l1, "input")?,
                contiguous::<f32>(s2, l2, "bias")?,
                c,
                v,
            )),
            candle_core::DType::F64 => CpuStorage::F64(run(
                contiguous::<f64>(s1, l1, "input")?,
                contiguous::<f64>(s2, l2, "bias")?,
                c,
                v,
            )),
            dt => bail!("channel bias: unsupported dtype {dt:?} (f32 or f64)"),
        };
        Ok((y, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dx = x.track_op().then(|| grad_res.clone());
        let db = if bias.track_op() {
            Some(channel_sums(grad_res)?)
        } else {
            None
        };
        Ok((dx, db))
    }
}

/// Each channel's sum of `t` `[b, c, ...]` over the batch and its voxels, `[c]` (in f64; not
/// differentiated): the gradient of a per-channel bias.
pub(super) fn channel_sums(t: &Tensor) -> Result<Tensor> {
    t.contiguous()?.apply_op1_no_bwd(&ChannelSums)
}

/// `[b, c, ...] -> [c]`: each channel's sum over the batch and its voxels (in f64).
struct ChannelSums;

impl CustomOp1 for ChannelSums {
    fn name(&self) -> &'static str {
        "channel-sums"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::Bias);
        let (b, c, v) = planes(l);
        fn run<T: WithDType>(dy: &[T], b: usize, c: usize, v: usize) -> Vec<T> {
            (0..c)
                .into_par_iter()
                .map(|ch| {
                    let mut sum = 0f64;
                    for n in 0..b {
                        let start = (n * c + ch) * v;
                        sum += dy[start..start + v].iter().map(|x| x.to_f64()).sum::<f64>();
                    }
                    T::from_f64(sum)
                })
                .collect()
        }
        let sums = match s.dtype() {
            candle_core::DType::F32 => {
                CpuStorage::F32(run(contiguous::<f32>(s, l, "gradient")?, b, c, v))
            }
            candle_core::DType::F64 => {
                CpuStorage::F64(run(contiguous::<f64>(s, l, "gradient")?, b, c, v))
            }
            dt => bail!("channel sums: unsupported dtype {dt:?} (f32 or f64)"),
        };
        Ok((sums, c.into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Var};

    #[test]
    fn the_bias_and_its_gradients_match_candles_broadcast_add() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::randn(0f64, 1.0, (3, 4, 5, 6, 7), &dev).expect("x"))
            .expect("var");
        let b = Var::from_tensor(&Tensor::randn(0f64, 1.0, 4, &dev).expect("b")).expect("var");
        let w = Tensor::randn(0f64, 1.0, (3, 4, 5, 6, 7), &dev).expect("w");
        let ours = add_channel_bias(x.as_tensor(), b.as_tensor()).expect("ours");
        let reference = x
            .as_tensor()
            .broadcast_add(&b.as_tensor().reshape((1, 4, 1, 1, 1)).expect("r"))
            .expect("ref");
        let max_diff = |a: &Tensor, r: &Tensor| {
            (a - r)
                .expect("d")
                .abs()
                .expect("a")
                .max_all()
                .expect("m")
                .to_scalar::<f64>()
                .expect("s")
        };
        assert!(max_diff(&ours, &reference) < 1e-12);
        let loss = |y: Tensor| (y * &w).expect("mul").sum_all().expect("sum");
        let g1 = loss(ours).backward().expect("bwd");
        let g2 = loss(reference).backward().expect("bwd");
        for v in [&x, &b] {
            let (a, r) = (
                g1.get(v.as_tensor()).expect("grad"),
                g2.get(v.as_tensor()).expect("grad"),
            );
            assert!(max_diff(a, r) < 1e-9, "{}", max_diff(a, r));
        }
        let err = add_channel_bias(
            x.as_tensor(),
            &Tensor::zeros(3, DType::F64, &dev).expect("z"),
        )
        .expect_err("wrong channels");
        assert!(err.to_string().contains("channels"), "{err}");
    }
}
