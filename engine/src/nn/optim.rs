//! AdamW (decoupled weight decay) over named candle `Var`s, with its state exposed so a
//! checkpoint can resume exactly, and global-norm gradient clipping.
//!
//! For f32 parameters on the CPU the moments live in host vectors and one fused pass per
//! parameter ([`FusedStep`], a candle in-place op on the parameter's storage) updates the two
//! moments and the parameter, in parallel over chunks: the same arithmetic as the candle ops
//! of the general path (kept for other devices and dtypes), which spent about fourteen
//! allocated passes over every parameter per step.

use std::collections::HashMap;
use std::sync::Mutex;

use candle_core::backend::BackendStorage;
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Device, InplaceOp2, Layout, Result, Tensor, Var};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// AdamW hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator guard.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self {
            lr: 2e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

/// One parameter's first and second moments.
enum Moments {
    /// f32 on the CPU: host vectors, updated in place by [`FusedStep`] (in a mutex so the
    /// in-place op, which candle hands `&self`, can write them).
    Host(Mutex<(Vec<f32>, Vec<f32>)>),
    /// Anything else: tensors, replaced by candle ops each step.
    Tensors(Tensor, Tensor),
}

impl Moments {
    /// Zero moments for `p`: host vectors where `fuse` and the parameter allows it.
    fn zeros(p: &Tensor, fuse: bool) -> Result<Self> {
        if fuse && Self::fusable(p) {
            let n = p.elem_count();
            Ok(Self::Host(Mutex::new((vec![0.0; n], vec![0.0; n]))))
        } else {
            Ok(Self::Tensors(p.zeros_like()?, p.zeros_like()?))
        }
    }

    fn fusable(p: &Tensor) -> bool {
        matches!(p.device(), Device::Cpu) && p.dtype() == DType::F32
    }

    /// The moments as tensors of `p`'s shape.
    fn tensors(&self, p: &Tensor) -> Result<(Tensor, Tensor)> {
        match self {
            Self::Host(mv) => {
                let (m, v) = &*mv.lock().unwrap_or_else(|e| e.into_inner());
                Ok((
                    Tensor::from_slice(m, p.shape(), p.device())?,
                    Tensor::from_slice(v, p.shape(), p.device())?,
                ))
            }
            Self::Tensors(m, v) => Ok((m.clone(), v.clone())),
        }
    }
}

/// The optimiser: parameters with their first and second moments.
pub struct AdamW {
    cfg: AdamWConfig,
    step: u64,
    params: Vec<(String, Var)>,
    moments: Vec<Moments>,
}

impl AdamW {
    /// An optimiser over `params` (name, var), moments at zero.
    pub fn new(params: Vec<(String, Var)>, cfg: AdamWConfig) -> Result<Self> {
        Self::with_moments(params, cfg, true)
    }

    /// The same optimiser on the general path's tensor moments, whatever the device (the
    /// fused path's test oracle).
    #[cfg(test)]
    fn new_unfused(params: Vec<(String, Var)>, cfg: AdamWConfig) -> Result<Self> {
        Self::with_moments(params, cfg, false)
    }

    fn with_moments(params: Vec<(String, Var)>, cfg: AdamWConfig, fuse: bool) -> Result<Self> {
        let moments = params
            .iter()
            .map(|(_, p)| Moments::zeros(p.as_tensor(), fuse))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            cfg,
            step: 0,
            params,
            moments,
        })
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// The parameters, in a fixed order.
    pub fn params(&self) -> &[(String, Var)] {
        &self.params
    }

    /// Global L2 norm of the gradients of the parameters (missing gradients count as zero).
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut total = 0.0f64;
        for (_, p) in &self.params {
            if let Some(g) = grads.get(p.as_tensor()) {
                total += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        Ok(total.sqrt())
    }

    /// One update with learning rate `lr` and gradients scaled by `grad_scale` (clipping).
    pub fn step(&mut self, grads: &GradStore, lr: f64, grad_scale: f64) -> Result<()> {
        self.step += 1;
        let c = self.cfg;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        for (i, (_, p)) in self.params.iter().enumerate() {
            let Some(g) = grads.get(p.as_tensor()) else {
                continue;
            };
            match &mut self.moments[i] {
                Moments::Host(mv) => {
                    let g = g.to_dtype(DType::F32)?.contiguous()?;
                    p.as_tensor().inplace_op2(
                        &g,
                        &FusedStep {
                            moments: mv,
                            cfg: c,
                            lr,
                            grad_scale,
                            bc1,
                            bc2,
                        },
                    )?;
                }
                Moments::Tensors(m_i, v_i) => {
                    let g = (g * grad_scale)?;
                    let m = ((&*m_i * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
                    let v = ((&*v_i * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
                    let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + c.eps)?)?;
                    let decayed = (p.as_tensor() * (1.0 - lr * c.weight_decay))?;
                    p.set(&(decayed - (update * lr)?)?)?;
                    *m_i = m;
                    *v_i = v;
                }
            }
        }
        Ok(())
    }

    /// The moments as named tensors (`m.<name>`, `v.<name>`), for checkpoints.
    pub fn state_tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for ((name, p), moments) in self.params.iter().zip(&self.moments) {
            // A host copy of a parameter's shape cannot fail; a failure would be a bug.
            let (m, v) = moments
                .tensors(p.as_tensor())
                .expect("moments match their parameter");
            out.insert(format!("m.{name}"), m);
            out.insert(format!("v.{name}"), v);
        }
        out
    }

    /// Restores the moments and the step count saved by [`AdamW::state_tensors`].
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        let mut loaded = Vec::with_capacity(self.params.len());
        for (name, p) in &self.params {
            let [m, v] = ["m", "v"].map(|prefix| -> Result<Tensor> {
                let key = format!("{prefix}.{name}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| candle_core::Error::Msg(format!("checkpoint lacks {key}")))?;
                if t.dims() != p.as_tensor().dims() {
                    candle_core::bail!("checkpoint tensor {key} has shape {:?}", t.dims());
                }
                t.to_device(p.as_tensor().device())
            });
            let (m, v) = (m?, v?);
            loaded.push(if Moments::fusable(p.as_tensor()) {
                let host = |t: Tensor| t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>();
                Moments::Host(Mutex::new((host(m)?, host(v)?)))
            } else {
                Moments::Tensors(m, v)
            });
        }
        self.moments = loaded;
        self.step = step;
        Ok(())
    }
}

/// Elements per parallel chunk of [`FusedStep`].
const CHUNK: usize = 1 << 14;

/// One AdamW update of an f32 CPU parameter in place, from its gradient (the op's second
/// argument) and its host moments: per element, in the general path's order,
/// `g' = g s`, `m = b1 m + (1 - b1) g'`, `v = b2 v + (1 - b2) g'^2`,
/// `p = p (1 - lr wd) - lr (m / bc1) / (sqrt(v / bc2) + eps)`.
struct FusedStep<'a> {
    moments: &'a Mutex<(Vec<f32>, Vec<f32>)>,
    cfg: AdamWConfig,
    lr: f64,
    grad_scale: f64,
    bc1: f64,
    bc2: f64,
}

impl InplaceOp2 for FusedStep<'_> {
    fn name(&self) -> &'static str {
        "adamw-step"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let Some((p0, p1)) = l1.contiguous_offsets() else {
            candle_core::bail!("adamw: the parameter must be contiguous");
        };
        let g = super::contiguous_slice::<f32>(s2, l2, "adamw", "gradient")?;
        let CpuStorage::F32(p) = s1 else {
            candle_core::bail!("adamw: the parameter is {:?}, expected f32", s1.dtype());
        };
        let p = &mut p[p0..p1];
        let mut guard = self.moments.lock().unwrap_or_else(|e| e.into_inner());
        let (m, v) = &mut *guard;
        if g.len() != p.len() || m.len() != p.len() || v.len() != p.len() {
            candle_core::bail!(
                "adamw: parameter of {} elements, gradient {}, moments {} / {}",
                p.len(),
                g.len(),
                m.len(),
                v.len()
            );
        }
        let c = self.cfg;
        // The scalars as the general path's affine ops apply them (f32).
        let (scale, b1, a1, b2, a2) = (
            self.grad_scale as f32,
            c.beta1 as f32,
            (1.0 - c.beta1) as f32,
            c.beta2 as f32,
            (1.0 - c.beta2) as f32,
        );
        let (inv_bc1, inv_bc2) = ((1.0 / self.bc1) as f32, (1.0 / self.bc2) as f32);
        let (eps, decay, lr) = (
            c.eps as f32,
            (1.0 - self.lr * c.weight_decay) as f32,
            self.lr as f32,
        );
        p.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK).zip(v.par_chunks_mut(CHUNK)))
            .for_each(|((p, g), (m, v))| {
                for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
                    let g = g * scale;
                    *m = *m * b1 + g * a1;
                    *v = *v * b2 + (g * g) * a2;
                    let update = (*m * inv_bc1) / ((*v * inv_bc2).sqrt() + eps);
                    *p = *p * decay - update * lr;
                }
            });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    #[test]
    fn minimises_a_quadratic_like_the_reference_update() {
        // One parameter, loss (p - 3)^2; compare two steps with the closed-form AdamW update.
        let p = Var::new(&[0.0f32], &Device::Cpu).expect("var");
        let cfg = AdamWConfig {
            lr: 0.1,
            weight_decay: 0.01,
            ..AdamWConfig::default()
        };
        let mut opt = AdamW::new(vec![("p".into(), p.clone())], cfg).expect("opt");
        let (mut m, mut v, mut x) = (0.0f64, 0.0f64, 0.0f64);
        for t in 1..=2 {
            let loss = (p.as_tensor() - 3.0)
                .expect("sub")
                .sqr()
                .expect("sqr")
                .sum_all()
                .expect("s");
            let grads = loss.backward().expect("grads");
            opt.step(&grads, cfg.lr, 1.0).expect("step");
            let g = 2.0 * (x - 3.0);
            m = 0.9 * m + 0.1 * g;
            v = 0.999 * v + 0.001 * g * g;
            let mh = m / (1.0 - 0.9f64.powi(t));
            let vh = v / (1.0 - 0.999f64.powi(t));
            x = x * (1.0 - 0.1 * 0.01) - 0.1 * mh / (vh.sqrt() + 1e-8);
        }
        let got = p.as_tensor().to_vec1::<f32>().expect("value")[0] as f64;
        assert!((got - x).abs() < 1e-6, "{got} vs {x}");
        let state = opt.state_tensors();
        assert!(state.contains_key("m.p") && state.contains_key("v.p"));
        let mut fresh = AdamW::new(vec![("p".into(), p.clone())], cfg).expect("opt");
        fresh.load_state(&state, 2).expect("loads");
        assert_eq!(fresh.step_count(), 2);
        assert!(fresh.load_state(&HashMap::new(), 2).is_err());
        let _ = Tensor::new(&[1f32], &Device::Cpu);
    }

    /// The fused CPU step against the general path's candle ops: several steps with weight
    /// decay and a clipping scale on a parameter of several chunks, the moments saved from
    /// the fused optimiser and loaded into a fresh one going on the same way.
    #[test]
    fn fused_step_matches_the_tensor_ops() {
        let n = 3 * CHUNK + 123;
        let values = |seed: u64| -> Vec<f32> {
            crate::nn::testing::values(n, seed)
                .into_iter()
                .map(|v| v as f32)
                .collect()
        };
        let cfg = AdamWConfig {
            lr: 0.01,
            weight_decay: 0.05,
            ..AdamWConfig::default()
        };
        let make = |fused: bool| {
            let p = Var::from_vec(values(1), n, &Device::Cpu).expect("var");
            let params = vec![("w".to_string(), p.clone())];
            let opt = if fused {
                AdamW::new(params, cfg)
            } else {
                AdamW::new_unfused(params, cfg)
            }
            .expect("optimiser");
            (p, opt)
        };
        let (pf, mut fused) = make(true);
        let (pt, mut ops) = make(false);
        assert!(matches!(fused.moments[0], Moments::Host(_)));
        let step = |p: &Var, opt: &mut AdamW, k: u64| {
            // loss = sum(p * r_k) + 0.5 sum(p^2): a gradient that changes with p and k.
            let r = Tensor::from_vec(values(10 + k), n, &Device::Cpu).expect("r");
            let loss = ((p.as_tensor() * &r).expect("mul").sum_all().expect("sum")
                + (p.as_tensor().sqr().expect("sqr").sum_all().expect("sum") * 0.5).expect("half"))
            .expect("loss");
            let grads = loss.backward().expect("grads");
            opt.step(&grads, cfg.lr, 0.7).expect("step");
        };
        let max_diff = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max)
        };
        let values_of = |p: &Var| p.as_tensor().to_vec1::<f32>().expect("values");
        // Steps `ks` on both, then the fused parameter against the oracle's.
        let both =
            |pf: &Var, fused: &mut AdamW, pt: &Var, ops: &mut AdamW, ks: std::ops::Range<u64>| {
                for k in ks.clone() {
                    step(pf, fused, k);
                    step(pt, ops, k);
                }
                let diff = max_diff(&values_of(pf), &values_of(pt));
                assert!(diff <= 1e-7, "after steps {ks:?}: {diff}");
            };
        both(&pf, &mut fused, &pt, &mut ops, 0..3);
        let moved = max_diff(&values_of(&pf), &values(1));
        assert!(moved > 0.01, "the parameter moved ({moved})");
        // Resume: the fused moments saved and loaded into a fresh fused optimiser.
        let (pr, mut resumed) = make(true);
        pr.set(pf.as_tensor()).expect("copy the weights");
        resumed
            .load_state(&fused.state_tensors(), fused.step_count())
            .expect("loads");
        both(&pr, &mut resumed, &pt, &mut ops, 3..5);
    }
}
