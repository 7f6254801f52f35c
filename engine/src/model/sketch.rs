//! The sketch: a shape's code z `[batch, z_dim]` -> an estimate of its normalised coarse
//! volume `[batch, c, n, n, n]` (a linear layer to the coarsest level, then a residual block
//! per level with nearest-neighbour upsampling between levels). The sampler starts its chain
//! from the sketch noised to a middle timestep ([`crate::model::generate`]): the code holds a
//! shape's gross layout, which the U-Net recovers poorly from pure noise.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder};

use super::config::SketchConfig;
use super::resblock::{ResBlock, norm, zero_conv3d};
use crate::nn::{Conv3d, Conv3dConfig, GroupNorm, upsample_nearest2x};

/// The sketch network.
#[derive(Clone, Debug)]
pub struct Sketch {
    project: Linear,
    /// Each level's residual block, and the convolution to the next level's width after the
    /// upsampling (none after the last level).
    levels: Vec<(ResBlock, Option<Conv3d>)>,
    norm: GroupNorm,
    conv_out: Conv3d,
    base: usize,
    base_channels: usize,
}

impl Sketch {
    /// Builds the sketch for a coarse volume of `size`^3 (`cfg` validated against it).
    pub fn new(vb: VarBuilder, cfg: &SketchConfig, size: usize) -> Result<Self> {
        let widths: Vec<usize> = cfg
            .channel_mult
            .iter()
            .map(|m| m * cfg.model_channels)
            .collect();
        let Some(base) = cfg.base_size(size) else {
            candle_core::bail!(
                "a sketch of {} levels does not fit a coarse size of {size}",
                cfg.channel_mult.len()
            );
        };
        let base_channels = widths[0];
        let project = candle_nn::linear(cfg.z_dim, base_channels * base.pow(3), vb.pp("project"))?;
        let mut levels = Vec::new();
        for (l, &width) in widths.iter().enumerate() {
            let vbl = vb.pp(format!("levels.{l}"));
            let res = ResBlock::new(vbl.pp("res"), width, width, cfg.groups, None)?;
            let up = match widths.get(l + 1) {
                Some(&next) => Some(Conv3d::new(
                    vbl.pp("up"),
                    width,
                    next,
                    3,
                    Conv3dConfig::same(3),
                )?),
                None => None,
            };
            levels.push((res, up));
        }
        let last = widths[widths.len() - 1];
        let norm = norm(vb.pp("norm"), last, cfg.groups)?;
        // Zero at the start: a fresh sketch gives the mean shape (0 in normalised values).
        let conv_out = zero_conv3d(vb.pp("conv_out"), last, cfg.out_channels, 3)?;
        Ok(Self {
            project,
            levels,
            norm,
            conv_out,
            base,
            base_channels,
        })
    }
}

impl Module for Sketch {
    fn forward(&self, z: &Tensor) -> Result<Tensor> {
        let b = z.dim(0)?;
        let s = self.base;
        let mut h = self
            .project
            .forward(z)?
            .reshape((b, self.base_channels, s, s, s))?;
        for (res, up) in &self.levels {
            h = res.forward(&h, None)?;
            if let Some(up) = up {
                h = up.forward(&upsample_nearest2x(&h)?)?;
            }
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
    fn sketches_a_coarse_volume_from_z() {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let cfg = SketchConfig::default();
        cfg.validate(8, 16, 1000).expect("valid");
        let sketch = Sketch::new(vb, &cfg, 16).expect("builds");
        let z = Tensor::randn(0f32, 1.0, (3, 256), &Device::Cpu).expect("z");
        let x = sketch.forward(&z).expect("forward");
        assert_eq!(x.dims(), &[3, 8, 16, 16, 16]);
        // The output layer starts at zero: a fresh sketch is the mean shape.
        let max = x.abs().and_then(|a| a.max_all()).expect("max");
        assert_eq!(max.to_scalar::<f32>().expect("scalar"), 0.0);
    }

    #[test]
    fn settings_are_checked_against_the_coarse_volume() {
        let cfg = SketchConfig::default();
        let err = |c: &SketchConfig, ch, size| c.validate(ch, size, 1000).unwrap_err().to_string();
        assert!(err(&cfg, 1, 16).contains("sketch.out_channels"));
        assert!(err(&cfg, 8, 6).contains("sketch.channel_mult"));
        assert!(
            err(&cfg, 8, 2).contains("halve"),
            "2 halved twice is no size"
        );
        assert_eq!(cfg.base_size(16), Some(4));
        let deep = SketchConfig {
            channel_mult: vec![1; 80],
            ..cfg.clone()
        };
        assert_eq!(deep.base_size(1 << 20), None, "more halvings than bits");
        let empty = SketchConfig {
            channel_mult: Vec::new(),
            ..cfg.clone()
        };
        assert!(err(&empty, 8, 16).contains("sketch.channel_mult"));
        let late = SketchConfig {
            start_t: 1000,
            ..cfg.clone()
        };
        assert!(err(&late, 8, 16).contains("sketch.start_t"));
        let groups = SketchConfig {
            groups: 7,
            ..cfg.clone()
        };
        assert!(err(&groups, 8, 16).contains("sketch.groups"));
    }
}
