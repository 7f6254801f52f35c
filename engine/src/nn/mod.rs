//! Neural network layers candle lacks, for volumes `[batch, channels, d, h, w]`.
//!
//! - [`Conv3d`] / [`conv3d`]: 3D convolution (weight `[out, in, k, k, k]`, stride, zero
//!   padding, bias) with input and weight gradients through candle's autograd. On the CPU it is
//!   im2col + one gemm per chunk (candle's matmul), as candle custom ops, or for f32 on
//!   AVX-512 or AVX2 + FMA direct implicit-GEMM kernels (planar for stride 1, channels-last
//!   for up to 64 channels); see the
//!   `conv3d` module docs for the layouts and [`CHUNK_ELEMS`] for the memory bound. Stride-2
//!   downsampling is a [`Conv3d`] with [`Conv3dConfig::down`].
//! - [`GroupNorm`] / [`group_norm`]: group norm over 5D volumes, fused on the CPU (candle-nn's
//!   composed version elsewhere); [`GroupNorm::forward_silu`] and
//!   [`GroupNorm::forward_modulated_silu`] fuse the SiLU after it and a per-sample affine
//!   (`norm_silu`: the residual blocks' activations in one op).
//! - [`upsample_nearest2x`] and [`avg_pool2x`]: resampling by 2 along each axis.
//! - [`add_channel_bias`]: a per-channel bias in one parallel pass, its gradient one
//!   parallel sum per channel (the convolutions' bias).
//! - [`silu`]: SiLU fused and multi-threaded, forward and backward (candle's elsewhere).
//! - [`optim`]: AdamW over named `Var`s with resumable state (training, the z refinement and
//!   the coupled optimisation all use it).
//! - [`profile`]: the kernels' time by kind of op, for the model benchmark.
//!
//! Everything works on f32 (and f64, used by the finite-difference tests) on the CPU; on other
//! devices the same functions fall back to compositions of candle ops (slower for `conv3d`).

mod activation;
mod bias;
mod conv3d;
mod group_norm;
mod im2col;
mod norm_silu;
pub mod optim;
pub mod profile;
mod resample;
mod simd;

pub use activation::silu;
pub use bias::add_channel_bias;
pub use conv3d::{CHUNK_ELEMS, Conv3d, Conv3dConfig, conv3d, conv3d_composed};
pub use group_norm::{GroupNorm, GroupNormConfig, group_norm};
pub use resample::{avg_pool2x, upsample_nearest2x};

/// The contiguous data of a CPU storage, from its layout's start: what every custom op's
/// kernel reads (`op` and `what` name the op and the operand in the error).
pub(crate) fn contiguous_slice<'a, T: candle_core::WithDType>(
    s: &'a candle_core::CpuStorage,
    l: &candle_core::Layout,
    op: &str,
    what: &str,
) -> candle_core::Result<&'a [T]> {
    let Some((start, end)) = l.contiguous_offsets() else {
        candle_core::bail!("{op}: {what} must be contiguous");
    };
    Ok(&T::cpu_storage_as_slice(s)?[start..end])
}

/// Deterministic test data shared by the layer tests.
#[cfg(test)]
pub(crate) mod testing {
    use candle_core::{Device, Tensor};

    /// Values in [-1, 1) from a 64-bit LCG, so tests need no RNG crate.
    pub fn values(n: usize, seed: u64) -> Vec<f64> {
        let step = |s: u64| {
            s.wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407)
        };
        let mut s = step(seed);
        (0..n)
            .map(|_| {
                s = step(s);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect()
    }

    /// An f64 CPU tensor of [`values`].
    pub fn tensor(dims: &[usize], seed: u64) -> Tensor {
        let n = dims.iter().product();
        Tensor::from_vec(values(n, seed), dims, &Device::Cpu).unwrap()
    }

    /// All elements as f64.
    pub fn flat(t: &Tensor) -> Vec<f64> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }
}
