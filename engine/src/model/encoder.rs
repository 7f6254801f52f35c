//! The encoder: a shape's coarse wavelet volume `[batch, in, n, n, n]` -> its code z
//! `[batch, z_dim]` (plain residual blocks, stride-2 downsampling, global average pooling).

use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder};

use super::config::EncoderConfig;
use super::resblock::{ResBlock, norm};
use crate::nn::{Conv3d, Conv3dConfig, GroupNorm};

/// The encoder network.
#[derive(Clone, Debug)]
pub struct Encoder {
    conv_in: Conv3d,
    levels: Vec<(ResBlock, Option<Conv3d>)>,
    norm: GroupNorm,
    head: Linear,
}

impl Encoder {
    /// Builds the encoder.
    pub fn new(vb: VarBuilder, cfg: &EncoderConfig) -> Result<Self> {
        let mc = cfg.model_channels;
        let conv_in = Conv3d::new(
            vb.pp("conv_in"),
            cfg.in_channels,
            mc,
            3,
            Conv3dConfig::same(3),
        )?;
        let mut ch = mc;
        let mut levels = Vec::new();
        for (l, &mult) in cfg.channel_mult.iter().enumerate() {
            let vbl = vb.pp(format!("levels.{l}"));
            let out = mult * mc;
            let res = ResBlock::new(vbl.pp("res"), ch, out, cfg.groups, None)?;
            ch = out;
            let down = if l + 1 < cfg.channel_mult.len() {
                Some(Conv3d::new(
                    vbl.pp("down"),
                    ch,
                    ch,
                    3,
                    Conv3dConfig::down(3),
                )?)
            } else {
                None
            };
            levels.push((res, down));
        }
        let norm = norm(vb.pp("norm"), ch, cfg.groups)?;
        let head = candle_nn::linear(ch, cfg.z_dim, vb.pp("head"))?;
        Ok(Self {
            conv_in,
            levels,
            norm,
            head,
        })
    }
}

impl Module for Encoder {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = self.conv_in.forward(x)?;
        for (res, down) in &self.levels {
            h = res.forward(&h, None)?;
            if let Some(down) = down {
                h = down.forward(&h)?;
            }
        }
        let h = self.norm.forward_silu(&h)?;
        let pooled = h.flatten_from(2)?.mean(2)?;
        self.head.forward(&pooled)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    #[test]
    fn encodes_to_z() {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let cfg = EncoderConfig {
            in_channels: 1,
            model_channels: 8,
            channel_mult: vec![1, 2],
            z_dim: 16,
            groups: 4,
        };
        let enc = Encoder::new(vb, &cfg).expect("builds");
        let x = Tensor::randn(0f32, 1.0, (3, 1, 8, 8, 8), &Device::Cpu).expect("x");
        assert_eq!(enc.forward(&x).expect("forward").dims(), &[3, 16]);
    }
}
