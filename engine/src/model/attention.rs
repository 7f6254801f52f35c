//! Self-attention over the cells of a volume (guided-diffusion's `AttentionBlock`): GroupNorm,
//! a 1^3 convolution to queries, keys and values, multi-head softmax attention over all cells
//! of the volume, a zero-initialised 1^3 output projection (so a fresh block is the identity)
//! and the residual. Tensors: `norm`, `qkv` (channels ordered q, k, v, each head-major) and
//! `proj_out`.

use candle_core::{D, IndexOp, Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::resblock::{norm, zero_conv3d};
use crate::nn::{Conv3d, Conv3dConfig, GroupNorm};

use crate::nn::profile::{self, OpKind};

/// Attention over the `d * h * w` cells of `[batch, c, d, h, w]`.
#[derive(Clone, Debug)]
pub struct AttentionBlock {
    norm: GroupNorm,
    qkv: Conv3d,
    proj: Conv3d,
    heads: usize,
}

impl AttentionBlock {
    /// A block over `channels` with `heads` heads (dividing `channels`).
    pub fn new(vb: VarBuilder, channels: usize, groups: usize, heads: usize) -> Result<Self> {
        if heads == 0 || !channels.is_multiple_of(heads) {
            candle_core::bail!("{heads} attention heads do not divide {channels} channels");
        }
        Ok(Self {
            norm: norm(vb.pp("norm"), channels, groups)?,
            qkv: Conv3d::new(
                vb.pp("qkv"),
                channels,
                3 * channels,
                1,
                Conv3dConfig::same(1),
            )?,
            proj: zero_conv3d(vb.pp("proj_out"), channels, channels, 1)?,
            heads,
        })
    }
}

/// Softmax over the last dimension, differentiable (the maximum is a constant shift).
fn softmax_last(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

impl Module for AttentionBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, d, h, w) = x.dims5()?;
        let n = d * h * w;
        let dh = c / self.heads;
        let qkv = self
            .qkv
            .forward(&self.norm.forward(x)?)?
            .reshape((b, 3, self.heads, dh, n))?;
        // The attention proper (its norm and 1x1 convolutions are timed as such).
        let timer = profile::timer(OpKind::AttentionForward);
        // [b, heads, n, dh] queries and values, [b, heads, dh, n] keys.
        let q = qkv.i((.., 0))?.transpose(2, 3)?.contiguous()?;
        let k = qkv.i((.., 1))?.contiguous()?;
        let v = qkv.i((.., 2))?.transpose(2, 3)?.contiguous()?;
        let weights = softmax_last(&(q.matmul(&k)? * (1.0 / (dh as f64).sqrt()))?)?;
        let out = weights
            .matmul(&v)?
            .transpose(2, 3)?
            .contiguous()?
            .reshape((b, c, d, h, w))?;
        drop(timer);
        x + self.proj.forward(&out)?
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn block(heads: usize) -> (AttentionBlock, VarMap) {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F64, &dev);
        let block = AttentionBlock::new(vb, 4, 2, heads).expect("builds");
        for v in varmap.all_vars() {
            let noise = v.as_tensor().randn_like(0.0, 0.5).expect("noise");
            v.set(&noise).expect("set");
        }
        (block, varmap)
    }

    /// The attention written out cell by cell.
    fn naive(block: &AttentionBlock, x: &Tensor) -> Vec<f64> {
        let (_, c, d, h, w) = x.dims5().expect("dims");
        let n = d * h * w;
        let heads = block.heads;
        let dh = c / heads;
        let qkv = block
            .qkv
            .forward(&block.norm.forward(x).expect("norm"))
            .expect("qkv")
            .flatten_all()
            .expect("flat")
            .to_vec1::<f64>()
            .expect("vec");
        let at = |part: usize, head: usize, ch: usize, cell: usize| {
            qkv[((part * heads + head) * dh + ch) * n + cell]
        };
        let mut out = vec![0.0; c * n];
        for head in 0..heads {
            for i in 0..n {
                let logits: Vec<f64> = (0..n)
                    .map(|j| {
                        (0..dh)
                            .map(|ch| at(0, head, ch, i) * at(1, head, ch, j))
                            .sum::<f64>()
                            / (dh as f64).sqrt()
                    })
                    .collect();
                let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = logits.iter().map(|l| (l - max).exp()).collect();
                let total: f64 = e.iter().sum();
                for ch in 0..dh {
                    out[(head * dh + ch) * n + i] =
                        (0..n).map(|j| e[j] / total * at(2, head, ch, j)).sum();
                }
            }
        }
        let out = Tensor::from_vec(out, (1, c, d, h, w), x.device()).expect("t");
        (x + block.proj.forward(&out).expect("proj"))
            .expect("add")
            .flatten_all()
            .expect("flat")
            .to_vec1::<f64>()
            .expect("vec")
    }

    #[test]
    fn matches_the_naive_attention() {
        for heads in [1, 2] {
            let (block, _) = block(heads);
            let x = Tensor::randn(0f64, 1.0, (1, 4, 2, 3, 2), &Device::Cpu).expect("x");
            let got = block
                .forward(&x)
                .expect("forward")
                .flatten_all()
                .expect("flat")
                .to_vec1::<f64>()
                .expect("vec");
            let want = naive(&block, &x);
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-10, "{heads} heads: {a} vs {b}");
            }
        }
    }

    #[test]
    fn input_gradient_matches_finite_differences() {
        let (block, _) = block(2);
        let x0 = Tensor::randn(0f64, 1.0, (1, 4, 2, 2, 2), &Device::Cpu).expect("x");
        let probe = Tensor::randn(0f64, 1.0, (1, 4, 2, 2, 2), &Device::Cpu).expect("probe");
        let loss = |x: &Tensor| {
            (block.forward(x).expect("forward") * &probe)
                .expect("mul")
                .sum_all()
                .expect("sum")
        };
        let x = Var::from_tensor(&x0).expect("var");
        let grads = loss(x.as_tensor()).backward().expect("backward");
        let g = grads
            .get(x.as_tensor())
            .expect("gradient")
            .flatten_all()
            .expect("flat")
            .to_vec1::<f64>()
            .expect("vec");
        let base = x0
            .flatten_all()
            .expect("flat")
            .to_vec1::<f64>()
            .expect("vec");
        let h = 1e-6;
        for i in [0, 5, 13, 22, 31] {
            let mut plus = base.clone();
            plus[i] += h;
            let mut minus = base.clone();
            minus[i] -= h;
            let at = |v: Vec<f64>| {
                loss(&Tensor::from_vec(v, x0.dims(), &Device::Cpu).expect("t"))
                    .to_scalar::<f64>()
                    .expect("s")
            };
            let fd = (at(plus) - at(minus)) / (2.0 * h);
            assert!(
                (fd - g[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                "cell {i}: {fd} vs {}",
                g[i]
            );
        }
    }

    #[test]
    fn a_fresh_block_is_the_identity_and_heads_must_divide() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
        let block = AttentionBlock::new(vb.pp("a"), 4, 2, 2).expect("builds");
        let x = Tensor::randn(0f32, 1.0, (1, 4, 2, 2, 2), &dev).expect("x");
        let y = block.forward(&x).expect("forward");
        let diff = (y - &x)
            .expect("sub")
            .abs()
            .expect("abs")
            .max_all()
            .expect("max")
            .to_scalar::<f32>()
            .expect("s");
        assert_eq!(diff, 0.0);
        assert!(AttentionBlock::new(vb.pp("b"), 4, 2, 3).is_err());
    }
}
