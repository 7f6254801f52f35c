//! The detail decoder: the coarse volume `[batch, in, n, n, n]` -> the detail coefficients of
//! the next finer wavelet level `[batch, out, n, n, n]` (7 sub-bands per input channel), so the
//! inverse DWT gives the full-resolution TSDF.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::config::DetailConfig;
use super::resblock::{ResBlock, norm, zero_conv3d};
use crate::nn::{Conv3d, Conv3dConfig, GroupNorm};

/// The detail decoder network.
#[derive(Clone, Debug)]
pub struct DetailDecoder {
    conv_in: Conv3d,
    blocks: Vec<ResBlock>,
    norm: GroupNorm,
    conv_out: Conv3d,
}

impl DetailDecoder {
    /// Builds the decoder.
    pub fn new(vb: VarBuilder, cfg: &DetailConfig) -> Result<Self> {
        let mc = cfg.model_channels;
        let conv_in = Conv3d::new(
            vb.pp("conv_in"),
            cfg.in_channels,
            mc,
            3,
            Conv3dConfig::same(3),
        )?;
        let blocks = (0..cfg.num_res_blocks)
            .map(|i| ResBlock::new(vb.pp(format!("blocks.{i}")), mc, mc, cfg.groups, None))
            .collect::<Result<Vec<_>>>()?;
        let norm = norm(vb.pp("norm"), mc, cfg.groups)?;
        let conv_out = zero_conv3d(vb.pp("conv_out"), mc, cfg.out_channels, 3)?;
        Ok(Self {
            conv_in,
            blocks,
            norm,
            conv_out,
        })
    }
}

impl Module for DetailDecoder {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = self.conv_in.forward(x)?;
        for b in &self.blocks {
            h = b.forward(&h, None)?;
        }
        self.conv_out.forward(&self.norm.forward_silu(&h)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    #[test]
    fn predicts_seven_bands() {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let cfg = DetailConfig {
            model_channels: 8,
            num_res_blocks: 1,
            groups: 4,
            ..DetailConfig::default()
        };
        let dec = DetailDecoder::new(vb, &cfg).expect("builds");
        let x = Tensor::randn(0f32, 1.0, (2, 1, 6, 6, 6), &Device::Cpu).expect("x");
        assert_eq!(dec.forward(&x).expect("forward").dims(), &[2, 7, 6, 6, 6]);
    }
}
