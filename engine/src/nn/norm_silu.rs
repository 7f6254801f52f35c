//! Group norm, a per-sample affine and SiLU in one fused op:
//! `y = silu(x_hat * g[b, c] + s[b, c])`, `x_hat` the group-normalised input.
//!
//! Every residual block runs `silu(norm(x))`, and the conditioned ones
//! `silu((norm(x) (1 + scale) + shift) (1 + W z))` with the scale, shift and `W z` per batch
//! item and channel. As separate ops that is a group norm, three broadcast products and sums
//! (each a broadcast node whose gradient is a reduction) and a SiLU: on the training step at
//! batch 8, seven or so full passes over each activation forward and more backward, each with a
//! fresh tensor and, in candle's autograd, a zero-filled gradient buffer added into. Folded
//! into one per-(batch, channel) affine, `g = weight * a` and `s = bias * a + shift'`, the
//! whole activation is one statistics pass and one write pass forward ([`GroupNorm::forward_silu`],
//! [`GroupNorm::forward_modulated_silu`]); backward one pass that writes the pre-activation
//! gradient and sums it per channel, and one that turns it into the input gradient. The
//! statistics of the forward are kept for the backward. The small `[b, c]` tensors go through
//! candle's autograd, so the gradients reach `weight`, `bias` and the conditioning.
//!
//! On other devices or dtypes the same functions compose candle ops (the layer's own
//! [`GroupNorm`] forward, broadcast products, [`silu`]); the tests check the fused op against
//! that composition and against finite differences in f64.

use std::sync::OnceLock;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Module, Result, Shape, Tensor, bail};
use rayon::prelude::*;

use super::activation::Sigmoid;
use super::group_norm::{BLOCK, Dims, dx_coefficients, lane_sums, lane_sums2, stats, total};
use super::profile::{self, OpKind};
use super::simd;
use super::{GroupNorm, silu};

impl GroupNorm {
    /// `silu(self.forward(x))` in one fused pass on the CPU.
    pub fn forward_silu(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c) = (x.dim(0)?, self.weight().dims1()?);
        if !self.fusable(x) {
            return silu(&self.forward(x)?);
        }
        let g = self.weight().unsqueeze(0)?.broadcast_as((b, c))?;
        let s = self.bias().unsqueeze(0)?.broadcast_as((b, c))?;
        self.fused(x, &g, &s)
    }

    /// `silu(self.forward(x) * mul + add)` with `mul` and `add` per batch item and channel
    /// (`[batch, channels]`): a residual block's conditioned activation, in one fused pass on
    /// the CPU.
    pub fn forward_modulated_silu(&self, x: &Tensor, mul: &Tensor, add: &Tensor) -> Result<Tensor> {
        let (b, c) = (x.dim(0)?, self.weight().dims1()?);
        for (what, t) in [("mul", mul), ("add", add)] {
            if t.dims() != [b, c] {
                bail!(
                    "group_norm: {what} has shape {:?}, expected [{b}, {c}] for input {:?}",
                    t.dims(),
                    x.dims()
                );
            }
        }
        if !self.fusable(x) || mul.dtype() != x.dtype() || add.dtype() != x.dtype() {
            let per = |t: &Tensor| t.reshape((b, c, 1, 1, 1));
            let y = self.forward(x)?;
            let y = y.broadcast_mul(&per(mul)?)?.broadcast_add(&per(add)?)?;
            return silu(&y);
        }
        // (x_hat w + b) m + a = x_hat (w m) + (b m + a).
        let g = self.weight().unsqueeze(0)?.broadcast_mul(mul)?;
        let s = self.bias().unsqueeze(0)?.broadcast_mul(mul)?.add(add)?;
        self.fused(x, &g, &s)
    }

    /// Whether the fused op runs `x` (CPU, f32 or f64, the layer's dtype, rank >= 3 with the
    /// layer's channels; anything else goes the composed way, whose errors name the problem).
    fn fusable(&self, x: &Tensor) -> bool {
        let dims = x.dims();
        x.device().is_cpu()
            && matches!(x.dtype(), DType::F32 | DType::F64)
            && self.weight().dtype() == x.dtype()
            && self.bias().dtype() == x.dtype()
            && dims.len() >= 3
            && self.weight().dims1().is_ok_and(|c| dims[1] == c)
    }

    fn fused(&self, x: &Tensor, g: &Tensor, s: &Tensor) -> Result<Tensor> {
        let cfg = self.config();
        x.contiguous()?.apply_op3(
            &g.contiguous()?,
            &s.contiguous()?,
            NormSilu {
                groups: cfg.num_groups,
                eps: cfg.eps,
                stats: OnceLock::new(),
            },
        )
    }
}

/// `(x, g [b, c], s [b, c]) -> silu(x_hat g + s)`; keeps the per-(batch, group) mean and
/// 1/std of its forward for the backward.
struct NormSilu {
    groups: usize,
    eps: f64,
    stats: OnceLock<Vec<(f64, f64)>>,
}

/// `(x, [g | s] [b, 2c], dy) -> [dx (b c v), dg (b c), ds (b c)]` packed in one vector.
struct NormSiluBackward {
    groups: usize,
    stats: Vec<(f64, f64)>,
}

fn slice<'a, T: candle_core::WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> Result<&'a [T]> {
    super::contiguous_slice(s, l, "group_norm_silu", what)
}

/// The sizes of `x`, checked against the `[b, width * c]` parameters and the groups.
fn check(l: &Layout, lp: &Layout, width: usize, groups: usize) -> Result<(usize, Dims)> {
    let dims = l.dims();
    if dims.len() < 3 {
        bail!("group_norm_silu: input must be [batch, channels, ...], got {dims:?}");
    }
    let d = Dims::new(l, groups);
    if lp.dims() != [dims[0], width * d.c] || groups == 0 || !d.c.is_multiple_of(groups) {
        bail!(
            "group_norm_silu: input {dims:?}, parameters {:?}, {groups} groups do not fit",
            lp.dims()
        );
    }
    Ok((dims[0], d))
}

/// The forward pass: `y` and the (mean, 1/std) of each (batch item, group), the loops
/// compiled for `level` (the op passes [`simd::level`]).
fn forward<T: Sigmoid + candle_core::WithDType>(
    x: &[T],
    g: &[T],
    s: &[T],
    (d, eps): (Dims, f64),
    level: simd::Level,
) -> (Vec<T>, Vec<(f64, f64)>) {
    let (cg, v) = (d.cg(), d.v);
    let mut y = vec![T::zero(); x.len()];
    let stats: Vec<(f64, f64)> = y
        .par_chunks_mut(cg * v)
        .zip(x.par_chunks(cg * v))
        .enumerate()
        .map(|(i, (yg, xg))| {
            let first = (i / d.groups) * d.c + (i % d.groups) * cg;
            simd::run_at(
                level,
                #[inline(always)]
                || forward_group((xg, yg), (&g[first..], &s[first..]), v, eps),
            )
        })
        .collect();
    (y, stats)
}

/// One (batch item, group) of [`forward`]: its statistics, then `y` channel by channel
/// (`g` and `s` from the group's first channel).
#[inline(always)]
fn forward_group<T: Sigmoid + candle_core::WithDType>(
    (xg, yg): (&[T], &mut [T]),
    (g, s): (&[T], &[T]),
    v: usize,
    eps: f64,
) -> (f64, f64) {
    let (mean, rstd) = stats(xg, eps);
    for (j, (yc, xc)) in yg.chunks_exact_mut(v).zip(xg.chunks_exact(v)).enumerate() {
        let scale = rstd * g[j].to_f64();
        let a = T::from_f64(scale);
        let b = T::from_f64(s[j].to_f64() - mean * scale);
        for (o, &xv) in yc.iter_mut().zip(xc) {
            let u = xv * a + b;
            *o = u * u.sigmoid();
        }
    }
    (mean, rstd)
}

/// Writes `du = dy silu'(x a + b)` into `du` and returns `(sum du, sum du (x - mean))`:
/// per-lane partial sums in `T` over each [`BLOCK`], the blocks' sums added in f64.
#[inline(always)]
fn pre_activation_grad<T: Sigmoid + candle_core::WithDType>(
    (x, dy, du): (&[T], &[T], &mut [T]),
    (a, b): (T, T),
    mean: f64,
) -> (f64, f64) {
    let one = T::one();
    let mean_t = T::from_f64(mean);
    let (mut s, mut sx) = (0.0, 0.0);
    for ((xb, gb), ob) in x
        .chunks(BLOCK)
        .zip(dy.chunks(BLOCK))
        .zip(du.chunks_mut(BLOCK))
    {
        // One loop per result (the block is in L1): a map and two sums vectorise, the three
        // in one loop did not.
        for ((o, &xv), &g) in ob.iter_mut().zip(xb).zip(gb) {
            let u = xv * a + b;
            let sg = u.sigmoid();
            *o = g * sg * (one + u * (one - sg));
        }
        s += total(lane_sums(ob, |v| v));
        sx += total(lane_sums2(ob, xb, |v, xv| v * (xv - mean_t)));
    }
    (s, sx)
}

/// `[dx | dg | ds]`, the loops compiled for `level` (the op passes [`simd::level`]).
fn backward<T: Sigmoid + candle_core::WithDType>(
    x: &[T],
    gs: &[T],
    dy: &[T],
    stats: &[(f64, f64)],
    (batch, d): (usize, Dims),
    level: simd::Level,
) -> Vec<T> {
    let (cg, v, c) = (d.cg(), d.v, d.c);
    let n = (cg * v) as f64;
    let mut out = vec![T::zero(); x.len() + 2 * batch * c];
    let (dx, dparams) = out.split_at_mut(x.len());
    // Per (batch item, group): (sum du, sum du x_hat) of each of its channels.
    let sums: Vec<Vec<(f64, f64)>> = dx
        .par_chunks_mut(cg * v)
        .zip(x.par_chunks(cg * v).zip(dy.par_chunks(cg * v)))
        .zip(stats.par_iter())
        .enumerate()
        .map(|(i, ((dxg, (xg, dyg)), &(mean, rstd)))| {
            simd::run_at(
                level,
                #[inline(always)]
                || {
                    let (bi, c0) = (i / d.groups, (i % d.groups) * cg);
                    let (g, s) = gs[bi * 2 * c..(bi + 1) * 2 * c].split_at(c);
                    let mut per_channel = Vec::with_capacity(cg);
                    for (j, (dxc, (xc, dyc))) in dxg
                        .chunks_exact_mut(v)
                        .zip(xg.chunks_exact(v).zip(dyg.chunks_exact(v)))
                        .enumerate()
                    {
                        let scale = rstd * g[c0 + j].to_f64();
                        let (a, b) = (
                            T::from_f64(scale),
                            T::from_f64(s[c0 + j].to_f64() - mean * scale),
                        );
                        let (sum, sum_x) = pre_activation_grad((xc, dyc, dxc), (a, b), mean);
                        per_channel.push((sum, sum_x * rstd));
                    }
                    let (coef_x, coef_0) = dx_coefficients(&per_channel, &g[c0..], (mean, rstd), n);
                    let (coef_x, coef_0) = (T::from_f64(coef_x), T::from_f64(coef_0));
                    for (j, (dxc, xc)) in
                        dxg.chunks_exact_mut(v).zip(xg.chunks_exact(v)).enumerate()
                    {
                        let coef_du = T::from_f64(rstd * g[c0 + j].to_f64());
                        for (o, &xv) in dxc.iter_mut().zip(xc) {
                            *o = *o * coef_du + xv * coef_x + coef_0;
                        }
                    }
                    per_channel
                },
            )
        })
        .collect();
    let (dg, ds) = dparams.split_at_mut(batch * c);
    for (i, group) in sums.iter().enumerate() {
        let first = (i / d.groups) * c + (i % d.groups) * cg;
        for (j, &(sum, sum_x)) in group.iter().enumerate() {
            dg[first + j] = T::from_f64(sum_x);
            ds[first + j] = T::from_f64(sum);
        }
    }
    out
}

impl CustomOp3 for NormSilu {
    fn name(&self) -> &'static str {
        "group-norm-silu"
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
        let (_, d) = check(l1, l2, 1, self.groups)?;
        if l3.dims() != l2.dims() {
            bail!(
                "group_norm_silu: shift {:?} vs scale {:?}",
                l3.dims(),
                l2.dims()
            );
        }
        let (y, stats) = match s1.dtype() {
            DType::F32 => {
                let (y, st) = forward::<f32>(
                    slice(s1, l1, "input")?,
                    slice(s2, l2, "scale")?,
                    slice(s3, l3, "shift")?,
                    (d, self.eps),
                    simd::level(),
                );
                (CpuStorage::F32(y), st)
            }
            DType::F64 => {
                let (y, st) = forward::<f64>(
                    slice(s1, l1, "input")?,
                    slice(s2, l2, "scale")?,
                    slice(s3, l3, "shift")?,
                    (d, self.eps),
                    simd::level(),
                );
                (CpuStorage::F64(y), st)
            }
            dt => bail!("group_norm_silu: unsupported dtype {dt:?} (f32 or f64)"),
        };
        // A second forward of the same op (not something candle does) keeps the first's.
        let _ = self.stats.set(stats);
        Ok((y, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        g: &Tensor,
        s: &Tensor,
        _y: &Tensor,
        dy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(stats) = self.stats.get() else {
            bail!("group_norm_silu: backward before forward");
        };
        let gs = Tensor::cat(&[g, s], 1)?;
        let op = NormSiluBackward {
            groups: self.groups,
            stats: stats.clone(),
        };
        let packed = x.apply_op3_no_bwd(&gs, &dy.contiguous()?, &op)?;
        let (n, p) = (x.elem_count(), g.elem_count());
        let dx = packed.narrow(0, 0, n)?.reshape(x.shape())?;
        let dg = packed.narrow(0, n, p)?.reshape(g.shape())?;
        let ds = packed.narrow(0, n + p, p)?.reshape(s.shape())?;
        Ok((
            x.track_op().then_some(dx),
            g.track_op().then_some(dg),
            s.track_op().then_some(ds),
        ))
    }
}

impl CustomOp3 for NormSiluBackward {
    fn name(&self) -> &'static str {
        "group-norm-silu-backward"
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
        let (batch, d) = check(l1, l2, 2, self.groups)?;
        if l3.dims() != l1.dims() || self.stats.len() != batch * self.groups {
            bail!(
                "group_norm_silu backward: gradient {:?} vs input {:?}",
                l3.dims(),
                l1.dims()
            );
        }
        let out = match s1.dtype() {
            DType::F32 => CpuStorage::F32(backward::<f32>(
                slice(s1, l1, "input")?,
                slice(s2, l2, "parameters")?,
                slice(s3, l3, "gradient")?,
                &self.stats,
                (batch, d),
                simd::level(),
            )),
            DType::F64 => CpuStorage::F64(backward::<f64>(
                slice(s1, l1, "input")?,
                slice(s2, l2, "parameters")?,
                slice(s3, l3, "gradient")?,
                &self.stats,
                (batch, d),
                simd::level(),
            )),
            dt => bail!("group_norm_silu: unsupported dtype {dt:?} (f32 or f64)"),
        };
        let len = l1.shape().elem_count() + 2 * batch * d.c;
        Ok((out, len.into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::GroupNormConfig;
    use crate::nn::testing::{flat, tensor};
    use candle_core::{Device, Var};

    fn layer(c: usize, groups: usize, seed: u64) -> (Var, Var, GroupNorm) {
        let w = Var::from_tensor(&(tensor(&[c], seed) + 1.0).unwrap()).unwrap();
        let b = Var::from_tensor(&tensor(&[c], seed + 1)).unwrap();
        let cfg = GroupNormConfig {
            num_groups: groups,
            eps: 1e-5,
        };
        let gn = GroupNorm::new(w.as_tensor().clone(), b.as_tensor().clone(), cfg).unwrap();
        (w, b, gn)
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        let (a, b) = (
            flat(&a.to_dtype(DType::F64).unwrap()),
            flat(&b.to_dtype(DType::F64).unwrap()),
        );
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    /// The forward and backward loops compiled for every vector level this CPU has against
    /// the baseline's (which the tests below check against the composition and f64 finite
    /// differences), on channels of 315 values (several blocks, a partial block and a partial
    /// vector) and of 60.
    #[test]
    fn every_level_computes_what_the_baseline_does() {
        for (dims, groups) in [([2, 4, 9, 7, 5], 2), ([2, 8, 5, 4, 3], 4)] {
            let (b, c) = (dims[0], dims[1]);
            let d = Dims {
                c,
                v: dims[2..].iter().product(),
                groups,
            };
            let f32s = |n: usize, seed: u64, scale: f64, shift: f64| -> Vec<f32> {
                crate::nn::testing::values(n, seed)
                    .iter()
                    .map(|v| (v * scale + shift) as f32)
                    .collect()
            };
            let n = b * c * d.v;
            let x = f32s(n, 1, 3.0, 0.5);
            let (g, s) = (f32s(b * c, 2, 1.0, 1.0), f32s(b * c, 3, 1.0, 0.0));
            let gs: Vec<f32> = (0..b)
                .flat_map(|i| {
                    let (gi, si) = (&g[i * c..(i + 1) * c], &s[i * c..(i + 1) * c]);
                    gi.iter().chain(si).copied().collect::<Vec<_>>()
                })
                .collect();
            let dy = f32s(n, 4, 1.0, 0.0);
            let run = |level| {
                let (y, stats) = forward::<f32>(&x, &g, &s, (d, 1e-5), level);
                let grads = backward::<f32>(&x, &gs, &dy, &stats, (b, d), level);
                (y, stats, grads)
            };
            let (y0, st0, gr0) = run(simd::Level::Base);
            for &level in simd::Level::available() {
                let (y, st, gr) = run(level);
                let close = |a: &[f32], b: &[f32], what: &str| {
                    let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
                    for (i, (u, v)) in a.iter().zip(b).enumerate() {
                        assert!(
                            (u - v).abs() <= 2e-5 * scale,
                            "{dims:?} {level:?} {what}[{i}]: {u} vs {v}"
                        );
                    }
                };
                close(&y, &y0, "y");
                close(&gr, &gr0, "grads");
                for ((m, r), (m0, r0)) in st.iter().zip(&st0) {
                    assert!(
                        (m - m0).abs() < 1e-9 && (r - r0).abs() < 1e-6 * r0,
                        "{level:?}"
                    );
                }
            }
        }
    }

    /// The fused op against the composition of candle ops (group norm, broadcast products,
    /// SiLU), values and every gradient, in f64 and in f32, plain and modulated.
    #[test]
    fn fused_matches_the_composition() {
        for (dtype, tol) in [(DType::F64, 1e-11), (DType::F32, 2e-4)] {
            for (dims, groups) in [
                ([2, 8, 5, 4, 3], 4),
                ([3, 6, 7, 2, 5], 3),
                ([1, 4, 2, 2, 2], 1),
                // Channels of 315 values: more than one block, a partial block and a
                // partial vector.
                ([1, 4, 9, 7, 5], 2),
            ] {
                let (b, c) = (dims[0], dims[1]);
                let to = |t: Tensor| t.to_dtype(dtype).unwrap();
                let x = Var::from_tensor(&to((tensor(&dims, 1) * 2.0).unwrap())).unwrap();
                let (w, bias, gn) = layer(c, groups, 3);
                let (w, bias) = (
                    Var::from_tensor(&to(w.as_tensor().clone())).unwrap(),
                    Var::from_tensor(&to(bias.as_tensor().clone())).unwrap(),
                );
                let gn =
                    GroupNorm::new(w.as_tensor().clone(), bias.as_tensor().clone(), gn.config())
                        .unwrap();
                let mul = Var::from_tensor(&to((tensor(&[b, c], 5) + 1.0).unwrap())).unwrap();
                let add = Var::from_tensor(&to(tensor(&[b, c], 6))).unwrap();
                let r = to(tensor(&dims, 7));
                let per = |t: &Tensor| t.reshape((b, c, 1, 1, 1)).unwrap();
                // Plain: silu(norm(x)).
                let fused = gn.forward_silu(&x).unwrap();
                let composed = silu(&gn.forward(&x).unwrap()).unwrap();
                assert!(
                    max_diff(&fused, &composed) < tol,
                    "{dims:?} {dtype:?} forward"
                );
                let g1 = (&fused * &r)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                let g2 = (&composed * &r)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                for (name, v) in [("x", &x), ("weight", &w), ("bias", &bias)] {
                    let e = max_diff(g1.get(v).unwrap(), g2.get(v).unwrap());
                    assert!(e < tol * 10.0, "{dims:?} {dtype:?} d{name}: {e}");
                }
                // Modulated: silu(norm(x) mul + add).
                let fused = gn.forward_modulated_silu(&x, &mul, &add).unwrap();
                let composed = silu(
                    &gn.forward(&x)
                        .unwrap()
                        .broadcast_mul(&per(&mul))
                        .unwrap()
                        .broadcast_add(&per(&add))
                        .unwrap(),
                )
                .unwrap();
                assert!(
                    max_diff(&fused, &composed) < tol,
                    "{dims:?} {dtype:?} modulated"
                );
                let g1 = (&fused * &r)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                let g2 = (&composed * &r)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                for (name, v) in [
                    ("x", &x),
                    ("weight", &w),
                    ("bias", &bias),
                    ("mul", &mul),
                    ("add", &add),
                ] {
                    let e = max_diff(g1.get(v).unwrap(), g2.get(v).unwrap());
                    assert!(e < tol * 10.0, "{dims:?} {dtype:?} modulated d{name}: {e}");
                }
            }
        }
    }

    /// Central differences of `sum(y r)` in f64 against the fused gradients of the input and
    /// of the per-sample affine.
    #[test]
    fn gradients_match_finite_differences() {
        let dims = [2, 4, 3, 2, 2];
        let (b, c) = (2, 4);
        let x0 = (tensor(&dims, 11) * 1.5).unwrap();
        let (_, _, gn) = layer(c, 2, 12);
        let m0 = (tensor(&[b, c], 13) + 1.0).unwrap();
        let a0 = tensor(&[b, c], 14);
        let r = tensor(&dims, 15);
        let loss = |x: &Tensor, m: &Tensor, a: &Tensor| -> f64 {
            let y = gn.forward_modulated_silu(x, m, a).unwrap();
            (y * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        };
        let (x, m, a) = (
            Var::from_tensor(&x0).unwrap(),
            Var::from_tensor(&m0).unwrap(),
            Var::from_tensor(&a0).unwrap(),
        );
        let y = gn.forward_modulated_silu(&x, &m, &a).unwrap();
        let grads = (y * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let eps = 1e-6;
        for (which, base) in [(0, &x0), (1, &m0), (2, &a0)] {
            let v = flat(base);
            let got = flat(grads.get([&x, &m, &a][which]).unwrap());
            for i in 0..v.len() {
                let at = |delta: f64| {
                    let mut p = v.clone();
                    p[i] += delta;
                    Tensor::from_vec(p, base.dims(), &Device::Cpu).unwrap()
                };
                let (p, q) = (at(eps), at(-eps));
                let fd = match which {
                    0 => loss(&p, &m0, &a0) - loss(&q, &m0, &a0),
                    1 => loss(&x0, &p, &a0) - loss(&x0, &q, &a0),
                    _ => loss(&x0, &m0, &p) - loss(&x0, &m0, &q),
                } / (2.0 * eps);
                assert!(
                    (fd - got[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "input {which}[{i}]: {fd} vs {}",
                    got[i]
                );
            }
        }
    }

    #[test]
    fn shapes_are_checked() {
        let (_, _, gn) = layer(4, 2, 20);
        let x = tensor(&[2, 4, 2, 2, 2], 21);
        let bad = tensor(&[2, 3], 22);
        let good = tensor(&[2, 4], 23);
        let err = gn.forward_modulated_silu(&x, &bad, &good).unwrap_err();
        assert!(err.to_string().contains("mul has shape [2, 3]"), "{err}");
        let wrong_channels = tensor(&[2, 6, 2, 2, 2], 24);
        assert!(gn.forward_silu(&wrong_channels).is_err());
    }
}
