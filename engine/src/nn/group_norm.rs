//! Group normalisation over volumes `[batch, channels, d, h, w]` (any rank >= 3).
//!
//! candle-nn's `GroupNorm` reshapes to `[batch, groups, rest]`, so it already handles 5D
//! volumes, and candle differentiates it; but it is composed of about ten candle ops, each a
//! full pass over the volume with a fresh allocation: on `[1, 64, 32, 32, 32]` in
//! `benches/nn.rs` it took 15 ms forward and 117 ms backward (more than the 3^3 convolution of
//! that volume), against 4.7 ms and 11.5 ms for the fused op. [`GroupNorm`] here is the same layer
//! (same tensors `weight` and `bias`, the same biased variance) fused into one custom op on
//! the CPU for f32/f64: a statistics pass and a write pass forward; backward, one pass for the
//! per-channel sums and one for the input gradient, all parallel over (batch, group) blocks and
//! accumulated in f64. Other devices and dtypes use candle-nn's composed version.

use candle_core::backend::BackendStorage;
use candle_core::{
    CpuStorage, CustomOp3, DType, Layout, Module, Result, Shape, Tensor, WithDType, bail,
};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use super::profile::{self, OpKind};

/// Groups and epsilon of a [`GroupNorm`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GroupNormConfig {
    /// Number of channel groups; must divide the channel count.
    pub num_groups: usize,
    /// Added to the variance before the square root.
    pub eps: f64,
}

impl Default for GroupNormConfig {
    /// guided-diffusion's `GroupNorm32`: 32 groups, eps 1e-5.
    fn default() -> Self {
        Self {
            num_groups: 32,
            eps: 1e-5,
        }
    }
}

/// Group normalisation with a per-channel affine map: per (batch item, group of channels),
/// `(x - mean) / sqrt(var + eps) * weight[c] + bias[c]`, the variance biased (as PyTorch).
#[derive(Clone, Debug)]
pub struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    cfg: GroupNormConfig,
}

impl GroupNorm {
    /// A layer from its `weight` and `bias` (both `[channels]`); fails when the groups do not
    /// divide the channels.
    pub fn new(weight: Tensor, bias: Tensor, cfg: GroupNormConfig) -> Result<Self> {
        let c = weight.dims1()?;
        if bias.dims() != [c] {
            bail!("group_norm: bias has shape {:?}, weight [{c}]", bias.dims());
        }
        if cfg.num_groups == 0 || !c.is_multiple_of(cfg.num_groups) {
            bail!(
                "group_norm: num_groups ({}) must divide num_channels ({c})",
                cfg.num_groups
            );
        }
        Ok(Self { weight, bias, cfg })
    }

    /// The per-channel scale, `[channels]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The per-channel shift, `[channels]`.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// Groups and epsilon.
    pub fn config(&self) -> GroupNormConfig {
        self.cfg
    }

    /// The same layer composed of candle ops (candle-nn's `GroupNorm`), for devices and
    /// dtypes the fused op does not cover.
    fn composed(&self) -> Result<candle_nn::GroupNorm> {
        candle_nn::GroupNorm::new(
            self.weight.clone(),
            self.bias.clone(),
            self.weight.dims1()?,
            self.cfg.num_groups,
            self.cfg.eps,
        )
    }
}

impl Module for GroupNorm {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let dims = xs.dims();
        if dims.len() < 3 {
            bail!("group_norm: input must be [batch, channels, ...], got {dims:?}");
        }
        let c = self.weight.dims1()?;
        if dims[1] != c {
            bail!(
                "group_norm: input {dims:?} has {} channels, the layer {c}",
                dims[1]
            );
        }
        let fused = xs.device().is_cpu()
            && matches!(xs.dtype(), DType::F32 | DType::F64)
            && self.weight.dtype() == xs.dtype()
            && self.bias.dtype() == xs.dtype();
        if !fused {
            return self.composed()?.forward(xs);
        }
        xs.contiguous()?.apply_op3(
            &self.weight.contiguous()?,
            &self.bias.contiguous()?,
            GroupNormOp {
                groups: self.cfg.num_groups,
                eps: self.cfg.eps,
            },
        )
    }
}

/// Loads or initialises a [`GroupNorm`] over `num_channels` channels from `vb`: tensors
/// `weight` (init 1) and `bias` (init 0), both `[num_channels]`. Fails when the groups do not
/// divide the channels.
pub fn group_norm(vb: VarBuilder, num_channels: usize, cfg: GroupNormConfig) -> Result<GroupNorm> {
    let weight = vb.get_with_hints(num_channels, "weight", candle_nn::Init::Const(1.0))?;
    let bias = vb.get_with_hints(num_channels, "bias", candle_nn::Init::Const(0.0))?;
    GroupNorm::new(weight, bias, cfg)
}

/// `(x, weight, bias) -> y`.
#[derive(Clone, Copy, Debug)]
struct GroupNormOp {
    groups: usize,
    eps: f64,
}

/// `(x, weight, dy) -> [dx, dweight, dbias]` packed in one vector.
struct GroupNormBackward(GroupNormOp);

/// Sizes of a group norm problem: channels, voxels per channel, groups.
#[derive(Clone, Copy)]
pub(super) struct Dims {
    pub(super) c: usize,
    pub(super) v: usize,
    pub(super) groups: usize,
}

impl Dims {
    pub(super) fn new(l: &Layout, groups: usize) -> Self {
        let d = l.dims();
        Self {
            c: d[1],
            v: d[2..].iter().product(),
            groups,
        }
    }

    /// Channels per group.
    pub(super) fn cg(&self) -> usize {
        self.c / self.groups
    }
}

fn slice<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [T]> {
    super::contiguous_slice(s, l, "group_norm", what)
}

/// Lanes of the partial sums: independent accumulators, so the reductions vectorise instead of
/// waiting on one dependency chain.
pub(super) const LANES: usize = 16;

/// Elements summed in the input's own type before the partial sums join the f64 totals: short
/// enough that f32 rounding stays near f32's epsilon, long enough that the loop runs in full
/// vector lanes.
pub(super) const BLOCK: usize = 256;

/// `(sum f(x), sum f(x)^2)` over `x` with `f(x) = x - shift`: [`LANES`] partial sums in `T`
/// over each [`BLOCK`], the blocks' sums added in f64.
#[inline(always)]
fn sums<T: WithDType>(x: &[T], shift: f64) -> (f64, f64) {
    let shift_t = T::from_f64(shift);
    let (mut s, mut s2) = (0.0, 0.0);
    for block in x.chunks(BLOCK) {
        // Two passes over the block (it is in L1): one sum per loop is what vectorises; the
        // two sums in one loop compiled to scalar code.
        s += total(lane_sums(block, |v| v - shift_t));
        s2 += total(lane_sums(block, |v| (v - shift_t) * (v - shift_t)));
    }
    (s, s2)
}

/// `sum f(x)` over a block in [`LANES`] independent partial sums (so the loop vectorises).
#[inline(always)]
pub(super) fn lane_sums<T: WithDType>(block: &[T], f: impl Fn(T) -> T) -> [T; LANES] {
    let mut ps = [T::zero(); LANES];
    let (chunks, rest) = block.as_chunks::<LANES>();
    for c in chunks {
        for l in 0..LANES {
            ps[l] += f(c[l]);
        }
    }
    for &v in rest {
        ps[0] += f(v);
    }
    ps
}

/// `sum f(a, b)` over two blocks of one length, as [`lane_sums`].
#[inline(always)]
pub(super) fn lane_sums2<T: WithDType>(a: &[T], b: &[T], f: impl Fn(T, T) -> T) -> [T; LANES] {
    let mut ps = [T::zero(); LANES];
    let ((ac, ar), (bc, br)) = (a.as_chunks::<LANES>(), b.as_chunks::<LANES>());
    for (x, y) in ac.iter().zip(bc) {
        for l in 0..LANES {
            ps[l] += f(x[l], y[l]);
        }
    }
    for (&x, &y) in ar.iter().zip(br) {
        ps[0] += f(x, y);
    }
    ps
}

/// The f64 sum of partial sums.
#[inline(always)]
pub(super) fn total<T: WithDType>(ps: [T; LANES]) -> f64 {
    ps.iter().map(|v| v.to_f64()).sum()
}

/// The group's `dx = rstd dx_hat + coef_x x + coef_0` coefficients `(coef_x, coef_0)`, from
/// each channel's `(sum dx_hat / g, sum dx_hat x_hat / g)` before its scale `g[j]` (with
/// `dx_hat = g du`: `dx = rstd (dx_hat - mean(dx_hat) - x_hat mean(dx_hat x_hat))`), over
/// `n` values; shared by the plain and the fused backward.
pub(super) fn dx_coefficients<T: WithDType>(
    per_channel: &[(f64, f64)],
    g: &[T],
    (mean, rstd): (f64, f64),
    n: f64,
) -> (f64, f64) {
    let (mut m1, mut m2) = (0.0, 0.0);
    for (&(s, sx), gc) in per_channel.iter().zip(g) {
        let gc = gc.to_f64();
        m1 += gc * s;
        m2 += gc * sx;
    }
    let (m1, m2) = (m1 / n, m2 / n);
    (-rstd * rstd * m2, rstd * (mean * rstd * m2 - m1))
}

/// `(sum dy, sum dy (x - mean) rstd)` over one channel, as [`sums`].
fn grad_sums<T: WithDType>(x: &[T], dy: &[T], mean: f64, rstd: f64) -> (f64, f64) {
    let (mut s, mut sx) = ([0.0; LANES], [0.0; LANES]);
    let ((xc, xr), (dc, dr)) = (x.as_chunks::<LANES>(), dy.as_chunks::<LANES>());
    for (a, g) in xc.iter().zip(dc) {
        for l in 0..LANES {
            let gv = g[l].to_f64();
            s[l] += gv;
            sx[l] += gv * (a[l].to_f64() - mean);
        }
    }
    let (mut s, mut sx) = (s.iter().sum::<f64>(), sx.iter().sum::<f64>());
    for (a, g) in xr.iter().zip(dr) {
        let gv = g.to_f64();
        s += gv;
        sx += gv * (a.to_f64() - mean);
    }
    (s, sx * rstd)
}

/// Mean and 1/sqrt(var + eps) of one group's values (one pass, shifted by the first value so
/// the variance does not cancel catastrophically).
#[inline(always)]
pub(super) fn stats<T: WithDType>(x: &[T], eps: f64) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let shift = x.first().map_or(0.0, |v| v.to_f64());
    let (s, s2) = sums(x, shift);
    let mean = s / n;
    let var = (s2 / n - mean * mean).max(0.0);
    (mean + shift, 1.0 / (var + eps).sqrt())
}

fn forward<T: WithDType>(x: &[T], w: &[T], bias: &[T], d: Dims, eps: f64) -> Vec<T> {
    let (cg, v) = (d.cg(), d.v);
    let mut y = vec![T::zero(); x.len()];
    y.par_chunks_mut(cg * v)
        .zip(x.par_chunks(cg * v))
        .enumerate()
        .for_each(|(i, (yg, xg))| {
            let (mean, rstd) = stats(xg, eps);
            let c0 = (i % d.groups) * cg;
            for (j, (yc, xc)) in yg.chunks_exact_mut(v).zip(xg.chunks_exact(v)).enumerate() {
                let scale = rstd * w[c0 + j].to_f64();
                let a = T::from_f64(scale);
                let b = T::from_f64(bias[c0 + j].to_f64() - mean * scale);
                for (o, &xv) in yc.iter_mut().zip(xc) {
                    *o = xv * a + b;
                }
            }
        });
    y
}

/// `[dx (b c v), dweight (c), dbias (c)]`.
fn backward<T: WithDType>(x: &[T], w: &[T], dy: &[T], d: Dims, eps: f64) -> Vec<T> {
    let (cg, v) = (d.cg(), d.v);
    let n = (cg * v) as f64;
    let mut out = vec![T::zero(); x.len() + 2 * d.c];
    let (dx, dparams) = out.split_at_mut(x.len());
    // Per group: (sum dy, sum dy x_hat) for each of its channels.
    let sums: Vec<Vec<(f64, f64)>> = dx
        .par_chunks_mut(cg * v)
        .zip(x.par_chunks(cg * v).zip(dy.par_chunks(cg * v)))
        .enumerate()
        .map(|(i, (dxg, (xg, dyg)))| {
            let (mean, rstd) = stats(xg, eps);
            let c0 = (i % d.groups) * cg;
            let per_channel: Vec<(f64, f64)> = xg
                .chunks_exact(v)
                .zip(dyg.chunks_exact(v))
                .map(|(xc, dyc)| grad_sums(xc, dyc, mean, rstd))
                .collect();
            let (coef_x, coef_0) = dx_coefficients(&per_channel, &w[c0..], (mean, rstd), n);
            let coef_x = T::from_f64(coef_x);
            for (j, (dxc, (xc, dyc))) in dxg
                .chunks_exact_mut(v)
                .zip(xg.chunks_exact(v).zip(dyg.chunks_exact(v)))
                .enumerate()
            {
                let coef_dy = T::from_f64(rstd * w[c0 + j].to_f64());
                let c = T::from_f64(coef_0);
                for (o, (&xv, &g)) in dxc.iter_mut().zip(xc.iter().zip(dyc)) {
                    *o = g * coef_dy + xv * coef_x + c;
                }
            }
            per_channel
        })
        .collect();
    let (dw, db) = dparams.split_at_mut(d.c);
    let mut acc = vec![(0.0, 0.0); d.c];
    for (i, group) in sums.iter().enumerate() {
        let c0 = (i % d.groups) * cg;
        for (j, &(s, sx)) in group.iter().enumerate() {
            acc[c0 + j].0 += s;
            acc[c0 + j].1 += sx;
        }
    }
    for (c, &(s, sx)) in acc.iter().enumerate() {
        dw[c] = T::from_f64(sx);
        db[c] = T::from_f64(s);
    }
    out
}

fn check(l: &Layout, lw: &Layout, groups: usize) -> Result<Dims> {
    let d = Dims::new(l, groups);
    if l.dims().len() < 3 || lw.dims() != [d.c] || groups == 0 || !d.c.is_multiple_of(groups) {
        bail!(
            "group_norm: input {:?}, parameters {:?}, {groups} groups do not fit",
            l.dims(),
            lw.dims()
        );
    }
    Ok(d)
}

impl CustomOp3 for GroupNormOp {
    fn name(&self) -> &'static str {
        "group-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::GroupNormForward);
        let d = check(l1, l2, self.groups)?;
        let y = match s1.dtype() {
            DType::F32 => CpuStorage::F32(forward::<f32>(
                slice(s1, l1, "input")?,
                slice(s2, l2, "weight")?,
                slice(s3, l3, "bias")?,
                d,
                self.eps,
            )),
            DType::F64 => CpuStorage::F64(forward::<f64>(
                slice(s1, l1, "input")?,
                slice(s2, l2, "weight")?,
                slice(s3, l3, "bias")?,
                d,
                self.eps,
            )),
            dt => bail!("group_norm: unsupported dtype {dt:?} (f32 or f64)"),
        };
        Ok((y, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _y: &Tensor,
        dy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let packed = x.apply_op3_no_bwd(w, &dy.contiguous()?, &GroupNormBackward(*self))?;
        let (n, c) = (x.elem_count(), w.elem_count());
        let dx = packed.narrow(0, 0, n)?.reshape(x.shape())?;
        let dw = packed.narrow(0, n, c)?;
        let db = packed.narrow(0, n + c, c)?;
        Ok((
            x.track_op().then_some(dx),
            w.track_op().then_some(dw),
            b.track_op().then_some(db),
        ))
    }
}

impl CustomOp3 for GroupNormBackward {
    fn name(&self) -> &'static str {
        "group-norm-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::GroupNormBackward);
        let d = check(l1, l2, self.0.groups)?;
        if l3.dims() != l1.dims() {
            bail!(
                "group_norm backward: gradient {:?} vs input {:?}",
                l3.dims(),
                l1.dims()
            );
        }
        let out = match s1.dtype() {
            DType::F32 => CpuStorage::F32(backward::<f32>(
                slice(s1, l1, "input")?,
                slice(s2, l2, "weight")?,
                slice(s3, l3, "gradient")?,
                d,
                self.0.eps,
            )),
            DType::F64 => CpuStorage::F64(backward::<f64>(
                slice(s1, l1, "input")?,
                slice(s2, l2, "weight")?,
                slice(s3, l3, "gradient")?,
                d,
                self.0.eps,
            )),
            dt => bail!("group_norm: unsupported dtype {dt:?} (f32 or f64)"),
        };
        let len = l1.shape().elem_count() + 2 * d.c;
        Ok((out, len.into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testing::{flat, tensor};
    use candle_core::{DType, Device, Module, Tensor, Var};

    /// Fused op and candle-nn's composed version agree, forward and backward, in f32 on a
    /// volume large enough to be parallel.
    #[test]
    fn fused_matches_candle_nn() {
        let dev = Device::Cpu;
        let x =
            Var::from_tensor(&tensor(&[2, 64, 6, 5, 4], 7).to_dtype(DType::F32).unwrap()).unwrap();
        let w = Var::from_tensor(&tensor(&[64], 8).to_dtype(DType::F32).unwrap()).unwrap();
        let b = Var::from_tensor(&tensor(&[64], 9).to_dtype(DType::F32).unwrap()).unwrap();
        let gn = GroupNorm::new(w.as_tensor().clone(), b.as_tensor().clone(), cfg(32)).unwrap();
        let r = tensor(&[2, 64, 6, 5, 4], 10).to_dtype(DType::F32).unwrap();
        let y1 = gn.forward(&x).unwrap();
        let y2 = gn.composed().unwrap().forward(&x).unwrap();
        let g1 = (&y1 * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (&y2 * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let close = |a: &Tensor, b: &Tensor, tol: f64| {
            let a = flat(&a.to_dtype(DType::F64).unwrap());
            let b = flat(&b.to_dtype(DType::F64).unwrap());
            let err = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            assert!(err < tol, "{err}");
        };
        close(&y1, &y2, 1e-5);
        for v in [&x, &w, &b] {
            close(g1.get(v).unwrap(), g2.get(v).unwrap(), 1e-4);
        }
        // f16 takes the composed path.
        let gn16 = GroupNorm::new(
            w.to_dtype(DType::F16).unwrap(),
            b.to_dtype(DType::F16).unwrap(),
            cfg(32),
        )
        .unwrap();
        let y16 = gn16.forward(&x.to_dtype(DType::F16).unwrap()).unwrap();
        close(&y16, &y1, 2e-2);
        let _ = dev;
    }

    /// The definition: per (batch, group), `(x - mean) / sqrt(var + eps) * weight + bias`,
    /// with the biased variance (as PyTorch's `nn.GroupNorm`).
    fn naive(x: &Tensor, groups: usize, eps: f64, weight: &[f64], bias: &[f64]) -> Vec<f64> {
        let dims = x.dims().to_vec();
        let (b, c) = (dims[0], dims[1]);
        let v: usize = dims[2..].iter().product();
        let xs = flat(x);
        let cg = c / groups;
        let mut y = vec![0.0; xs.len()];
        for bi in 0..b {
            for g in 0..groups {
                let range = (bi * c + g * cg) * v..(bi * c + (g + 1) * cg) * v;
                let n = range.len() as f64;
                let mean = xs[range.clone()].iter().sum::<f64>() / n;
                let var = xs[range.clone()]
                    .iter()
                    .map(|x| (x - mean).powi(2))
                    .sum::<f64>()
                    / n;
                for i in range {
                    let ch = (i / v) % c;
                    y[i] = (xs[i] - mean) / (var + eps).sqrt() * weight[ch] + bias[ch];
                }
            }
        }
        y
    }

    fn cfg(num_groups: usize) -> GroupNormConfig {
        GroupNormConfig {
            num_groups,
            eps: 1e-5,
        }
    }

    fn layer(c: usize, groups: usize) -> (GroupNorm, Vec<f64>, Vec<f64>) {
        let weight: Vec<f64> = (0..c).map(|i| 0.5 + 0.1 * i as f64).collect();
        let bias: Vec<f64> = (0..c).map(|i| 0.2 * i as f64 - 0.3).collect();
        let gn = GroupNorm::new(
            Tensor::new(weight.as_slice(), &Device::Cpu).unwrap(),
            Tensor::new(bias.as_slice(), &Device::Cpu).unwrap(),
            cfg(groups),
        )
        .unwrap();
        (gn, weight, bias)
    }

    #[test]
    fn forward_on_volumes_matches_naive_loop() {
        for (dims, groups) in [
            ([2, 4, 3, 4, 5], 2),
            ([1, 6, 2, 2, 2], 3),
            ([2, 3, 4, 1, 2], 1),
        ] {
            let x = tensor(&dims, 1);
            let (gn, weight, bias) = layer(dims[1], groups);
            let got = flat(&gn.forward(&x).unwrap());
            let want = naive(&x, groups, 1e-5, &weight, &bias);
            let err = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-10, "{dims:?}: {err}");
            // An f32 layer on f32 data agrees.
            let to32 = |t: &Tensor| t.to_dtype(DType::F32).unwrap();
            let gn32 = GroupNorm::new(
                to32(&Tensor::new(weight.as_slice(), &Device::Cpu).unwrap()),
                to32(&Tensor::new(bias.as_slice(), &Device::Cpu).unwrap()),
                cfg(groups),
            )
            .unwrap();
            let got32 = flat(
                &gn32
                    .forward(&to32(&x))
                    .unwrap()
                    .to_dtype(DType::F64)
                    .unwrap(),
            );
            let err = got32
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-4, "{dims:?} f32: {err}");
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dims = [2, 4, 2, 3, 2];
        let groups = 2;
        let x0 = tensor(&dims, 2);
        let (_, weight, bias) = layer(4, groups);
        let x = Var::from_tensor(&x0).unwrap();
        let w = Var::new(weight.as_slice(), &Device::Cpu).unwrap();
        let b = Var::new(bias.as_slice(), &Device::Cpu).unwrap();
        let gn = GroupNorm::new(w.as_tensor().clone(), b.as_tensor().clone(), cfg(groups)).unwrap();
        let y = gn.forward(x.as_tensor()).unwrap();
        // A non-uniform loss, so the gradient through the mean and variance is exercised.
        let r = tensor(y.dims(), 3);
        let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let rs = flat(&r);
        let loss = |x: &Tensor, w: &[f64], b: &[f64]| -> f64 {
            naive(x, groups, 1e-5, w, b)
                .iter()
                .zip(&rs)
                .map(|(a, b)| a * b)
                .sum()
        };
        let eps = 1e-6;
        let xs = flat(&x0);
        let gx = flat(grads.get(&x).unwrap());
        for i in 0..xs.len() {
            let (mut p, mut m) = (xs.clone(), xs.clone());
            p[i] += eps;
            m[i] -= eps;
            let p = Tensor::from_vec(p, &dims, &Device::Cpu).unwrap();
            let m = Tensor::from_vec(m, &dims, &Device::Cpu).unwrap();
            let fd = (loss(&p, &weight, &bias) - loss(&m, &weight, &bias)) / (2.0 * eps);
            assert!((fd - gx[i]).abs() < 1e-6, "dx[{i}]: {fd} vs {}", gx[i]);
        }
        for (var, which) in [(&w, 0), (&b, 1)] {
            let g = flat(grads.get(var).unwrap());
            for i in 0..4 {
                let (mut wp, mut wm, mut bp, mut bm) =
                    (weight.clone(), weight.clone(), bias.clone(), bias.clone());
                if which == 0 {
                    wp[i] += eps;
                    wm[i] -= eps;
                } else {
                    bp[i] += eps;
                    bm[i] -= eps;
                }
                let fd = (loss(&x0, &wp, &bp) - loss(&x0, &wm, &bm)) / (2.0 * eps);
                assert!(
                    (fd - g[i]).abs() < 1e-6,
                    "param {which}[{i}]: {fd} vs {}",
                    g[i]
                );
            }
        }
    }

    #[test]
    fn constructor_names_and_checks() {
        let varmap = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let gn = group_norm(vb.pp("norm"), 64, GroupNormConfig::default()).unwrap();
        let mut names: Vec<String> = varmap.data().lock().unwrap().keys().cloned().collect();
        names.sort();
        assert_eq!(names, ["norm.bias", "norm.weight"]);
        let x = Tensor::ones((1, 64, 2, 2, 2), DType::F32, &Device::Cpu).unwrap();
        assert_eq!(gn.forward(&x).unwrap().dims(), [1, 64, 2, 2, 2]);
        assert!(group_norm(vb.pp("bad"), 64, cfg(5)).is_err());
        let x3 = Tensor::ones((1, 32, 2, 2, 2), DType::F32, &Device::Cpu).unwrap();
        let err = gn.forward(&x3).unwrap_err().to_string();
        assert!(err.contains("32 channels"), "{err}");
    }
}
