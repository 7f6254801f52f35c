//! FLOP counts (multiply-adds x 2) of one pass, from the configs alone: convolutions and the
//! attention products only, since norms, activations and the small linear layers are a few
//! percent at most.

use super::config::{DetailConfig, EncoderConfig, UNetConfig};

/// FLOPs of a `k^3` convolution `c_in -> c_out` producing `out_voxels` voxels.
pub fn conv_flops(c_in: usize, c_out: usize, k: usize, out_voxels: usize) -> f64 {
    2.0 * (c_in * c_out * k * k * k) as f64 * out_voxels as f64
}

fn res_flops(c_in: usize, c_out: usize, voxels: usize) -> f64 {
    conv_flops(c_in, c_out, 3, voxels)
        + conv_flops(c_out, c_out, 3, voxels)
        + if c_in == c_out {
            0.0
        } else {
            conv_flops(c_in, c_out, 1, voxels)
        }
}

/// FLOPs of an attention block over `voxels` cells of `c` channels: the qkv and output 1^3
/// convolutions plus the two `voxels x voxels` products (scores and weighted values).
pub fn attention_flops(c: usize, voxels: usize) -> f64 {
    conv_flops(c, 3 * c, 1, voxels)
        + conv_flops(c, c, 1, voxels)
        + 4.0 * (voxels * voxels * c) as f64
}

/// FLOPs of a U-Net pass on an `n^3` input, split where [`super::UNet::features`] cuts.
#[derive(Clone, Debug, PartialEq)]
pub struct UNetFlops {
    /// Input convolution, input blocks and middle block.
    pub down: f64,
    /// Each output block.
    pub output_blocks: Vec<f64>,
    /// The final norm and convolution.
    pub out: f64,
}

impl UNetFlops {
    /// The whole forward pass.
    pub fn total(&self) -> f64 {
        self.down + self.output_blocks.iter().sum::<f64>() + self.out
    }

    /// The pass up to and including output block `j` (what `features` runs).
    pub fn features(&self, j: usize) -> f64 {
        self.down
            + self.output_blocks[..=j.min(self.output_blocks.len() - 1)]
                .iter()
                .sum::<f64>()
    }
}

/// FLOPs of one U-Net pass at batch 1 on an `n^3` input.
pub fn unet_flops(cfg: &UNetConfig, n: usize) -> UNetFlops {
    let mc = cfg.model_channels;
    let levels = cfg.channel_mult.len();
    let vox = |level: usize| (n >> level).pow(3);
    let mut down = conv_flops(cfg.in_channels, mc, 3, vox(0));
    let mut skips = vec![mc];
    let mut ch = mc;
    for (l, &mult) in cfg.channel_mult.iter().enumerate() {
        for _ in 0..cfg.num_res_blocks {
            down += res_flops(ch, mult * mc, vox(l));
            ch = mult * mc;
            if cfg.attends(l) {
                down += attention_flops(ch, vox(l));
            }
            skips.push(ch);
        }
        if l + 1 < levels {
            down += conv_flops(ch, ch, 3, vox(l + 1));
            skips.push(ch);
        }
    }
    down += 2.0 * res_flops(ch, ch, vox(levels - 1));
    if cfg.attends(levels - 1) {
        down += attention_flops(ch, vox(levels - 1));
    }
    let mut output_blocks = Vec::new();
    for (l, &mult) in cfg.channel_mult.iter().enumerate().rev() {
        for r in 0..=cfg.num_res_blocks {
            let skip = skips.pop().unwrap_or(0);
            let mut f = res_flops(ch + skip, mult * mc, vox(l));
            ch = mult * mc;
            if cfg.attends(l) {
                f += attention_flops(ch, vox(l));
            }
            if l > 0 && r == cfg.num_res_blocks {
                f += conv_flops(ch, ch, 3, vox(l - 1));
            }
            output_blocks.push(f);
        }
    }
    UNetFlops {
        down,
        output_blocks,
        out: conv_flops(ch, cfg.in_channels, 3, vox(0)),
    }
}

/// FLOPs of the encoder at batch 1 on an `n^3` input.
pub fn encoder_flops(cfg: &EncoderConfig, n: usize) -> f64 {
    let mc = cfg.model_channels;
    let mut f = conv_flops(cfg.in_channels, mc, 3, n.pow(3));
    let mut ch = mc;
    for (l, &mult) in cfg.channel_mult.iter().enumerate() {
        f += res_flops(ch, mult * mc, (n >> l).pow(3));
        ch = mult * mc;
        if l + 1 < cfg.channel_mult.len() {
            f += conv_flops(ch, ch, 3, (n >> (l + 1)).pow(3));
        }
    }
    f
}

/// FLOPs of the detail decoder at batch 1 on an `n^3` input.
pub fn detail_flops(cfg: &DetailConfig, n: usize) -> f64 {
    let v = n.pow(3);
    let mc = cfg.model_channels;
    conv_flops(cfg.in_channels, mc, 3, v)
        + cfg.num_res_blocks as f64 * res_flops(mc, mc, v)
        + conv_flops(mc, cfg.out_channels, 3, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_add_up() {
        let cfg = UNetConfig::default();
        let f = unet_flops(&cfg, 16);
        assert_eq!(f.output_blocks.len(), cfg.num_output_blocks());
        assert!(f.features(cfg.feature_block) < f.total());
        assert!((f.features(15) + f.out - f.total()).abs() < 1.0);
        // One 32->32 3^3 conv at 16^3: 2 * 32 * 32 * 27 * 4096.
        assert_eq!(conv_flops(32, 32, 3, 4096), 226_492_416.0);
        // Attention at the deepest level (4^3 cells of 32 channels): 2 input res blocks, the
        // middle and 3 output blocks.
        let with = UNetConfig {
            attention_levels: vec![2],
            ..cfg.clone()
        };
        let one = attention_flops(32, 64);
        assert_eq!(
            one,
            2.0 * 32.0 * 96.0 * 64.0 + 2.0 * 32.0 * 32.0 * 64.0 + 4.0 * 64.0 * 64.0 * 32.0
        );
        let g = unet_flops(&with, 16);
        assert!((g.total() - f.total() - 6.0 * one).abs() < 1.0);
    }
}
