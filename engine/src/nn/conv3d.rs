//! 3D convolution with a backward pass: im2col + gemm, as candle custom ops.
//!
//! The work is split into chunks of output z-planes over the batch (small volumes fold several
//! batch items into one gemm, large ones split into slabs so the column buffer stays near
//! [`CHUNK_ELEMS`] elements). Each chunk is unfolded and multiplied with candle's CPU matmul
//! (the `gemm` crate), called on the storages directly so nothing is broadcast or copied by
//! candle. The layouts follow what that gemm runs fast (see `cpu.rs`):
//!
//! - forward: the input is transposed channels-last once, then per chunk
//!   `y^T [voxels, out] = cols [voxels, k^3 in] x W^T [k^3 in, out]` and the result is
//!   transposed back into NCDHW;
//! - weight gradient: `dW^T [in k^3, out] = sum over chunks of cols [in k^3, voxels] x
//!   dY^T [voxels, out]`, the columns recomputed chunk by chunk, so the autograd graph keeps
//!   only `x` and `W` (never a column matrix) and memory stays bounded;
//! - input gradient: for stride 1 (cubic kernel, `padding < k`) the convolution of `dY` with
//!   the flipped, channel-swapped kernel and padding `k - 1 - padding`, i.e. the forward path
//!   again; otherwise (stride 2 downsampling) `dcols = dY^T x W` per chunk, gathered back into
//!   the input (col2im).
//!
//! 1x1x1 convolutions (stride 1, no padding) skip im2col: the forward is one gemm per batch
//! item on the NCDHW data. Gradients are computed only for arguments that track them
//! (`Tensor::track_op`); the backward ops have no backward of their own (no double backward).
//! Each thread that runs convolutions keeps a few scratch buffers (at most 2 x [`CHUNK_ELEMS`]
//! elements each) so that repeated calls do not page-fault fresh column buffers.
//!
//! For f32 on a CPU with AVX-512F or AVX2 + FMA, the `direct` module replaces all of this with
//! implicit-GEMM kernels that never build a column matrix (the small-channel convolutions of
//! the shape model, where the im2col copies and transposes cost more than the multiply): on
//! channels-first data with the voxels in the lanes for stride 1 and rows of at least one
//! vector, else channels-last for at most `direct::MAX_CHANNELS` input and output channels;
//! f64 (the finite-difference tests) and the remaining convolutions take the im2col path. The
//! environment variable `CNS_CONV_ISA` (`avx512`, `avx2` or `none`, read once) forces one
//! instruction set or the im2col path.
//!
//! On devices other than the CPU, and for dtypes other than f32/f64, [`conv3d`] falls back to
//! [`conv3d_composed`] (one candle `conv2d` per kernel depth, summed), which candle
//! differentiates itself but which is several times slower.

use candle_core::backend::BackendStorage;
use candle_core::{
    CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Result, Shape, Tensor, bail,
};
use candle_nn::{Init, VarBuilder};

use super::bias::add_bias_in_place;
use super::im2col::{ConvGeom, out_len};
use super::profile::{self, OpKind};

mod cpu;
mod direct;

/// Target number of elements of one chunk's column matrix (16 MiB of f32).
///
/// Large enough that every gemm is big, small enough that a 64-channel 32^3 volume (a 226 MB
/// column matrix in one piece) is handled in slabs.
pub const CHUNK_ELEMS: usize = 1 << 22;

/// Stride and zero padding of a [`Conv3d`], the same along the three axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Conv3dConfig {
    /// Zeros added on both sides of each spatial axis.
    pub padding: usize,
    /// Step between output voxels, in input voxels (2 halves each axis).
    pub stride: usize,
}

impl Default for Conv3dConfig {
    /// Stride 1, no padding (candle's `Conv2dConfig` default).
    fn default() -> Self {
        Self {
            padding: 0,
            stride: 1,
        }
    }
}

impl Conv3dConfig {
    /// "Same" convolution for an odd kernel size `k`: stride 1, padding `k / 2`.
    pub fn same(k: usize) -> Self {
        Self {
            padding: k / 2,
            stride: 1,
        }
    }

    /// Stride-2 downsampling for kernel size `k`: padding `k / 2` (k = 3 halves even sizes).
    pub fn down(k: usize) -> Self {
        Self {
            padding: k / 2,
            stride: 2,
        }
    }
}

/// A 3D convolution layer: weight `[out, in, k, k, k]`, optional bias `[out]`.
///
/// Input `[batch, in, d, h, w]`, output `[batch, out, d', h', w']` with
/// `d' = (d + 2 padding - k) / stride + 1`.
#[derive(Clone, Debug)]
pub struct Conv3d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: Conv3dConfig,
}

impl Conv3d {
    /// A layer with weight `weight` and bias `bias` (checked when the layer is used).
    pub fn from_tensors(weight: Tensor, bias: Option<Tensor>, cfg: Conv3dConfig) -> Self {
        Self { weight, bias, cfg }
    }

    /// Loads or initialises a layer with bias from `vb`: tensors `weight` `[out, in, k, k, k]`
    /// (Kaiming-normal init) and `bias` `[out]` (uniform in +-1/sqrt(fan_in)).
    pub fn new(
        vb: VarBuilder,
        in_channels: usize,
        out_channels: usize,
        kernel_size: usize,
        cfg: Conv3dConfig,
    ) -> Result<Self> {
        let mut layer = Self::new_no_bias(vb.clone(), in_channels, out_channels, kernel_size, cfg)?;
        let bound = 1.0 / ((in_channels * kernel_size.pow(3)).max(1) as f64).sqrt();
        let bias = vb.get_with_hints(
            out_channels,
            "bias",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        layer.bias = Some(bias);
        Ok(layer)
    }

    /// Loads or initialises a layer without bias from `vb` (tensor `weight` only).
    pub fn new_no_bias(
        vb: VarBuilder,
        in_channels: usize,
        out_channels: usize,
        kernel_size: usize,
        cfg: Conv3dConfig,
    ) -> Result<Self> {
        let weight = vb.get_with_hints(
            (
                out_channels,
                in_channels,
                kernel_size,
                kernel_size,
                kernel_size,
            ),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_NORMAL,
        )?;
        Ok(Self {
            weight,
            bias: None,
            cfg,
        })
    }

    /// The weight, `[out, in, k, k, k]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, `[out]`, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Stride and padding.
    pub fn config(&self) -> Conv3dConfig {
        self.cfg
    }
}

impl Module for Conv3d {
    /// The convolution and its bias; on the CPU in f32/f64 one op, the bias added as the
    /// direct path writes its output (no pass of its own) and its gradient one per-channel sum.
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let Some(bias) = &self.bias else {
            return conv3d(xs, &self.weight, self.cfg);
        };
        let out = self.weight.dim(0)?;
        if bias.dims() != [out] {
            bail!(
                "conv3d: bias has shape {:?}, expected [{out}] (the weight's out-channels)",
                bias.dims()
            );
        }
        let g = geometry(xs.dims(), self.weight.dims(), self.cfg)?;
        let fused = xs.device().is_cpu()
            && matches!(xs.dtype(), DType::F32 | DType::F64)
            && self.weight.dtype() == xs.dtype()
            && bias.dtype() == xs.dtype();
        if !fused {
            return super::add_channel_bias(&conv3d(xs, &self.weight, self.cfg)?, bias);
        }
        xs.contiguous()?.apply_op3(
            &self.weight.contiguous()?,
            &bias.contiguous()?,
            Conv3dOp::new(g),
        )
    }
}

/// 3D convolution of `x` `[batch, in, d, h, w]` with `w` `[out, in, kd, kh, kw]` (no bias).
///
/// Differentiable with respect to both arguments. f32 and f64 on the CPU use the im2col + gemm
/// custom op; other devices use a composed `conv2d` path.
pub fn conv3d(x: &Tensor, w: &Tensor, cfg: Conv3dConfig) -> Result<Tensor> {
    let g = geometry(x.dims(), w.dims(), cfg)?;
    if x.dtype() != w.dtype() {
        bail!(
            "conv3d: input is {:?} but the weight is {:?}",
            x.dtype(),
            w.dtype()
        );
    }
    if !x.device().same_device(w.device()) {
        bail!("conv3d: input and weight are on different devices");
    }
    if x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64) {
        x.contiguous()?
            .apply_op2(&w.contiguous()?, Conv3dOp::new(g))
    } else {
        conv3d_composed(x, w, cfg)
    }
}

/// 3D convolution composed of candle ops: one `conv2d` per kernel depth over the z-planes
/// folded into the batch, summed. Works (and differentiates) on every device candle supports;
/// the CPU path of [`conv3d`] is several times faster.
pub fn conv3d_composed(x: &Tensor, w: &Tensor, cfg: Conv3dConfig) -> Result<Tensor> {
    let g = geometry(x.dims(), w.dims(), cfg)?;
    let p = cfg.padding;
    let xp = x
        .pad_with_zeros(2, p, p)?
        .pad_with_zeros(3, p, p)?
        .pad_with_zeros(4, p, p)?;
    // Keep only the padded extent the kernel reaches, so candle's conv2d backward (which has
    // no output padding) returns gradients of the right shape for strides > 1.
    let (hp, wp) = ((g.oh - 1) * g.stride + g.kh, (g.ow - 1) * g.stride + g.kw);
    let mut acc: Option<Tensor> = None;
    for kz in 0..g.kd {
        // Input planes kz, kz + s, ..., one per output plane.
        let idx: Vec<u32> = (0..g.od).map(|z| (z * g.stride + kz) as u32).collect();
        let idx = Tensor::new(idx.as_slice(), x.device())?;
        let slab = xp
            .index_select(&idx, 2)?
            .narrow(3, 0, hp)?
            .narrow(4, 0, wp)?
            .permute((0, 2, 1, 3, 4))?
            .reshape((g.b * g.od, g.c, hp, wp))?;
        let wk = w.narrow(2, kz, 1)?.squeeze(2)?.contiguous()?;
        let yk = slab.conv2d(&wk, 0, cfg.stride, 1, 1)?;
        acc = Some(match acc {
            None => yk,
            Some(a) => (a + yk)?,
        });
    }
    let Some(y) = acc else {
        bail!("conv3d: empty kernel");
    };
    y.reshape((g.b, g.od, g.o, g.oh, g.ow))?
        .permute((0, 2, 1, 3, 4))?
        .contiguous()
}

/// Checks the shapes of a convolution and derives its geometry.
fn geometry(x: &[usize], w: &[usize], cfg: Conv3dConfig) -> Result<ConvGeom> {
    let &[b, c, d, h, wd] = x else {
        bail!("conv3d: input must be [batch, channels, d, h, w], got {x:?}");
    };
    let &[o, wc, kd, kh, kw] = w else {
        bail!("conv3d: weight must be [out, in, kd, kh, kw], got {w:?}");
    };
    if wc != c {
        bail!(
            "conv3d: weight {w:?} expects {wc} input channels but the input {x:?} has {c} channels"
        );
    }
    if cfg.stride == 0 {
        bail!("conv3d: stride must be at least 1");
    }
    let axis = |len, k, name| {
        out_len(len, k, cfg.stride, cfg.padding).ok_or_else(|| {
            candle_core::Error::Msg(format!(
                "conv3d: input {name} {len} + 2 x padding {} is smaller than the kernel ({k})",
                cfg.padding
            ))
        })
    };
    Ok(ConvGeom {
        b,
        c,
        d,
        h,
        w: wd,
        o,
        kd,
        kh,
        kw,
        stride: cfg.stride,
        pad: cfg.padding,
        od: axis(d, kd, "depth")?,
        oh: axis(h, kh, "height")?,
        ow: axis(wd, kw, "width")?,
    })
}

/// Runs `$f::<T>` for the storage's float type, or fails with the dtype in the message.
macro_rules! dispatch {
    ($dtype:expr, $f:ident ( $($arg:expr),* )) => {
        match $dtype {
            DType::F32 => cpu::$f::<f32>($($arg),*),
            DType::F64 => cpu::$f::<f64>($($arg),*),
            dt => bail!("conv3d: unsupported dtype {dt:?} on the CPU (f32 or f64)"),
        }
    };
}

/// The convolution `(x, w) -> y` as a custom op with a backward pass.
#[derive(Clone, Debug)]
pub(crate) struct Conv3dOp {
    g: ConvGeom,
    budget: usize,
}

impl Conv3dOp {
    fn new(g: ConvGeom) -> Self {
        Self {
            g,
            budget: CHUNK_ELEMS,
        }
    }
}

impl CustomOp2 for Conv3dOp {
    fn name(&self) -> &'static str {
        "conv3d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.forward_storage(s1, l1, s2, l2, None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _y: &Tensor,
        dy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dy = dy.contiguous()?;
        let dw = if w.track_op() {
            Some(x.apply_op2_no_bwd(&dy, &BackwardWeight(self.clone()))?)
        } else {
            None
        };
        let dx = if x.track_op() {
            Some(dy.apply_op2_no_bwd(w, &BackwardInput(self.clone()))?)
        } else {
            None
        };
        Ok((dx, dw))
    }
}

/// `(x, w, bias) -> conv(x, w) + bias`: the layer with its bias in one op.
impl CustomOp3 for Conv3dOp {
    fn name(&self) -> &'static str {
        "conv3d-bias"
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
        self.forward_storage(s1, l1, s2, l2, Some((s3, l3)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        bias: &Tensor,
        y: &Tensor,
        dy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw) = CustomOp2::bwd(self, x, w, y, dy)?;
        let db = if bias.track_op() {
            Some(super::bias::channel_sums(dy)?)
        } else {
            None
        };
        Ok((dx, dw, db))
    }
}

impl Conv3dOp {
    /// `conv(x, w)`, plus the bias `[o]` when given (both ops' forward): the direct path adds
    /// it as it writes each output tile, im2col after.
    fn forward_storage(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::ConvForward);
        let g = geometry(l1.dims(), l2.dims(), cfg_of(&self.g))?;
        if !l2.is_contiguous() {
            bail!("conv3d: weight must be contiguous");
        }
        if let Some((s3, l3)) = bias {
            if l3.dims() != [g.o] {
                bail!("conv3d: bias has shape {:?}, expected [{}]", l3.dims(), g.o);
            }
            if s3.dtype() != s1.dtype() {
                bail!(
                    "conv3d: the bias is {:?} but the input {:?}",
                    s3.dtype(),
                    s1.dtype()
                );
            }
        }
        let bias_f32 = match bias {
            Some((s3 @ CpuStorage::F32(_), l3)) => {
                Some(super::contiguous_slice(s3, l3, "conv3d", "bias")?)
            }
            _ => None,
        };
        let y = match direct::forward(s1, l1, s2, l2, &g, bias_f32)? {
            Some(y) => y,
            None => {
                let mut y = dispatch!(s1.dtype(), forward(s1, l1, s2, l2, &g, self.budget))?;
                if let Some((s3, l3)) = bias {
                    let vol = g.out_volume();
                    use super::contiguous_slice as slice;
                    match &mut y {
                        CpuStorage::F32(y) => {
                            add_bias_in_place(y, slice(s3, l3, "conv3d", "bias")?, vol)
                        }
                        CpuStorage::F64(y) => {
                            add_bias_in_place(y, slice(s3, l3, "conv3d", "bias")?, vol)
                        }
                        _ => bail!("conv3d: unsupported dtype {:?}", s1.dtype()),
                    }
                }
                y
            }
        };
        Ok((y, (g.b, g.o, g.od, g.oh, g.ow).into()))
    }
}

fn cfg_of(g: &ConvGeom) -> Conv3dConfig {
    Conv3dConfig {
        padding: g.pad,
        stride: g.stride,
    }
}

/// `(x, dy) -> dW` for [`Conv3dOp`].
struct BackwardWeight(Conv3dOp);

impl CustomOp2 for BackwardWeight {
    fn name(&self) -> &'static str {
        "conv3d-backward-weight"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::ConvWeightGrad);
        let g = &self.0.g;
        check_dims("input", l1.dims(), &[g.b, g.c, g.d, g.h, g.w])?;
        check_dims("output gradient", l2.dims(), &[g.b, g.o, g.od, g.oh, g.ow])?;
        let dw = match direct::backward_weight(s1, l1, s2, l2, g)? {
            Some(dw) => dw,
            None => dispatch!(
                s1.dtype(),
                backward_weight(s1, l1, s2, l2, g, self.0.budget)
            )?,
        };
        Ok((dw, (g.o, g.c, g.kd, g.kh, g.kw).into()))
    }
}

/// `(dy, w) -> dX` for [`Conv3dOp`]: the flipped-kernel convolution for stride 1, else col2im.
struct BackwardInput(Conv3dOp);

impl CustomOp2 for BackwardInput {
    fn name(&self) -> &'static str {
        "conv3d-backward-input"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let _timer = profile::timer(OpKind::ConvInputGrad);
        let g = &self.0.g;
        check_dims("output gradient", l1.dims(), &[g.b, g.o, g.od, g.oh, g.ow])?;
        check_dims("weight", l2.dims(), &[g.o, g.c, g.kd, g.kh, g.kw])?;
        if !l2.is_contiguous() {
            bail!("conv3d backward: weight must be contiguous");
        }
        let budget = self.0.budget;
        if let Some(dx) = direct::backward_input(s1, l1, s2, l2, g)? {
            return Ok((dx, (g.b, g.c, g.d, g.h, g.w).into()));
        }
        let dx = match cpu::flipped_geometry(g) {
            Some(gt) => dispatch!(
                s1.dtype(),
                backward_input_flipped(s1, l1, s2, l2, g, &gt, budget)
            )?,
            None => dispatch!(s1.dtype(), backward_input_col2im(s1, l1, s2, l2, g, budget))?,
        };
        Ok((dx, (g.b, g.c, g.d, g.h, g.w).into()))
    }
}

fn check_dims(what: &str, got: &[usize], want: &[usize]) -> Result<()> {
    if got != want {
        bail!("conv3d backward: {what} has shape {got:?}, expected {want:?}");
    }
    Ok(())
}

#[cfg(test)]
mod tests;
