//! The coarse fit's two per-cell operations, each one pass over the cells with its own
//! backward pass (candle custom ops on the CPU, f32), and the same as compositions of candle
//! ops on other devices (and as the tests' reference):
//!
//! - [`TrilinearGather`]: a decode's values at the compared cells, its own cells and then
//!   points sampled trilinearly from it (eight weighted corners each); its gradient gathers
//!   back through the transposed table, so neither pass scatters.
//! - [`BandLoss`]: the narrow-band TSDF error, `sum w (clamp(v, -c, c) - b)^2 / norm`, a
//!   scalar; its gradient is zero where the value is clamped.
//!
//! Composed of candle ops, the two took more of each fit step than the detail decoder's
//! non-convolution work (eight gathers with scattering backward passes, and a clamp whose
//! backward builds masks against broadcast scalars).

use std::sync::Arc;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, DType, Device, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

/// Cells per parallel task.
const CHUNK: usize = 4096;

/// One sampled point: the flat indices of its eight corners in the decode and their weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corners {
    pub index: [u32; 8],
    pub weight: [f32; 8],
}

struct GatherTable {
    /// Cells of the decode (the input's length; its values come first in the output).
    cells: usize,
    points: Vec<Corners>,
    /// The transpose, by decode cell: `start[c]..start[c + 1]` in `point` / `weight` are the
    /// points that cell `c` is a corner of, with its weight in each.
    start: Vec<u32>,
    point: Vec<u32>,
    weight: Vec<f32>,
}

/// The decode's own `cells` values followed by each point's trilinear sample of them.
#[derive(Clone)]
pub struct TrilinearGather {
    table: Arc<GatherTable>,
}

impl TrilinearGather {
    /// The gather from a decode of `cells` values at `points` (every index below `cells`).
    pub fn new(cells: usize, points: Vec<Corners>) -> Result<Self> {
        if u32::try_from(cells).is_err() || u32::try_from(points.len() * 8).is_err() {
            bail!(
                "trilinear gather: {cells} cells, {} points: too many",
                points.len()
            );
        }
        let mut count = vec![0u32; cells];
        for p in &points {
            for &i in &p.index {
                let Some(c) = count.get_mut(i as usize) else {
                    bail!("trilinear gather: corner {i} outside the decode's {cells} cells");
                };
                *c += 1;
            }
        }
        // Exclusive prefix sums: the start of each cell's entries.
        let mut start = Vec::with_capacity(cells + 1);
        let mut sum = 0u32;
        for &c in &count {
            start.push(sum);
            sum += c;
        }
        start.push(sum);
        let mut fill = start.clone();
        let mut point = vec![0u32; sum as usize];
        let mut weight = vec![0f32; sum as usize];
        for (r, p) in points.iter().enumerate() {
            for (&i, &w) in p.index.iter().zip(&p.weight) {
                let slot = &mut fill[i as usize];
                point[*slot as usize] = r as u32;
                weight[*slot as usize] = w;
                *slot += 1;
            }
        }
        Ok(Self {
            table: Arc::new(GatherTable {
                cells,
                points,
                start,
                point,
                weight,
            }),
        })
    }

    /// Values out: the decode's cells and then the points.
    pub fn outputs(&self) -> usize {
        self.table.cells + self.table.points.len()
    }

    /// The gather of a flat decode `[cells]`: `[cells + points]`.
    pub fn apply(&self, flat: &Tensor) -> Result<Tensor> {
        if flat.dims() != [self.table.cells] {
            bail!(
                "trilinear gather of {:?}, expected [{}]",
                flat.dims(),
                self.table.cells
            );
        }
        if flat.device().is_cpu() && flat.dtype() == DType::F32 {
            flat.contiguous()?.apply_op1(self.clone())
        } else {
            self.composed(flat)
        }
    }

    /// [`Self::apply`] as candle ops (eight gathers, weighted and summed, after the cells).
    pub fn composed(&self, flat: &Tensor) -> Result<Tensor> {
        let t = &self.table;
        if t.points.is_empty() {
            return Ok(flat.clone());
        }
        let len = t.points.len();
        let mut near: Option<Tensor> = None;
        for corner in 0..8 {
            let index: Vec<u32> = t.points.iter().map(|p| p.index[corner]).collect();
            let weight: Vec<f32> = t.points.iter().map(|p| p.weight[corner]).collect();
            let index = Tensor::from_vec(index, len, flat.device())?;
            let weight = Tensor::from_vec(weight, len, flat.device())?.to_dtype(flat.dtype())?;
            let term = (flat.index_select(&index, 0)? * weight)?;
            near = Some(match near {
                Some(s) => (s + term)?,
                None => term,
            });
        }
        match near {
            Some(near) => Tensor::cat(&[flat, &near], 0),
            None => Ok(flat.clone()),
        }
    }
}

/// The contiguous f32 values of a custom op's input.
fn f32_input<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else {
        bail!("{op}: input must be contiguous");
    };
    match s {
        CpuStorage::F32(v) => Ok(&v[start..end]),
        other => bail!("{op}: f32 only, not {:?}", other.dtype()),
    }
}

impl CustomOp1 for TrilinearGather {
    fn name(&self) -> &'static str {
        "trilinear-gather"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_input(s, l, self.name())?;
        let t = &self.table;
        let mut out = vec![0f32; self.outputs()];
        let (own, near) = out.split_at_mut(t.cells);
        own.copy_from_slice(x);
        near.par_chunks_mut(CHUNK)
            .zip(t.points.par_chunks(CHUNK))
            .for_each(|(out, points)| {
                for (o, p) in out.iter_mut().zip(points) {
                    *o = p
                        .index
                        .iter()
                        .zip(&p.weight)
                        .map(|(&i, &w)| x[i as usize] * w)
                        .sum();
                }
            });
        Ok((CpuStorage::F32(out), Shape::from(self.outputs())))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let back = GatherBack {
            table: self.table.clone(),
        };
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&back)?))
    }
}

/// The gradient of a [`TrilinearGather`]: each decode cell's own gradient plus its weight in
/// each point it is a corner of times that point's gradient.
struct GatherBack {
    table: Arc<GatherTable>,
}

impl CustomOp1 for GatherBack {
    fn name(&self) -> &'static str {
        "trilinear-gather-backward"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = f32_input(s, l, self.name())?;
        let t = &self.table;
        if g.len() != t.cells + t.points.len() {
            bail!("{}: gradient of {} values", self.name(), g.len());
        }
        let (own, near) = g.split_at(t.cells);
        let mut dx = own.to_vec();
        dx.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(chunk, out)| {
                let first = chunk * CHUNK;
                for (k, o) in out.iter_mut().enumerate() {
                    let c = first + k;
                    let (a, b) = (t.start[c] as usize, t.start[c + 1] as usize);
                    *o += t.point[a..b]
                        .iter()
                        .zip(&t.weight[a..b])
                        .map(|(&r, &w)| near[r as usize] * w)
                        .sum::<f32>();
                }
            });
        Ok((CpuStorage::F32(dx), Shape::from(t.cells)))
    }
}

struct BandTable {
    /// The true values clamped to the band, and each cell's weight.
    band: Vec<f32>,
    weight: Vec<f32>,
    clip: f32,
    norm: f64,
}

/// The narrow-band error of values against true values, `sum w (clamp(v) - clamp(t))^2 /
/// norm` with both clamped to `[-clip, clip]`.
#[derive(Clone)]
pub struct BandLoss {
    table: Arc<BandTable>,
}

impl BandLoss {
    /// The loss against `truth` with per-value `weight`s.
    pub fn new(truth: &[f32], weight: Vec<f32>, clip: f32, norm: f64) -> Result<Self> {
        if truth.len() != weight.len() {
            bail!(
                "band loss: {} true values, {} weights",
                truth.len(),
                weight.len()
            );
        }
        if !(clip > 0.0 && norm > 0.0) {
            bail!("band loss: clip {clip} and norm {norm} must be positive");
        }
        let band = truth.iter().map(|v| v.clamp(-clip, clip)).collect();
        Ok(Self {
            table: Arc::new(BandTable {
                band,
                weight,
                clip,
                norm,
            }),
        })
    }

    /// The loss of `values` (`[len]`), a scalar tensor.
    pub fn apply(&self, values: &Tensor) -> Result<Tensor> {
        if values.dims() != [self.table.band.len()] {
            bail!(
                "band loss of {:?}, expected [{}]",
                values.dims(),
                self.table.band.len()
            );
        }
        if values.device().is_cpu() && values.dtype() == DType::F32 {
            values.contiguous()?.apply_op1(self.clone())
        } else {
            self.composed(values)
        }
    }

    /// [`Self::apply`] as candle ops.
    pub fn composed(&self, values: &Tensor) -> Result<Tensor> {
        let t = &self.table;
        let device: &Device = values.device();
        let band = Tensor::from_slice(&t.band, t.band.len(), device)?.to_dtype(values.dtype())?;
        let weight =
            Tensor::from_slice(&t.weight, t.weight.len(), device)?.to_dtype(values.dtype())?;
        let clip = f64::from(t.clip);
        let e = (values.clamp(-clip, clip)? - band)?;
        (e.sqr()? * weight)?.sum_all()? / t.norm
    }
}

impl CustomOp1 for BandLoss {
    fn name(&self) -> &'static str {
        "band-loss"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let v = f32_input(s, l, self.name())?;
        let t = &self.table;
        let sum: f64 = v
            .par_chunks(CHUNK)
            .zip(t.band.par_chunks(CHUNK))
            .zip(t.weight.par_chunks(CHUNK))
            .map(|((v, b), w)| {
                v.iter()
                    .zip(b)
                    .zip(w)
                    .map(|((&v, &b), &w)| {
                        let e = v.clamp(-t.clip, t.clip) - b;
                        f64::from(w * e * e)
                    })
                    .sum::<f64>()
            })
            .sum();
        Ok((
            CpuStorage::F32(vec![(sum / t.norm) as f32]),
            Shape::from(()),
        ))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let scale = grad_res.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        let back = BandLossBack {
            table: self.table.clone(),
            scale,
        };
        Ok(Some(arg.contiguous()?.apply_op1_no_bwd(&back)?))
    }
}

/// The gradient of a [`BandLoss`] times `scale`: `2 w (v - b) / norm` where `v` is inside
/// the band, 0 where it is clamped.
struct BandLossBack {
    table: Arc<BandTable>,
    scale: f64,
}

impl CustomOp1 for BandLossBack {
    fn name(&self) -> &'static str {
        "band-loss-backward"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let v = f32_input(s, l, self.name())?;
        let t = &self.table;
        let factor = (2.0 * self.scale / t.norm) as f32;
        let mut dv = vec![0f32; v.len()];
        dv.par_chunks_mut(CHUNK)
            .zip(v.par_chunks(CHUNK))
            .zip(t.band.par_chunks(CHUNK))
            .zip(t.weight.par_chunks(CHUNK))
            .for_each(|(((out, v), b), w)| {
                for (((o, &v), &b), &w) in out.iter_mut().zip(v).zip(b).zip(w) {
                    if v > -t.clip && v < t.clip {
                        *o = factor * w * (v - b);
                    }
                }
            });
        Ok((CpuStorage::F32(dv), Shape::from(v.len())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testing::values;
    use candle_core::Var;

    fn points(cells: usize, count: usize) -> Vec<Corners> {
        let r = values(count * 16, 5);
        (0..count)
            .map(|p| Corners {
                index: std::array::from_fn(|k| {
                    ((r[p * 16 + k] + 1.0) * 0.5 * cells as f64) as u32 % cells as u32
                }),
                weight: std::array::from_fn(|k| r[p * 16 + 8 + k] as f32),
            })
            .collect()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .and_then(|d| d.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>())
            .expect("difference")
    }

    #[test]
    fn the_gather_and_its_gradient_are_the_composed_ops() {
        let cells = 1000;
        let gather = TrilinearGather::new(cells, points(cells, 5000)).expect("gather");
        assert_eq!(gather.outputs(), 6000);
        let x: Vec<f32> = values(cells, 7).into_iter().map(|v| v as f32).collect();
        let probe: Vec<f32> = values(6000, 9).into_iter().map(|v| v as f32).collect();
        let probe = Tensor::from_vec(probe, 6000, &Device::Cpu).expect("probe");
        let mut outs = Vec::new();
        for fused in [true, false] {
            let var = Var::from_slice(&x, cells, &Device::Cpu).expect("var");
            let y = if fused {
                gather.apply(var.as_tensor())
            } else {
                gather.composed(var.as_tensor())
            }
            .expect("gather");
            let grads = (&y * &probe)
                .and_then(|t| t.sum_all())
                .and_then(|t| t.backward())
                .expect("backward");
            outs.push((y, grads.get(var.as_tensor()).expect("grad").clone()));
        }
        assert!(max_diff(&outs[0].0, &outs[1].0) < 1e-5);
        assert!(max_diff(&outs[0].1, &outs[1].1) < 1e-4);
        // The decode's own cells come first, unchanged.
        let own = outs[0].0.narrow(0, 0, cells).expect("own");
        let x = Tensor::from_slice(&x, cells, &Device::Cpu).expect("x");
        assert_eq!(max_diff(&own, &x), 0.0);
    }

    #[test]
    fn the_band_loss_and_its_gradient_are_the_composed_ops() {
        let n = 20_000;
        // Values and truths across the band's edges (clip 0.3 of values in [-1, 1)).
        let v: Vec<f32> = values(n, 11).into_iter().map(|v| v as f32).collect();
        let truth: Vec<f32> = values(n, 13).into_iter().map(|v| v as f32).collect();
        let weight: Vec<f32> = values(n, 17)
            .into_iter()
            .map(|w| if w > 0.5 { 10.0 } else { 1.0 })
            .collect();
        let loss = BandLoss::new(&truth, weight, 0.3, 123.0).expect("loss");
        let mut outs = Vec::new();
        for fused in [true, false] {
            let var = Var::from_slice(&v, n, &Device::Cpu).expect("var");
            let l = if fused {
                loss.apply(var.as_tensor())
            } else {
                loss.composed(var.as_tensor())
            }
            .expect("loss");
            let grads = (&l * 3.0).and_then(|t| t.backward()).expect("backward");
            let value = l.to_scalar::<f32>().expect("scalar");
            outs.push((value, grads.get(var.as_tensor()).expect("grad").clone()));
        }
        assert!(outs[0].0 > 0.0);
        assert!(
            (outs[0].0 - outs[1].0).abs() < 1e-5 * outs[1].0,
            "{} vs {}",
            outs[0].0,
            outs[1].0
        );
        assert!(max_diff(&outs[0].1, &outs[1].1) < 1e-6);
        // Clamped values have no gradient.
        let g: Vec<f32> = outs[0].1.to_vec1().expect("grad");
        for (gi, vi) in g.iter().zip(&v) {
            if vi.abs() > 0.3 {
                assert_eq!(*gi, 0.0);
            }
        }
    }

    #[test]
    fn bad_tables_are_refused() {
        let bad = vec![Corners {
            index: [0, 1, 2, 3, 4, 5, 6, 99],
            weight: [0.125; 8],
        }];
        let err = TrilinearGather::new(10, bad).err().expect("refused");
        assert!(err.to_string().contains("99"), "{err}");
        // One past the last cell is outside too.
        let edge = vec![Corners {
            index: [0, 1, 2, 3, 4, 5, 6, 10],
            weight: [0.125; 8],
        }];
        let err = TrilinearGather::new(10, edge).err().expect("refused");
        assert!(err.to_string().contains("corner 10"), "{err}");
        let gather = TrilinearGather::new(10, points(10, 3)).expect("gather");
        let wrong = Tensor::zeros(11, DType::F32, &Device::Cpu).expect("zeros");
        assert!(gather.apply(&wrong).is_err());
        assert!(BandLoss::new(&[0.0; 3], vec![1.0; 2], 0.1, 1.0).is_err());
        assert!(BandLoss::new(&[0.0; 3], vec![1.0; 3], 0.0, 1.0).is_err());
    }
}
