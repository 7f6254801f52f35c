//! Residual blocks over volumes `[batch, c, d, h, w]`, optionally conditioned on the timestep
//! embedding and on the shape code z the DiffAE way: the normalised activation is scaled and
//! shifted by the time embedding, then multiplied channel-wise by `1 + W z`.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, Linear, VarBuilder};

use crate::nn::{Conv3d, Conv3dConfig, GroupNorm, silu};

/// The conditioning of one U-Net pass: timestep embedding `[batch, e]` and z `[batch, z]`.
#[derive(Clone, Copy, Debug)]
pub struct Cond<'a> {
    /// Timestep embedding after the embedding MLP.
    pub emb: &'a Tensor,
    /// Shape code.
    pub z: &'a Tensor,
}

/// The GroupNorm every block uses (eps 1e-5; tensors `weight`, `bias`).
pub fn norm(vb: VarBuilder, channels: usize, groups: usize) -> Result<GroupNorm> {
    crate::nn::group_norm(
        vb,
        channels,
        crate::nn::GroupNormConfig {
            num_groups: groups,
            eps: 1e-5,
        },
    )
}

/// A 3^3 "same" convolution whose weights start at zero (the last layer of a residual branch,
/// so a fresh block is the identity).
pub fn zero_conv3d(vb: VarBuilder, c_in: usize, c_out: usize, k: usize) -> Result<Conv3d> {
    let weight = vb.get_with_hints((c_out, c_in, k, k, k), "weight", Init::Const(0.0))?;
    let bias = vb.get_with_hints(c_out, "bias", Init::Const(0.0))?;
    Ok(Conv3d::from_tensors(
        weight,
        Some(bias),
        Conv3dConfig::same(k),
    ))
}

/// A residual block `c_in -> c_out`.
#[derive(Clone, Debug)]
pub struct ResBlock {
    norm1: GroupNorm,
    conv1: Conv3d,
    emb: Option<Linear>,
    z: Option<Linear>,
    norm2: GroupNorm,
    conv2: Conv3d,
    skip: Option<Conv3d>,
}

impl ResBlock {
    /// A block; `cond_dims = Some((emb_dim, z_dim))` makes it conditioned.
    pub fn new(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        groups: usize,
        cond_dims: Option<(usize, usize)>,
    ) -> Result<Self> {
        let norm1 = norm(vb.pp("norm1"), c_in, groups)?;
        let conv1 = Conv3d::new(vb.pp("conv1"), c_in, c_out, 3, Conv3dConfig::same(3))?;
        let (emb, z) = match cond_dims {
            Some((e, zd)) => (
                Some(candle_nn::linear(e, 2 * c_out, vb.pp("emb"))?),
                Some(linear_zero(zd, c_out, vb.pp("z"))?),
            ),
            None => (None, None),
        };
        let norm2 = norm(vb.pp("norm2"), c_out, groups)?;
        let conv2 = zero_conv3d(vb.pp("conv2"), c_out, c_out, 3)?;
        let skip = if c_in == c_out {
            None
        } else {
            Some(Conv3d::new(
                vb.pp("skip"),
                c_in,
                c_out,
                1,
                Conv3dConfig::default(),
            )?)
        };
        Ok(Self {
            norm1,
            conv1,
            emb,
            z,
            norm2,
            conv2,
            skip,
        })
    }

    /// Applies the block; `cond` is required exactly when the block was built conditioned.
    pub fn forward(&self, x: &Tensor, cond: Option<Cond<'_>>) -> Result<Tensor> {
        let h = self.conv1.forward(&self.norm1.forward_silu(x)?)?;
        // silu((norm2(h) (1 + scale) + shift) (1 + W z)), as one fused op with the affine
        // folded per (batch item, channel).
        let h = match (&self.emb, &self.z, cond) {
            (Some(emb_layer), Some(z_layer), Some(c)) => {
                let ss = emb_layer.forward(&silu(c.emb)?)?;
                let channels = ss.dim(1)? / 2;
                let scale = ss.narrow(1, 0, channels)?;
                let shift = ss.narrow(1, channels, channels)?;
                let zm = (z_layer.forward(c.z)? + 1.0)?;
                let mul = ((scale + 1.0)? * &zm)?;
                let add = (shift * &zm)?;
                self.norm2.forward_modulated_silu(&h, &mul, &add)?
            }
            (None, None, None) => self.norm2.forward_silu(&h)?,
            _ => candle_core::bail!("residual block conditioning does not match how it was built"),
        };
        let h = self.conv2.forward(&h)?;
        let skip = match &self.skip {
            Some(conv) => conv.forward(x)?,
            None => x.clone(),
        };
        skip + h
    }
}

/// A linear layer whose weights start at zero (so `1 + W z` starts at 1).
fn linear_zero(d_in: usize, d_out: usize, vb: VarBuilder) -> Result<Linear> {
    let w = vb.get_with_hints((d_out, d_in), "weight", Init::Const(0.0))?;
    let b = vb.get_with_hints(d_out, "bias", Init::Const(0.0))?;
    Ok(Linear::new(w, Some(b)))
}
